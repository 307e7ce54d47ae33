"""Any robot a scene holds is a body: a fixed one-arm robot (the ``stick`` of the robot-file
tests, its URDF beside its file) loads as a ``RobotBody`` and as the simulator's robot, and
stands where the scene puts it, with no base agent and no base joints."""

from __future__ import annotations

import math
from pathlib import Path

import pybullet as p
import pytest

from eaog.graphs.scene import scene_of
from eaog.protocol.messages import ExecuteRequest, FailureReason, Outcome, Trajectory
from eaog.services.pr2.model import RobotBody, connect
from eaog.services.world.sim import RobotSim
from tests.conftest import GRAPHS
from tests.graphs.test_robot_file import write_stick


def _stick_scene(tmp_path: Path) -> Path:
    """The tidy scene with the stick robot at (0.5, -0.2), turned 0.3 rad."""
    write_stick(tmp_path)
    text = (GRAPHS / "tidy.scene.toml").read_text(encoding="utf-8")
    path = tmp_path / "tidy.scene.toml"
    path.write_text(text.replace('id = "pr2"\nmodel = "pr2"\npose = [0.0, 0.0, 0.0]',
                                 'id = "stick"\nmodel = "stick.toml"\npose = [0.5, -0.2, 0.3]'))
    return path


def test_a_fixed_one_arm_robot_stands_at_its_scene_pose(tmp_path: Path) -> None:
    robot = scene_of(_stick_scene(tmp_path), {"boxes": 2}).robots[0]
    assert (robot.id, robot.model.agents, robot.model.base_joints) == ("stick", ("arm",), ())
    client = connect()
    try:
        body = RobotBody(client, robot.model, pose=robot.pose)
        (x, y, z), orn = body.link_pose(-1)
        assert (x, y, z) == pytest.approx((0.5, -0.2, 0.0))
        assert p.getEulerFromQuaternion(orn)[2] == pytest.approx(0.3)
        assert body.base == pytest.approx((0.5, -0.2, 0.3))
        assert body.get_arm("arm") == pytest.approx([0.0, 0.5])  # home
        positions = body.joint_positions()
        assert set(positions) == {"shoulder", "elbow", "finger_a_joint", "finger_b_joint"}
        assert not body.has_joint("base_x")
        body.set_gripper_gap("arm", 0.05)
        assert body.get_joint_positions(["finger_a_joint"])["finger_a_joint"] == \
            pytest.approx(0.025)
        with pytest.raises(ValueError, match="the stick's base is fixed"):
            body.set_base((0.0, 0.0, 0.0))
    finally:
        p.disconnect(physicsClientId=client)


def test_the_simulator_runs_a_fixed_one_arm_robot(tmp_path: Path) -> None:
    scene = scene_of(_stick_scene(tmp_path), {"boxes": 2})
    robot = scene.robots[0]
    with RobotSim(None, [], model=robot.model, pose=robot.pose) as sim:
        assert sim.base == pytest.approx((0.5, -0.2, 0.3))
        assert "base_x" not in sim.joint_states().names
        ack = sim.execute(ExecuteRequest("move", "arm", Trajectory(["shoulder", "elbow"],
                                                                   [[0.2, 0.4]])))
        assert ack.outcome is Outcome.SUCCEEDED, ack
        assert sim.arm_positions("arm") == pytest.approx([0.2, 0.4])
        drive = sim.execute(ExecuteRequest("drive", "base", Trajectory(
            ["base_x", "base_y", "base_yaw"], [[0.0, 0.0, math.pi]])))
        assert (drive.outcome, drive.reason) == (Outcome.REJECTED,
                                                 FailureReason.INVALID_REQUEST)
        assert "not an agent of the robot (arm)" in drive.detail
        with pytest.raises(ValueError, match="the stick has no camera"):
            sim.camera_frame()


def test_a_fixed_robots_planned_world_has_no_base_joints(tmp_path: Path) -> None:
    from eaog.services.tmp_interface.state import PlanState

    model = scene_of(_stick_scene(tmp_path), {"boxes": 2}).robots[0].model
    state = PlanState(arms={"arm": [0.0, 0.5]}, gaps={"arm": 0.04}, held={}, poses={},
                      objects={}, joint_names={"arm": ["shoulder", "elbow"]},
                      base=[0.5, -0.2, 0.3])
    joints, _ = state.overrides("arm", model)
    assert set(joints) == {"finger_a_joint", "finger_b_joint"}


def test_a_root_link_whose_centre_of_mass_is_off_its_frame_stands_at_its_pose(
        tmp_path: Path) -> None:
    """pybullet's base pose is the root link's centre of mass (the Panda's is 4 cm behind and
    5 cm above its frame): the body stands, and reports its base, by the link's own frame, so
    its tool is where the same robot without the offset has it."""
    from tests.graphs.test_robot_file import _URDF

    robot = scene_of(_stick_scene(tmp_path), {"boxes": 2}).robots[0]
    client = connect()
    try:
        plain = RobotBody(client, robot.model, pose=robot.pose).tool_pose("arm")
    finally:
        p.disconnect(physicsClientId=client)
    (tmp_path / "models" / "stick.urdf").write_text(_URDF.replace(
        '<link name="base">', '<link name="base"><inertial><origin xyz="0.1 0 0.2"/>'
        '<mass value="2"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/>'
        '</inertial>'))
    client = connect()  # a client of its own: pybullet keeps what it read of a file
    try:
        offset = RobotBody(client, robot.model, pose=robot.pose)
        assert p.getBasePositionAndOrientation(offset.body, physicsClientId=client)[0] != \
            pytest.approx((0.5, -0.2, 0.0), abs=0.05)  # pybullet's: the centre of mass
        assert offset.link_pose(-1)[0] == pytest.approx((0.5, -0.2, 0.0), abs=1e-6)
        assert offset.tool_pose("arm")[0] == pytest.approx(plain[0], abs=1e-6)
        assert offset.tool_pose("arm")[1] == pytest.approx(plain[1], abs=1e-6)
    finally:
        p.disconnect(physicsClientId=client)
