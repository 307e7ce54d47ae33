"""Fixed joints a robot file makes move (``[joints.NAME]``): the derived URDF every service
loads has them revolute or prismatic where the file says, ``fixed_at`` puts the URDF's pose
at that value, the gripper table may name them, a mistake in a table is an error at its line;
and the Kinova Jaco2, whose URDF declares its fingers fixed, is the robot its file says."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from eaog.graphs.robot import check_robot_file, load_robot, shipped_robots
from eaog.graphs.spec import SpecError

# A two-joint arm whose fingers hang from fixed joints (as the Jaco2's in example-robot-data):
# finger_a turned 0.5 rad about z (its pose in the URDF), finger_b shifted 0.02 m along y.
_URDF = """<robot name="claw">
  <link name="base"><visual><geometry><box size="0.3 0.3 0.1"/></geometry></visual></link>
  <link name="upper"/>
  <link name="wrist"/>
  <link name="tool"/>
  <link name="finger_a"><collision><origin xyz="0.03 0 0"/><geometry><box
    size="0.06 0.01 0.01"/></geometry></collision></link>
  <link name="finger_b"><collision><origin xyz="0.03 0 0"/><geometry><box
    size="0.06 0.01 0.01"/></geometry></collision></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="wrist"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="wrist"/><child link="tool"/>
    <origin xyz="0.1 0 0"/></joint>
  <joint name="finger_a_joint" type="fixed"><parent link="wrist"/><child link="finger_a"/>
    <origin xyz="0.05 0.03 0" rpy="0 0 0.5"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="1" effort="2" velocity="1"/></joint>
  <joint name="finger_b_joint" type="fixed"><parent link="wrist"/><child link="finger_b"/>
    <origin xyz="0.05 -0.02 0"/></joint>
</robot>
"""

_FILE = """[robot]
name = "claw"
title = "A two-joint arm whose URDF fixes its fingers"
urdf = "claw.urdf"
payload_kg = 0.5

[base]
kind = "fixed"
link = "base"

[joints.finger_a_joint]
kind = "revolute"
axis = [0.0, 0.0, -1.0]
lower = 0.0
upper = 1.0
fixed_at = 0.5

[joints.finger_b_joint]
kind = "prismatic"
axis = [0.0, -1.0, 0.0]
lower = 0.0
upper = 0.04

[arms.hand]
doc = "The arm and its fingers."
root = "base"
tip = "tool"
home = [0.0, 0.5]
reach_z = [0.1, 0.6]

[arms.hand.gripper]
joints = { finger_a_joint = 1.0, finger_b_joint = 0.04 }
touch_links = ["finger_a", "finger_b"]
gap_per_unit = 0.05
max_command = 1.0
max_gap = 0.05
fingertip_reach = 0.01
"""


def _write(folder: Path, text: str = _FILE) -> Path:
    (folder / "claw.urdf").write_text(_URDF)
    path = folder / "claw.toml"
    path.write_text(text)
    return path


def test_fixed_joints_a_file_frees_move_in_the_derived_urdf(tmp_path: Path) -> None:
    import pybullet as p

    from eaog.services.pr2.model import RobotBody, connect

    path = _write(tmp_path)
    assert check_robot_file(path) == []
    model = load_robot(path)
    assert model.urdf != model.source_urdf
    joints = {j.get("name"): j for j in ET.parse(model.urdf).getroot().findall("joint")}
    a, b = joints["finger_a_joint"], joints["finger_b_joint"]
    assert (a.get("type"), b.get("type")) == ("revolute", "prismatic")
    limit = a.find("limit")
    assert limit is not None and limit.get("effort") == "2"  # the URDF's own effort kept
    assert (limit.get("lower"), limit.get("upper")) == ("0", "1")
    axis = b.find("axis")
    assert axis is not None and axis.get("xyz") == "0 -1 0"
    client = connect()
    try:
        body = RobotBody(client, model)
        fingers = body.finger_joints("hand")
        state = p.getJointInfo(body.body, fingers[0], physicsClientId=client)
        assert state[2] == p.JOINT_REVOLUTE and (state[8], state[9]) == (0.0, 1.0)
        # at fixed_at finger_a stands where the URDF fixed it (0.5 rad about the wrist's z);
        # the file's axis is -z: at 0 it is turned 0.5 rad further, at 1 square with the wrist
        wrist = body.link_pose(body.link["wrist"])
        for value, yaw in ((0.5, 0.5), (0.0, 1.0), (1.0, 0.0)):
            body.set_joints(fingers, [value, 0.0])
            pose = body.link_pose(body.link["finger_a"])
            local = p.multiplyTransforms(*p.invertTransform(*wrist), *pose)
            assert local[0] == pytest.approx((0.05, 0.03, 0.0), abs=1e-6)
            turned = p.getEulerFromQuaternion(local[1])
            assert turned == pytest.approx((0.0, 0.0, yaw), abs=1e-6)
        body.set_joints(fingers, [0.5, 0.03])
        pose = body.link_pose(body.link["finger_b"])
        local = p.multiplyTransforms(*p.invertTransform(*wrist), *pose)
        assert local[0] == pytest.approx((0.05, -0.05, 0.0), abs=1e-6)
    finally:
        p.disconnect(physicsClientId=client)


@pytest.mark.parametrize(("old", "new", "says"), [
    ("[joints.finger_b_joint]", "[joints.finger_c_joint]",
     "joints: the URDF has no joint 'finger_c_joint' (did you mean"),
    ("[joints.finger_b_joint]", "[joints.elbow]",
     "joints: 'elbow' is revolute in the URDF already: [joints] makes only fixed joints move"),
    ("upper = 1.0\n", "upper = -1.0\n", "joints: finger_a_joint's limits [0, -1]: lower < upper"),
    ("upper = 0.04", "upper = 3.0", "joints: finger_b_joint's limits [0, 3]: lower < upper, "
     "each within ±2 m"),
    ("fixed_at = 0.5", "fixed_at = 1.5", "joints: finger_a_joint's fixed_at 1.5 (where the "
     "URDF fixes it) is outside its limits [0, 1]"),
    ("axis = [0.0, -1.0, 0.0]", "axis = [0.0, 0.0, 0.0]",
     "joints: axis is three numbers, not all 0"),
    ('kind = "prismatic"', 'kind = "floating"', "joints.finger_b_joint: Invalid enum value"),
    ('kind = "prismatic"', 'kind = "prismatic"\nspeed = 2', "unknown field `speed`"),
])
def test_a_broken_joints_table_is_an_error_at_its_line(tmp_path: Path, old: str, new: str,
                                                        says: str) -> None:
    assert old in _FILE
    text = _FILE.replace(old, new, 1)
    line = text[:text.index(new)].count("\n") + 1 + new.rstrip("\n").count("\n")
    path = _write(tmp_path, text)
    problems = check_robot_file(path)
    assert problems and (problems[0].path, problems[0].line) == (str(path), line), problems
    assert says in problems[0].message, problems
    with pytest.raises(SpecError):
        load_robot(path)


def test_a_freed_joint_without_an_axis_asks_for_one(tmp_path: Path) -> None:
    text = _FILE.replace('axis = [0.0, -1.0, 0.0]\n', "", 1)
    path = _write(tmp_path, text)
    problems = check_robot_file(path)
    assert [p.line for p in problems] == [text[:text.index("[joints.finger_b")].count("\n") + 1]
    assert "finger_b_joint declares no axis in the URDF: give one" in problems[0].message


def test_a_gripper_on_fixed_joints_the_file_does_not_free_cannot_move(tmp_path: Path) -> None:
    text = _FILE.replace("[joints.finger_a_joint]", "[joints.unused]", 1)
    path = _write(tmp_path, text)
    messages = [p.message for p in check_robot_file(path)]
    assert any("joint 'finger_a_joint' is fixed: it cannot move" in m for m in messages)


def _closest_gap(body: object, a: int, b: int) -> float:
    import pybullet as p

    from eaog.services.pr2.model import RobotBody

    assert isinstance(body, RobotBody)
    return float(min(c[8] for c in p.getClosestPoints(body.body, body.body, 0.5, a, b,
                                                      physicsClientId=body.client)))


def test_the_kinova_file_describes_the_jaco2_pybullet_loads() -> None:
    """The Jaco2's chain is its six joints to the tool frame between the fingertips; its
    fingers, fixed in example-robot-data's URDF, move; the gap fit holds within 3 mm for the
    distal links pybullet builds over the range Hanoi's rims use; home is free of
    self-contact; the tool frame is between the fingertips, x out of the hand."""
    import pybullet as p

    from eaog.services.pr2.collision import ArmChecker

    assert "kinova" in shipped_robots()
    kinova = load_robot("kinova")
    assert kinova.agents == ("arm",) and kinova.base_kind == "fixed"
    arm = kinova.arm("arm")
    assert arm.joints == tuple(f"j2s6s200_joint_{k}" for k in range(1, 7))
    assert arm.tip == "arm_tool" and kinova.source_urdf.name == "kinova.urdf"
    with ArmChecker(kinova, "arm", []) as checker:
        assert checker.valid(arm.home), checker.colliding_pairs(arm.home)
        body = checker.robot
        tips = [body.link[f"j2s6s200_link_finger_tip_{k}"] for k in (1, 2)]
        fingers = body.finger_joints("arm")
        for command in (0.2, 0.4, 0.6):
            body.set_joints(fingers, [command * f for _, f in arm.gripper.joints])
            assert _closest_gap(body, *tips) == pytest.approx(
                arm.gripper.gap_for_command(command), abs=0.003)
        widest = arm.gripper.max_command
        body.set_joints(fingers, [widest * f for _, f in arm.gripper.joints])
        assert _closest_gap(body, *tips) >= arm.gripper.max_gap  # it opens as wide as it says
        position, orientation = body.tool_pose("arm")
        axes = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        wrist = body.link_pose(body.link["j2s6s200_link_6"])[0]
        assert ((np.array(wrist) - position) @ axes)[0] < -0.15  # x points out of the hand
        for tip in tips:  # the fingertips either side of the tool frame, across y
            where = (np.array(body.link_pose(tip)[0]) - position) @ axes
            assert abs(where[1]) > 0.005 and abs(where[2]) < 0.01
