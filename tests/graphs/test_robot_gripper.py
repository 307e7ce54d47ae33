"""A parallel gripper a robot file adds to an arm (``[arms.NAME.add_gripper]``): its parts are
links of the derived URDF every service loads, its fit holds for the fingers pybullet builds,
a mistake in its table is an error at its line; and the TIAGo, whose file adds one, is the
robot its file says."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eaog.graphs.robot import BASE_AGENT, check_robot_file, load_robot, shipped_robots
from eaog.graphs.robot_model import RobotModel
from eaog.graphs.spec import SpecError

_URDF = """<robot name="flange">
  <link name="base"><visual><geometry><box size="0.3 0.3 0.1"/></geometry></visual></link>
  <link name="upper"><collision><origin xyz="0 0 0.2"/><geometry><cylinder radius="0.03"
    length="0.3"/></geometry></collision></link>
  <link name="wrist"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="wrist"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
</robot>
"""

_FILE = """[robot]
name = "flange"
title = "A two-joint arm ending in a flange"
urdf = "flange.urdf"
payload_kg = 0.5

[base]
kind = "fixed"
link = "base"

[arms.hand]
doc = "The arm and the gripper this file adds."
root = "base"
tip = "wrist"
home = [0.0, 0.5]
reach_z = [0.1, 0.6]

[arms.hand.add_gripper]
palm = [0.04, 0.1, 0.04]
finger = [0.06, 0.01, 0.02]
pad = 0.02
stroke = 0.03

[arms.hand.gripper]
joints = { hand_finger_left_joint = 1.0, hand_finger_right_joint = 1.0 }
touch_links = ["hand_palm", "hand_finger_left", "hand_finger_right"]
gap_per_unit = 2.0
gap_at_zero = 0.002
max_command = 0.03
max_gap = 0.062
fingertip_reach = 0.01
"""


def _write(folder: Path, text: str = _FILE, urdf: str = _URDF) -> Path:
    (folder / "flange.urdf").write_text(urdf)
    path = folder / "flange.toml"
    path.write_text(text)
    return path


def _box_corners(body: int, link: int, client: int) -> np.ndarray:
    """The corners of ``link``'s box (its collision shape) in the world: the shape's frame is
    given from the link's centre of mass, which getLinkState gives first."""
    import pybullet as p

    (shape,) = p.getCollisionShapeData(body, link, physicsClientId=client)
    half = np.array(shape[3]) / 2
    com = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    position, orientation = p.multiplyTransforms(com[0], com[1], shape[5], shape[6])
    axes = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    return np.array(position) + (signs * half) @ axes.T


def _measure(model: RobotModel, agent: str, commands: tuple[float, ...]
             ) -> tuple[list[float], list[float], float, float]:
    """In pybullet: the gap between the fingers at each command (getClosestPoints), each
    pad's distance from the tool frame across the closing direction at the last command,
    the fingertips' reach beyond the tool frame along the approach (from the fingers' boxes),
    and the deepest self-contact at home (SRDF pairs left out), 0 if none."""
    import pybullet as p

    from eaog.services.pr2.model import RobotBody, connect, disable_srdf_pairs

    client = connect()
    try:
        body = RobotBody(client, model)
        disable_srdf_pairs(body)
        p.performCollisionDetection(physicsClientId=client)
        contact = min([c[8] for c in p.getContactPoints(body.body, body.body,
                                                         physicsClientId=client)] + [0.0])
        left, right = (body.link[f"{agent}_finger_{side}"] for side in ("left", "right"))
        gaps = []
        for command in commands:
            body.set_joints(body.finger_joints(agent), [command, command])
            gaps.append(min(c[8] for c in p.getClosestPoints(body.body, body.body, 0.5, left,
                                                              right, physicsClientId=client)))
        position, orientation = body.tool_pose(agent)
        axes = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        sides, reach = [], 0.0
        for finger in (left, right):
            local = (_box_corners(body.body, finger, client) - np.array(position)) @ axes
            reach = max(reach, float(np.max(local[:, 0])))
            sides.append(float(np.min(np.abs(local[:, 1]))))
    finally:
        p.disconnect(physicsClientId=client)
    return gaps, sides, reach, contact


def test_an_added_gripper_is_links_of_the_derived_urdf_and_its_fit_holds(
        tmp_path: Path) -> None:
    path = _write(tmp_path)
    assert check_robot_file(path) == []
    model = load_robot(path)
    arm = model.arm("hand")
    assert arm.tip == "hand_tool" and arm.joints == ("shoulder", "elbow")
    assert model.urdf != model.source_urdf
    text = model.urdf.read_text()
    assert '<joint name="hand_finger_left_joint" type="prismatic">' in text
    assert "<mesh" not in text and text.count("<box") >= 6  # visual and collision boxes
    gaps, sides, reach, contact = _measure(model, "hand", (0.0, 0.01, 0.03))
    assert gaps == pytest.approx([arm.gripper.gap_for_command(c) for c in (0.0, 0.01, 0.03)],
                                 abs=0.003)
    # the tool frame between the pads, at their middle: as far from each as the fingers are
    # open (the widest, last), half the pad short of the fingertips
    assert sides == pytest.approx([gaps[-1] / 2] * 2, abs=1e-6)
    assert reach == pytest.approx(arm.gripper.fingertip_reach, abs=1e-6)
    assert contact > -1e-3


@pytest.mark.parametrize(("old", "new", "says"), [
    ("palm = [0.04, 0.1, 0.04]", "palm = [0.04, 0.1]", "add_gripper: palm is a box's three sides"),
    ("pad = 0.02", "pad = 0.08", "add_gripper: pad is the fingers' last part that holds"),
    ("palm = [0.04, 0.1, 0.04]", "palm = [0.04, 0.05, 0.04]",
     "add_gripper: the palm is 0.05 m wide: fingers 0.01 m thick opening 0.03 m each"),
    ("stroke = 0.03", "stroke = -0.01", "add_gripper: stroke is each finger's travel"),
    ('tip = "wrist"', 'tip = "wrist"\ntool = { xyz = [0.1, 0, 0] }',
     "an added gripper sets the tool frame (between its pads): no `tool`"),
    ("joints = { hand_finger_left_joint = 1.0,", "joints = { hand_finger_joint = 1.0,",
     "the URDF has no joint 'hand_finger_joint' (did you mean"),
    ("pad = 0.02", "pad = 0.02\nfingers = 3", "unknown field `fingers`"),
])
def test_a_broken_add_gripper_is_an_error_at_its_line(tmp_path: Path, old: str, new: str,
                                                       says: str) -> None:
    assert old in _FILE
    text = _FILE.replace(old, new, 1)
    line = text[:text.index(new)].count("\n") + 1 + new.count("\n")  # new's last line
    path = _write(tmp_path, text)
    problems = check_robot_file(path)
    assert [(p.path, p.line) for p in problems] == [(str(path), line)], problems
    assert says in problems[0].message, problems
    with pytest.raises(SpecError):
        load_robot(path)


def test_an_added_gripper_does_not_take_a_name_the_urdf_has(tmp_path: Path) -> None:
    urdf = _URDF.replace('<link name="wrist"/>', '<link name="wrist"/><link name="hand_palm"/>'
                         '<joint name="palm" type="fixed"><parent link="wrist"/>'
                         '<child link="hand_palm"/></joint>')
    path = _write(tmp_path, urdf=urdf)
    problems = check_robot_file(path)
    assert any("the URDF has ['hand_palm'] already: eaog names the gripper's links" in p.message
               and p.line == _FILE[:_FILE.index("palm = ")].count("\n") + 1
               for p in problems), problems


def test_the_tiago_file_describes_the_tiago_pybullet_loads() -> None:
    """The TIAGo's chain is arm_1..arm_7 to the added gripper's tool frame; its fit, reach and
    home (free of self-contact with its SRDF's pairs) hold for the model pybullet builds; the
    torso is held where the file says, the head camera is the Xtion's."""
    assert "tiago" in shipped_robots()
    tiago = load_robot("tiago")
    assert tiago.agents == ("arm", BASE_AGENT) and tiago.base_kind == "holonomic"
    arm = tiago.arm("arm")
    assert arm.joints == tuple(f"arm_{k}_joint" for k in range(1, 8))
    assert arm.tip == "arm_tool" and tiago.source_urdf.name == "tiago_no_hand.urdf"
    assert dict(tiago.hold) == {"torso_lift_joint": 0.2}
    assert tiago.cameras[0].link == "xtion_rgb_optical_frame"
    commands = (0.005, 0.02, 0.0425)
    gaps, sides, reach, contact = _measure(tiago, "arm", commands)
    assert gaps == pytest.approx([arm.gripper.gap_for_command(c) for c in commands], abs=0.003)
    assert arm.gripper.gap_for_command(arm.gripper.max_command) == pytest.approx(0.087)
    assert sides == pytest.approx([gaps[-1] / 2] * 2, abs=1e-6)
    assert reach == pytest.approx(arm.gripper.fingertip_reach, abs=1e-6)
    assert contact > -1e-3
