"""A planner of one robot's arm plans around the scene's other robots as the KB last
measured them: a goal inside another robot is refused naming that robot's link, and the same
goal plans once the KB has that robot elsewhere. Measured joints come from a world holding
both robots, as the stack's would."""

from __future__ import annotations

import math
from collections.abc import Iterator

import msgspec
import pytest

from eaog.graphs.robot import shipped_robot
from eaog.graphs.scene_model import SceneRobot
from eaog.protocol.messages import (
    KbSnapshot,
    Outcome,
    PlanRequest,
    RobotState,
    Stamp,
)
from eaog.services.motion_planner.service import MotionPlanner
from eaog.services.pr2.others import OtherRobot
from eaog.services.world.sim import RobotSim

PR2 = shipped_robot("pr2")
#: Robot b faces robot a this close (base centres, m): a's arm held straight out meets b's.
FACING = (0.75, -0.1, math.pi)


def state(sim: RobotSim, robot: str) -> RobotState:
    joints = sim.joint_states(robot=robot)
    return RobotState(joint_names=list(joints.names), joint_positions=list(joints.positions))


@pytest.fixture(scope="module")
def world() -> Iterator[RobotSim]:
    with RobotSim(None, [], model=PR2, robot_id="a",
                  more_robots=[SceneRobot("b", PR2, FACING)]) as sim:
        yield sim


def snapshot(revision: int, robots: dict[str, RobotState]) -> KbSnapshot:
    return KbSnapshot(revision=revision, stamp=Stamp(0), robots=robots)


def reach_out(start: list[float]) -> PlanRequest:
    """Straight out ahead, at shoulder height: where b's arms are."""
    goal = [0.0, 0.0, start[2], -0.15, *start[4:]]
    return msgspec.convert({"request_id": "out", "agent": "right_arm", "start": start,
                            "goal": {"type": "joint_goal", "positions": goal},
                            "kb_revision": 0, "seed": 1}, PlanRequest)


def test_a_goal_inside_another_robot_is_refused_and_plans_once_it_has_gone(
        world: RobotSim) -> None:
    start = world.arm_positions("right_arm", "a")
    measured = {"a": state(world, "a"), "b": state(world, "b")}
    with MotionPlanner(PR2, "right_arm", robot_id="a") as blind:
        blind.update_world(snapshot(1, measured))
        assert blind.plan(reach_out(start)).outcome is Outcome.SUCCEEDED  # b unseen
    with MotionPlanner(PR2, "right_arm", robot_id="a",
                       others={"b": OtherRobot(PR2, FACING)}) as planner:
        planner.update_world(snapshot(1, measured))
        refused = planner.plan(reach_out(start))
        assert refused.outcome is not Outcome.SUCCEEDED
        assert "b:" in refused.detail, refused.detail
        # The KB measures b driven away: the same goal is free.
        gone = dict(zip(measured["b"].joint_names, measured["b"].joint_positions,
                        strict=True))
        gone["base_x"] = 2.5
        planner.update_world(snapshot(2, {**measured, "b": RobotState(
            joint_names=list(gone), joint_positions=list(gone.values()))}))
        assert planner.plan(reach_out(start)).outcome is Outcome.SUCCEEDED


def test_a_drive_goes_around_another_robot_and_never_ends_on_it(world: RobotSim) -> None:
    """Robot b stands 1.2 m ahead of a: a's drive to 2.4 m ahead goes round b, every
    waypoint clear of it, and a goal where b stands is refused naming b."""
    from eaog.protocol.messages import JointGoal
    from eaog.services.motion_planner.base import BasePlanner, BasePlannerConfig

    ahead = (1.2, 0.0, math.pi)
    b = dict(zip(state(world, "b").joint_names, state(world, "b").joint_positions, strict=True))
    b.update(base_x=ahead[0], base_y=ahead[1], base_yaw=ahead[2])
    measured = {"b": RobotState(joint_names=list(b), joint_positions=list(b.values()))}
    with BasePlanner(PR2, BasePlannerConfig(bounds=(-1.5, 3.5, -2.5, 2.5)), robot_id="a",
                     others={"b": OtherRobot(PR2, FACING)}) as planner:
        planner.update_world(snapshot(1, measured))
        around = planner.plan(PlanRequest(request_id="around", agent="base",
                                          start=[0.0, 0.0, 0.0], goal=JointGoal([2.4, 0.0, 0.0]),
                                          seed=1, kb_revision=1))
        assert around.outcome is Outcome.SUCCEEDED and around.trajectory is not None
        points = around.trajectory.points
        assert max(abs(q[1]) for q in points) > 0.5  # round b, not through it
        assert all(planner.in_the_way(q) is None for q in points)
        onto = planner.plan(PlanRequest(request_id="onto", agent="base", start=[0.0, 0.0, 0.0],
                                        goal=JointGoal([1.2, 0.1, 0.0]), seed=3, kb_revision=1))
        assert onto.outcome is Outcome.INFEASIBLE and "robot b:" in onto.detail, onto.detail


def test_the_broad_phase_passes_over_a_robot_only_when_its_box_is_out_of_reach() -> None:
    """``OtherRobots.near`` with a circle around the asking robot skips the closest-points
    query for a robot whose box keeps out of it, and finds the same link as without it
    for one within it (the base's planner asks it of every state)."""
    from eaog.services.pr2.model import RobotBody, connect
    from eaog.services.pr2.others import OtherRobots

    client = connect()
    mover = RobotBody(client, PR2, self_collision=False)
    others = OtherRobots(client, {"b": OtherRobot(PR2, (2.0, 0.0, math.pi))})
    for x, hit in ((0.0, False), (1.4, True)):
        mover.set_base((x, 0.0, 0.0))
        plain = others.near(mover.body, 0.02)
        broad = others.near(mover.body, 0.02, around=(x, 0.0, 0.9))
        assert broad == plain and (plain is not None) == hit, (x, plain)
    # Moved, its box follows: the far robot, placed close, is found.
    mover.set_base((0.0, 0.0, 0.0))
    others.place({"b": {"base_x": 0.6, "base_y": 0.0, "base_yaw": math.pi}})
    assert others.near(mover.body, 0.02, around=(0.0, 0.0, 0.9)) is not None
