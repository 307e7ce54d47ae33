"""Two robots in one world: each moves in the same physics as the other, so an arm swung
into the other robot, or a base driven into it, stops at the step before the hit and names
the other robot's link; what one robot holds the other cannot take; the ground truth names
the holding hand by robot; a saved world resumes both robots."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from eaog.graphs.robot import shipped_robot
from eaog.graphs.scene_model import SceneRobot
from eaog.protocol.messages import (
    BoxShape,
    ExecuteRequest,
    FailureReason,
    GripperCommand,
    ObjectState,
    Outcome,
    Pose,
    Quat,
    Trajectory,
    Vec3,
)
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.world.sim import RobotSim, load_state, save_state

PR2 = shipped_robot("pr2")
#: Robot b stands this far in front of robot a, facing it (m): their arms' reach overlaps.
APART_M = 1.3


def box(oid: str, x: float, y: float) -> ObjectState:
    return ObjectState(object_id=oid, category="box", pose=Pose(Vec3(x, y, 0.03), Quat()),
                       size=Vec3(0.05, 0.05, 0.06), shape=BoxShape(Vec3(0.025, 0.025, 0.03)))


@pytest.fixture
def world() -> Iterator[RobotSim]:
    with RobotSim(None, [box("cube", 3.0, 3.0)], model=PR2, robot_id="a",
                  more_robots=[SceneRobot("b", PR2, (APART_M, 0.0, math.pi))]) as sim:
        yield sim


def arm(sim: RobotSim, robot: str, rid: str, change: dict[int, float]) -> ExecuteRequest:
    """Robot ``robot``'s right arm from where it is to there, with ``change`` (joint index:
    value) applied."""
    names = sim.robots[robot].robot.arm_joint_names("right_arm")
    start = sim.arm_positions("right_arm", robot)
    end = [change.get(i, start[i]) for i in range(len(start))]
    return ExecuteRequest(rid, "right_arm", Trajectory(names, [start, end]))


def test_both_robots_stand_in_one_world_with_their_own_ledgers(world: RobotSim) -> None:
    assert list(world.robots) == ["a", "b"]
    assert world.robots["b"].robot.base == pytest.approx((APART_M, 0.0, math.pi))
    ack = world.execute(arm(world, "b", "b1", {0: -2.0}), "b")
    assert ack.outcome is Outcome.SUCCEEDED, ack.detail
    assert (world.executed("a"), world.executed("b"), world.executed()) == (0, 1, 1)
    with pytest.raises(ValueError, match="no robot 'c'"):
        world.execute(arm(world, "a", "x", {}), "c")


def test_two_robots_that_start_inside_each_other_are_refused() -> None:
    with pytest.raises(ValueError, match=r"robots a and b overlap at the start: a's \S+ is "
                                         r"\d+ mm inside b's"):
        RobotSim(None, [], model=PR2, robot_id="a",
                 more_robots=[SceneRobot("b", PR2, (0.3, 0.0, 0.0))])


def test_a_base_driven_into_the_other_robot_stops_before_it(world: RobotSim) -> None:
    start = world.robots["a"].robot.base
    drive = ExecuteRequest("a-drive", BASE_AGENT, Trajectory(
        list(PR2.base_joints), [list(start), [APART_M - 0.1, 0.0, 0.0]]))
    ack = world.execute(drive, "a")
    assert (ack.outcome, ack.reason) == (Outcome.FAILED, FailureReason.EXECUTION_COLLISION)
    assert any(name.startswith("b:") for name in ack.hit), ack.hit
    x = world.robots["a"].robot.base[0]
    assert 0.0 < x < APART_M - 0.5  # it went some way, and stopped short of b


def test_an_arm_swung_into_the_other_robot_stops_and_names_its_link(world: RobotSim) -> None:
    # Robot b drives up until the two bases nearly touch: the arms' sweeps then overlap.
    b = world.robots["b"].robot.base
    close = ExecuteRequest("b-in", BASE_AGENT, Trajectory(
        list(PR2.base_joints), [list(b), [0.75, -0.1, math.pi]]))
    assert world.execute(close, "b").outcome is Outcome.SUCCEEDED
    swing = arm(world, "a", "a-swing", {0: 0.0, 1: 0.0, 3: -0.15})  # straight out, at b
    ack = world.execute(swing, "a")
    assert (ack.outcome, ack.reason) == (Outcome.FAILED, FailureReason.EXECUTION_COLLISION)
    assert any(name.startswith("b:") for name in ack.hit), ack.hit


def test_what_one_robot_holds_the_other_cannot_grasp(world: RobotSim) -> None:
    """Held by a, the cube is refused to b before b moves (a real hand would tear it away),
    and the ground truth says which robot's hand holds it."""
    embodied = world.robots["a"]
    embodied.grippers.grips.clear()
    tool = embodied.robot.tool_pose("right_arm")
    import pybullet as p
    p.resetBasePositionAndOrientation(world._bodies["cube"], tool[0], tool[1],
                                      physicsClientId=world.client)
    grasp = ExecuteRequest("a-grasp", "right_arm", Trajectory(
        embodied.robot.arm_joint_names("right_arm"), [world.arm_positions("right_arm", "a")]),
        GripperCommand.GRASP, "cube")
    assert world.execute(grasp, "a").outcome is Outcome.SUCCEEDED
    truth = {o.object_id: o for o in world.ground_truth()}
    assert truth["cube"].attached_to == "a:right_arm"
    steal = ExecuteRequest("b-grasp", "right_arm", Trajectory(
        world.robots["b"].robot.arm_joint_names("right_arm"),
        [world.arm_positions("right_arm", "b")]), GripperCommand.GRASP, "cube")
    ack = world.execute(steal, "b")
    assert (ack.outcome, ack.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
    assert "held by robot a" in ack.detail


def test_a_saved_world_resumes_both_robots(world: RobotSim, tmp_path: Path) -> None:
    """Both robots' joints and ledgers come back: a retry after the restart gets the first
    ack and runs nothing; a state of another world (one robot) is refused."""
    request = arm(world, "b", "b2", {0: -2.0})
    first = world.execute(request, "b")
    assert first.outcome is Outcome.SUCCEEDED
    save_state(tmp_path / "world.json", world.state())
    saved = load_state(tmp_path / "world.json")
    assert saved is not None
    with RobotSim(None, [box("cube", 3.0, 3.0)], model=PR2, robot_id="a",
                  more_robots=[SceneRobot("b", PR2, (APART_M, 0.0, math.pi))]) as again:
        again.restore(saved)
        assert again.arm_positions("right_arm", "b") == pytest.approx(
            world.arm_positions("right_arm", "b"))
        assert again.execute(request, "b") == first and again.executed("b") == 1
    with RobotSim(None, [box("cube", 3.0, 3.0)], model=PR2) as alone, \
            pytest.raises(ValueError, match="its robots"):
        alone.restore(saved)


def test_the_worlds_clock_lets_two_robots_move_at_the_same_time() -> None:
    """Told a time scale, the world takes each motion's time at the robot's speed limits,
    step by step (never less), and lets the other robot's motion go on meanwhile: the two
    motions overlap in time, and each ends where it would have at once."""
    import threading
    import time

    from eaog.services.world.node import WorldService

    with RobotSim(None, [box("cube", 3.0, 3.0)], model=PR2, robot_id="a",
                  more_robots=[SceneRobot("b", PR2, (2.0, 0.0, math.pi))]) as sim:
        service = WorldService(sim, motion_time_scale=1.0)
        requests = {r: arm(sim, r, f"{r}-slow", {0: -2.0}) for r in ("a", "b")}
        spans: dict[str, tuple[float, float]] = {}
        acks = {}

        def move(robot: str) -> None:
            began = time.monotonic()
            acks[robot] = service.execute_on(robot, "right_arm")(requests[robot])
            spans[robot] = (began, time.monotonic())

        threads = [threading.Thread(target=move, args=(r,)) for r in ("a", "b")]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60.0)
        assert all(acks[r].outcome is Outcome.SUCCEEDED for r in ("a", "b")), acks
        for robot, (began, ended) in spans.items():
            assert ended - began >= acks[robot].motion_s > 0.1  # the steps' times, never less
        assert max(b for b, _ in spans.values()) < min(e for _, e in spans.values())
        assert sim.arm_positions("right_arm", "a")[0] == pytest.approx(-2.0, abs=1e-6)
        assert sim.arm_positions("right_arm", "b")[0] == pytest.approx(-2.0, abs=1e-6)
