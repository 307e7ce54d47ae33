"""Robot files: the PR2's loads and agrees with the services' model of it; a broken file is a
FILE:LINE error at the line that is wrong, before any process starts; a user's robot with
its own URDF beside the file loads from anywhere."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eaog.graphs.robot import (
    BASE_AGENT,
    ROBOTS_DIR,
    check_robot_file,
    load_robot,
    shipped_robot,
    shipped_robots,
)
from eaog.graphs.spec import SpecError

PR2_FILE = ROBOTS_DIR / "pr2.toml"
PR2_TEXT = PR2_FILE.read_text()


def test_the_pr2_file_describes_the_pr2_pybullet_loads() -> None:
    """The file's chains, tool frames and gripper fit hold for the URDF as pybullet builds it:
    the arm joints are the chain's, the tool frame is where IK puts the tool, and the gap the
    file's fit gives for a command is the gap between the fingertips (within 3 mm)."""
    import pybullet as p

    from eaog.services.pr2.model import RobotBody, connect

    pr2 = load_robot("pr2")
    assert "pr2" in shipped_robots()
    assert pr2.agents == ("right_arm", "left_arm", BASE_AGENT)
    client = connect()
    try:
        robot = RobotBody(client, pr2)
        for arm in pr2.arms:
            assert [robot.joint_name[j] for j in robot.arm_joints(arm.agent)] == list(arm.joints)
            assert robot.get_arm(arm.agent) == pytest.approx(arm.home)
            assert robot.link_name[robot.tool_link(arm.agent)] == arm.tip
            side = arm.tip[0]  # r_gripper_tool_frame: the right hand's fingertips are r_...
            tips = [robot.link[f"{side}_gripper_{f}_finger_tip_link"] for f in "lr"]
            for command in (0.1, 0.3, 0.5):
                robot.set_joints(robot.finger_joints(arm.agent), [command] * 4)
                closest = p.getClosestPoints(robot.body, robot.body, 0.5, *tips,
                                             physicsClientId=client)
                gap = min(point[8] for point in closest)
                assert gap == pytest.approx(arm.gripper.gap_for_command(command), abs=0.003)
        torso = robot.joint["torso_lift_joint"]
        assert p.getJointState(robot.body, torso, physicsClientId=client)[0] == \
            pytest.approx(dict(pr2.hold)["torso_lift_joint"])
    finally:
        p.disconnect(physicsClientId=client)
    with pytest.raises(ValueError, match="not an arm of the pr2"):
        pr2.arm(BASE_AGENT)


def _broken(tmp_path: Path, old: str, new: str) -> tuple[Path, int]:
    """The PR2's file with ``old`` replaced by ``new`` (first occurrence), beside nothing else:
    its URDF comes from example-robot-data, so it loads from anywhere. Returns the path and
    the line the change is on."""
    assert old in PR2_TEXT, old
    text = PR2_TEXT.replace(old, new, 1)
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path, text[:text.index(new)].count("\n") + 1


@pytest.mark.parametrize(("old", "new", "says"), [
    ('tip = "r_gripper_tool_frame"', 'tip = "r_gripper_tool_frme"',
     "the URDF has no link 'r_gripper_tool_frme' (did you mean 'r_gripper_tool_frame'"),
    ('tip = "r_gripper_tool_frame"', 'tip = "fl_caster_rotation_link"',
     "the chain does not connect: 'fl_caster_rotation_link' does not hang from 'torso_lift_link'"),
    ("joints = { r_gripper_l_finger_joint = 1.0, r_gripper_r_finger_joint = 1.0, "
     "r_gripper_l_finger_tip_joint = 1.0, r_gripper_r_finger_tip_joint = 1.0 }",
     "joints = {}", "a gripper without fingers"),
    ("joints = { r_gripper_l_finger_joint = 1.0,", "joints = { l_gripper_l_finger_joint = 1.0,",
     "finger joint 'l_gripper_l_finger_joint' is not on right_arm's hand"),
    ('link = "wide_stereo_optical_frame"', 'link = "eye"', "the URDF has no link 'eye'"),
    ("home = [-1.7, 1.2, -1.5, -2.0, 0.0, -0.6, 0.0]", "home = [-1.7, 1.2, -1.5]",
     "home has 3 values; the chain moves 7 joints"),
    ("torso_lift_joint = 0.3", "torso_lift_joint = 3.0", "outside its limits"),
    ("head_pan_joint = 0.0", "base_link_joint = 0.0", "the URDF has no joint 'base_link_joint'"),
    ('urdf = "example-robot-data:pr2_description/urdf/pr2.urdf"', 'urdf = "pr2.urdf"',
     "no URDF file at"),
    ("payload_kg = 1.8", "wheels = 4\npayload_kg = 1.8", "unknown field `wheels`"),
    ("reach_z = [0.35, 1.25]", "reach_z = [1.25, 0.35]", "reach_z is [lowest, highest]"),
    ('kind = "holonomic"', 'kind = "tracked"', "Invalid enum value 'tracked'"),
    ("r_gripper_l_finger_joint = 1.0,", "r_gripper_l_finger_joint = 0.0,",
     "a factor of 0 never moves the finger"),
    ("max_gap = 0.09", "max_gap = 0.12", "the fit opens only 0.0938"),
    ("aim = { head_pan_joint = 0.0,", "aim = { torso_lift_joint = 0.3,",
     "joint 'torso_lift_joint' is held or an arm's"),
    ("handover = [0.50, 0.0, 0.90]", "handover = [0.50, 0.90]",
     "handover = [0.5, 0.9]: the point [x, y, z] (m) in the base's frame"),
    ("handover = [0.50, 0.0, 0.90]", "handover = [0.50, 0.0, 90.0]", "each within 5 m"),
    # a schema error inside one arm's table is at that arm's line, not the first `doc =`
    ('doc = "The left arm and its gripper."', 'wheels = 2\ndoc = "The left arm."',
     "arms.left_arm: Object contains unknown field `wheels`"),
])
def test_a_broken_robot_file_is_an_error_at_its_line(tmp_path: Path, old: str, new: str,
                                                     says: str) -> None:
    path, line = _broken(tmp_path, old, new)
    problems = check_robot_file(path)
    assert problems, f"{new!r} passed"
    assert any(says in p.message for p in problems), problems
    first = next(p for p in problems if says in p.message)
    assert (first.path, first.line) == (str(path), line), problems
    with pytest.raises(SpecError):
        load_robot(path)


_URDF = """<robot name="stick">
  <link name="base"><visual><geometry><box size="0.3 0.3 0.1"/></geometry></visual></link>
  <link name="upper"><visual><geometry><cylinder radius="0.03" length="0.4"/></geometry>
    </visual></link>
  <link name="hand"/>
  <link name="tool"/>
  <link name="finger_a"/>
  <link name="finger_b"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="hand"/>
    <origin xyz="0 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="hand"/><child link="tool"/>
    <origin xyz="0.1 0 0"/></joint>
  <joint name="finger_a_joint" type="prismatic"><parent link="hand"/><child link="finger_a"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
  <joint name="finger_b_joint" type="prismatic"><parent link="hand"/><child link="finger_b"/>
    <axis xyz="0 -1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
</robot>
"""

_STICK = """[robot]
name = "stick"
title = "A two-joint arm on a fixed stand"
urdf = "models/stick.urdf"
payload_kg = 0.5

[base]
kind = "fixed"
link = "base"

[arms.arm]
doc = "The only arm."
root = "base"
tip = "tool"
home = [0.0, 0.5]
reach_z = [0.1, 0.6]

[arms.arm.gripper]
joints = { finger_a_joint = 1.0, finger_b_joint = 1.0 }
touch_links = ["finger_a", "finger_b"]
gap_per_unit = 2.0
max_command = 0.04
max_gap = 0.08
fingertip_reach = 0.02
"""


def test_a_urdf_that_is_no_tree_is_an_error_not_a_hang(tmp_path: Path) -> None:
    (tmp_path / "models").mkdir()
    (tmp_path / "stick.toml").write_text(_STICK)
    loop = _URDF.replace('<joint name="elbow" type="revolute"><parent link="upper"/>',
                         '<joint name="back" type="fixed"><parent link="hand"/>'
                         '<child link="base"/></joint>\n'
                         '  <joint name="elbow" type="revolute"><parent link="upper"/>')
    (tmp_path / "models" / "stick.urdf").write_text(loop)
    problems = check_robot_file(tmp_path / "stick.toml")
    assert [p.line for p in problems] == [4]  # the urdf = line
    assert "the URDF's joints form a cycle through link" in problems[0].message
    twice = _URDF.replace('<child link="finger_b"/>', '<child link="finger_a"/>')
    (tmp_path / "models" / "stick.urdf").write_text(twice)
    problems = check_robot_file(tmp_path / "stick.toml")
    assert "link 'finger_a' hangs from two joints" in problems[0].message


def test_the_handover_point_is_a_two_armed_robots(tmp_path: Path) -> None:
    """The handover point is two arms' meeting place: the PR2's file names it, a one-armed
    robot's naming one is an error at its line (the ring skill refuses a give without it)."""
    path = write_stick(tmp_path)
    path.write_text(_STICK.replace("payload_kg = 0.5",
                                   "payload_kg = 0.5\nhandover = [0.4, 0, 0.5]"))
    problems = check_robot_file(path)
    assert [(p.line, p.message) for p in problems] == [
        (6, "handover: a robot with one arm hands nothing over (leave it out)")]
    assert shipped_robot("pr2").handover == (0.50, 0.0, 0.90)
    assert shipped_robot("panda").handover is None


def test_motions_are_timed_at_the_urdfs_velocity_limits_or_the_arms_max_speed(
        tmp_path: Path) -> None:
    """Each step of a trajectory takes what its slowest joint needs: the PR2's arm at its
    URDF's limits, a base at its speed or turn rate; a URDF without velocity limits needs
    its file to say the arm's max_speed, which caps them otherwise."""
    import math

    pr2 = shipped_robot("pr2")
    arm = pr2.arm("right_arm")
    assert arm.speeds[0] == pytest.approx(2.088)  # r_shoulder_pan_joint's velocity limit
    moved = [arm.home, [arm.home[0] + 1.0, *arm.home[1:]]]
    assert pr2.motion_s("right_arm", arm.joints, moved) == pytest.approx(1.0 / 2.088)
    assert pr2.motion_s("right_arm", arm.joints, [*moved, arm.home]) == \
        pytest.approx(2.0 / 2.088)
    assert pr2.motion_s("base", pr2.base_joints, [[0, 0, 0], [1.0, 0, 0]]) == \
        pytest.approx(1.0 / pr2.base_speed_m_s)
    assert pr2.motion_s("base", pr2.base_joints, [[0, 0, 0], [0, 0, math.pi]]) == \
        pytest.approx(math.pi / pr2.base_turn_rad_s)
    path = write_stick(tmp_path)
    assert load_robot(path).arm("arm").speeds == (1.0, 1.0)  # its URDF's
    path.write_text(_STICK.replace("reach_z = [0.1, 0.6]",
                                   "reach_z = [0.1, 0.6]\nmax_speed = 0.5"))
    assert load_robot(path).arm("arm").speeds == (0.5, 0.5)
    (tmp_path / "models" / "stick.urdf").write_text(_URDF.replace(' velocity="1"', ""))
    path.write_text(_STICK)
    problems = check_robot_file(path)
    assert any("has no velocity limit in the URDF: give the arm a max_speed" in p.message
               for p in problems), problems


def write_stick(folder: Path) -> Path:
    """The ``stick`` robot (a fixed two-joint arm, its URDF in ``models/``) in ``folder``."""
    (folder / "models").mkdir(exist_ok=True)
    (folder / "models" / "stick.urdf").write_text(_URDF)
    path = folder / "stick.toml"
    path.write_text(_STICK)
    return path


def test_a_users_robot_with_its_urdf_beside_the_file_loads_from_anywhere(
        tmp_path: Path) -> None:
    path = write_stick(tmp_path)
    assert check_robot_file(path) == []
    stick = load_robot(path)
    assert stick.agents == ("arm",)  # a fixed base is no agent
    assert stick.arm("arm").joints == ("shoulder", "elbow")
    assert stick.arm("arm").gripper.command_for_gap(0.05) == pytest.approx(0.025)
    assert stick.arm("arm").gripper.command_for_gap(1.0) == 0.04  # within its range
    assert stick.urdf == tmp_path / "models" / "stick.urdf"
    twice = _STICK + _STICK[_STICK.index("[arms.arm]"):].replace("[arms.arm", "[arms.again")
    path.write_text(twice)
    problems = check_robot_file(path)
    second_root = twice[:twice.rindex('root = "base"')].count("\n") + 1
    assert [p.line for p in problems] == [second_root]
    assert "arms arm and again share ['shoulder', 'elbow']" in problems[0].message


def _eaog(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eaog.deploy.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120, check=False)


def test_eaog_robot_check_says_ok_or_file_line_and_render_draws_the_robot(
        tmp_path: Path) -> None:
    from PIL import Image

    ok = _eaog("robot", "check", "pr2", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert "pr2 (holonomic base; right_arm: 7 joints" in ok.stdout
    path, line = _broken(tmp_path, 'link = "wide_stereo_optical_frame"', 'link = "eye"')
    bad = _eaog("robot", "check", str(path), cwd=tmp_path)
    assert bad.returncode == 1
    assert f"{path}:{line}: the URDF has no link 'eye'" in bad.stderr
    assert "Traceback" not in bad.stderr
    unknown = _eaog("robot", "check", "r2d2", cwd=tmp_path)
    assert unknown.returncode == 1 and "no robot named 'r2d2'" in unknown.stderr

    drawn = _eaog("robot", "render", "pr2", "-o", "pr2.png", cwd=tmp_path)
    assert drawn.returncode == 0, drawn.stderr
    image = Image.open(tmp_path / "pr2.png").convert("RGB")
    colours = image.getcolors(maxcolors=1 << 20) or []
    white = sum(n for n, rgb in colours if min(rgb) > 245)
    assert white < 0.9 * image.width * image.height  # the robot is in the picture
    # the agents' frames are drawn: pure axis colours appear
    assert any(rgb == (220, 30, 30) for _, rgb in colours)
    assert any(rgb == (30, 60, 220) for _, rgb in colours)


def test_the_render_draws_a_root_link_frame_at_the_link_not_at_its_centre_of_mass(
        tmp_path: Path) -> None:
    """pybullet's base pose is the root link's centre of mass (the Panda's is 4 cm behind
    and 5 cm above its frame): the frame drawn is the link's own."""
    import pybullet as p

    from eaog.services.pr2.model import RobotBody, connect
    from eaog.services.pr2.render import agent_frames

    (tmp_path / "models").mkdir()
    offset = _URDF.replace('<link name="base">', '<link name="base"><inertial><origin '
                           'xyz="0.1 0 0.2"/><mass value="2"/><inertia ixx="1" ixy="0" '
                           'ixz="0" iyy="1" iyz="0" izz="1"/></inertial>')
    (tmp_path / "models" / "stick.urdf").write_text(offset)
    (tmp_path / "stick.toml").write_text(_STICK)
    stick = load_robot(tmp_path / "stick.toml")
    client = connect()
    try:
        body = RobotBody(client, stick, self_collision=False)  # at home
        com = p.getBasePositionAndOrientation(body.body, physicsClientId=client)[0]
        assert com == pytest.approx((0.1, 0.0, 0.2))  # what pybullet calls the base pose
        frames = {label: position for label, position, _ in agent_frames(body)}
    finally:
        p.disconnect(physicsClientId=client)
    assert frames["fixed base"] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    # the tool: 0.1 m along the hand's x, the elbow turned 0.5 rad about y, 0.5 m up
    assert frames["arm"] == pytest.approx((0.1 * math.cos(0.5), 0.0, 0.5 - 0.1 * math.sin(0.5)),
                                          abs=1e-6)


def test_a_tool_frame_on_the_tip_is_a_link_every_service_sees(tmp_path: Path) -> None:
    """The Panda's TCP approaches along z; its file turns eaog's tool frame (x approach, y
    closing) onto it, which a derived copy of the URDF carries as a link: at home the hand
    points down, so the tool's x axis does; IK puts the tool top-down over a table."""
    import pybullet as p

    from eaog.services.pr2.ik import ArmIK, topdown_quat
    from eaog.services.pr2.model import RobotBody, connect

    panda = load_robot("panda")
    arm = panda.arm("arm")
    assert arm.tip == "arm_tool" and panda.source_urdf.name == "panda.urdf"
    assert panda.urdf != panda.source_urdf and '<link name="arm_tool"' in panda.urdf.read_text()
    assert panda.agents == ("arm",)
    client = connect()
    try:
        body = RobotBody(client, panda)
        _, orientation = body.tool_pose("arm")
        approach = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)[:, 0]
        assert approach == pytest.approx((0.0, 0.0, -1.0), abs=0.02)
        ik = ArmIK(body, "arm")
        target = (0.5, 0.0, 0.35)
        q = ik.solve(target, topdown_quat(0.3), seeds=[arm.home])
        assert q is not None
        body.set_arm("arm", q)
        assert body.tool_pose("arm")[0] == pytest.approx(target, abs=0.01)
    finally:
        p.disconnect(physicsClientId=client)
    # a link of that name in the URDF already: refused at the arm's tool, not shadowed
    path = write_stick(tmp_path)
    (tmp_path / "models" / "stick.urdf").write_text(
        _URDF.replace('<link name="tool"/>', '<link name="tool"/><link name="arm_tool"/>'))
    path.write_text(_STICK.replace('tip = "tool"\n', 'tip = "tool"\ntool = { rpy = [0, 1, 0] }\n'))
    problems = check_robot_file(path)
    assert [(p.line, p.message) for p in problems] == [
        (_STICK[:_STICK.index('tip = "tool"')].count("\n") + 2,  # the tool = line
         "the URDF has a link 'arm_tool' already: eaog names the frame link it adds so")]


def test_a_camera_mounted_on_a_link_looks_where_its_file_says() -> None:
    """The Panda's camera stands 1.3 m ahead of its mount, 1 m up: the derived URDF carries
    its optical frame as a link, whose z axis (forward) points at the table before the arm
    and whose y axis (image down) points to the near side."""
    import pybullet as p

    from eaog.services.pr2.model import RobotBody, connect

    panda = load_robot("panda")
    (camera,) = panda.cameras
    assert camera.link == "camera_stand"
    client = connect()
    try:
        body = RobotBody(client, panda)
        position, orientation = body.link_pose(body.link[camera.link])
    finally:
        p.disconnect(physicsClientId=client)
    assert position == pytest.approx((1.3, 0.0, 1.0), abs=1e-6)
    axes = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    toward = np.array([0.45, 0.0, 0.2]) - np.array(position)
    assert axes[:, 2] == pytest.approx(toward / np.linalg.norm(toward), abs=1e-4)
    assert axes[:, 1][0] > 0 and axes[:, 1][2] < 0  # image down: nearer and lower
