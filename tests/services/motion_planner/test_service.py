"""The motion planner service's core with the real PR2, Hanoi scene and OMPL: plans are
collision-free when re-checked densely in a world of their own, failures say why, and a
request is planned at most once."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from itertools import pairwise

import msgspec
import numpy as np
import pytest

from eaog.graphs.robot import shipped_robot
from eaog.protocol.messages import (
    AttachedObject,
    FailureReason,
    KbSnapshot,
    ObjectState,
    Outcome,
    PlanRequest,
    Pose,
    PoseGoal,
    RobotState,
    Stamp,
    Vec3,
)
from eaog.services.motion_planner.service import MotionPlanner, MotionPlannerConfig
from eaog.services.pr2 import grasp
from eaog.services.pr2.collision import ArmChecker
from eaog.services.pr2.ik import ArmIK, topdown_quat
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects, pose_from
from eaog.services.tmp_interface.skills import ring_grasp
from tests.pr2 import HOME

PR2_MODEL = shipped_robot("pr2")
#: Each arm pinches the rim on its own side of the ring during a handover.
HANDOVER_THETA = {"right_arm": -math.pi / 2, "left_arm": math.pi / 2}

AGENT = "right_arm"
LAYOUT = HanoiLayout(disks=3)
OBJECTS = hanoi_objects(LAYOUT)
TOP = LAYOUT.disk_center_on_rod("A", LAYOUT.disks - 1)
OUTER, HOLE = LAYOUT.outer_radius(1), LAYOUT.hole_radius
THETA = 5 * math.pi / 6
FINGERS = [f"r_gripper_{f}_joint" for f in ("l_finger", "r_finger", "l_finger_tip",
                                            "r_finger_tip")]


def joints(gap: float) -> dict[str, float]:
    return {**dict.fromkeys(FINGERS, PR2_MODEL.arms[0].gripper.command_for_gap(gap)),
            **dict(zip([f"r_{n}" for n in ("shoulder_pan_joint", "shoulder_lift_joint",
                                           "upper_arm_roll_joint", "elbow_flex_joint",
                                           "forearm_roll_joint", "wrist_flex_joint",
                                           "wrist_roll_joint")], HOME[AGENT], strict=True))}


OPEN = joints(ring_grasp.open_gap(OUTER, HOLE, 0.09))
CLOSED = joints(ring_grasp.closed_gap(OUTER, HOLE))


def snapshot(revision: int, objects: Sequence[ObjectState] = OBJECTS,
             robot: Mapping[str, float] = OPEN) -> KbSnapshot:
    return KbSnapshot(revision=revision, stamp=Stamp(0), objects=list(objects),
                      robots={"pr2": RobotState(joint_names=list(robot),
                                                joint_positions=list(robot.values()))})


def request(request_id: str, start: Sequence[float], goal: Sequence[float],
            **fields: object) -> PlanRequest:
    return msgspec.convert({"request_id": request_id, "agent": AGENT, "start": list(start),
                            "goal": {"type": "joint_goal", "positions": list(goal)},
                            "kb_revision": 1, "seed": 1, **fields}, PlanRequest,
                           from_attributes=True)


@pytest.fixture(scope="module")
def planner() -> Iterator[MotionPlanner]:
    with MotionPlanner(PR2_MODEL, AGENT) as mp:
        mp.update_world(snapshot(1))
        yield mp


@pytest.fixture(scope="module")
def poses(planner: MotionPlanner) -> dict[str, list[float]]:
    """Arm configurations found by IK in the planner's own world (fingers open)."""
    world = planner.world
    assert world is not None
    ik = ArmIK(world.robot, AGENT, seed=3)
    quat = ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA)[1]
    found = {
        "pregrasp": ik.solve(ring_grasp.pregrasp(TOP, OUTER, HOLE, THETA)[0], quat,
                             check=world.valid, best_of=3),
        "in_table": ik.solve((0.60, -0.15, LAYOUT.table_top - 0.02), topdown_quat(0.0)),
    }
    found["grasp"] = ik.solve(ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA)[0], quat,
                              seeds=[found["pregrasp"] or []], check=world.valid)
    found["lift"] = ik.solve(
        ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA, dz=LAYOUT.clear_z - TOP[2])[0], quat,
        seeds=[found["grasp"] or []])
    found["sunk"] = ik.solve(ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA, dz=-0.04)[0], quat,
                             seeds=[found["grasp"] or []])
    assert all(q is not None for q in found.values()), found
    return {k: v for k, v in found.items() if v is not None}


def assert_densely_valid(points: Sequence[Sequence[float]], robot: Mapping[str, float],
                         attached: AttachedObject | None = None, step: float = 0.002) -> None:
    """Re-check a trajectory every ``step`` rad in a checker of its own."""
    with ArmChecker(PR2_MODEL, AGENT, OBJECTS, joints=robot) as checker:
        if attached is not None:
            checker.attach_with_transform(attached.object_id, attached.grasp)
        for a, b in pairwise(points):
            n = max(1, math.ceil(float(np.max(np.abs(np.subtract(b, a)))) / step))
            for k in range(n + 1):
                q = [x + (y - x) * k / n for x, y in zip(a, b, strict=True)]
                assert checker.valid(q), (q, checker.colliding_pairs(q))


@pytest.mark.parametrize("try_direct", [True, False])
def test_home_to_pregrasp_above_rod_a(poses: dict[str, list[float]], try_direct: bool) -> None:
    config = MotionPlannerConfig(try_direct=try_direct)
    with MotionPlanner(PR2_MODEL, AGENT, config) as mp:
        mp.update_world(snapshot(1))
        result = mp.plan(request("home-pregrasp", HOME[AGENT], poses["pregrasp"]))
        assert result.outcome is Outcome.SUCCEEDED, result.detail
        assert result.reason is FailureReason.NONE and result.planner == "RRTConnect"
        assert result.trajectory is not None
        assert result.trajectory.joint_names == [n for n in OPEN if n not in FINGERS]
        points = result.trajectory.points
        assert points[0] == list(HOME[AGENT]) and points[-1] == poses["pregrasp"]
        assert_densely_valid(points, OPEN)
        assert mp.stats.attempts == 1 and mp.stats.successes == 1
        assert mp.stats.planning_s == pytest.approx(result.planning_s)


def test_lift_with_the_ring_attached(planner: MotionPlanner,
                                     poses: dict[str, list[float]]) -> None:
    world = planner.world
    assert world is not None
    ring_pose = world.object_pose("disk1")
    held = AttachedObject("disk1", pose_from(*grasp.object_in_tool(
        world.tool_pose(poses["grasp"]), ring_pose)))
    closed = {n: v for n, v in CLOSED.items() if n in FINGERS}
    lift = planner.plan(request("lift", poses["grasp"], poses["lift"], attached=held,
                                joints=closed))
    assert lift.outcome is Outcome.SUCCEEDED, lift.detail
    assert lift.trajectory is not None
    assert_densely_valid(lift.trajectory.points, CLOSED, attached=held)
    # the ring is in the hand: lowered through the ring below, the goal collides
    sunk = planner.plan(request("sunk", poses["grasp"], poses["sunk"], attached=held,
                                joints=closed))
    assert (sunk.outcome, sunk.reason) == (Outcome.INFEASIBLE, FailureReason.GOAL_IN_COLLISION)
    assert "disk2" in sunk.detail
    # and the world is the KB's again afterwards
    assert world.held is None and world.object_pose("disk1") == ring_pose
    assert world.joint_positions(FINGERS) == pytest.approx(
        {n: OPEN[n] for n in FINGERS})


def test_goal_and_start_in_collision(planner: MotionPlanner,
                                     poses: dict[str, list[float]]) -> None:
    goal = planner.plan(request("goal-in-table", HOME[AGENT], poses["in_table"]))
    assert (goal.outcome, goal.reason) == (Outcome.INFEASIBLE, FailureReason.GOAL_IN_COLLISION)
    assert goal.trajectory is None and "table" in goal.detail
    start = planner.plan(request("start-in-table", poses["in_table"], HOME[AGENT]))
    assert (start.outcome, start.reason) == (Outcome.INFEASIBLE,
                                             FailureReason.START_IN_COLLISION)


def test_request_changes_to_the_world_apply_and_are_undone(
        planner: MotionPlanner, poses: dict[str, list[float]]) -> None:
    world = planner.world
    assert world is not None
    rod = world.object_pose("rodB")
    tool = world.tool_pose(poses["pregrasp"])
    in_the_palm = Pose(Vec3(tool[0][0], tool[0][1], tool[0][2] + 0.10))
    blocked = planner.plan(request("blocked", HOME[AGENT], poses["pregrasp"],
                                   object_poses={"rodB": in_the_palm}))
    assert blocked.reason is FailureReason.GOAL_IN_COLLISION
    assert world.object_pose("rodB") == rod
    free = planner.plan(request("free", HOME[AGENT], poses["pregrasp"]))
    assert free.outcome is Outcome.SUCCEEDED
    unknown = planner.plan(request("unknown", HOME[AGENT], poses["pregrasp"],
                                   object_poses={"disk7": in_the_palm}))
    assert (unknown.outcome, unknown.reason) == (Outcome.REJECTED,
                                                 FailureReason.UNKNOWN_OBJECT)


def test_unknown_planner_is_an_invalid_request(planner: MotionPlanner,
                                               poses: dict[str, list[float]]) -> None:
    result = planner.plan(request("bad-planner", HOME[AGENT], poses["pregrasp"],
                                  planner="RRTFast"))
    assert (result.outcome, result.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
    detail = result.detail
    assert "RRTFast" in detail
    for name in ("RRTConnect", "RRT", "RRTstar", "PRM", "KPIECE1", "BITstar"):
        assert name in detail


def test_requests_it_cannot_plan_are_rejected(planner: MotionPlanner) -> None:
    pose_goal = PlanRequest(request_id="pose", agent=AGENT, start=list(HOME[AGENT]),
                            goal=PoseGoal(Pose(Vec3(0.5, -0.3, 0.8))), kb_revision=1)
    result = planner.plan(pose_goal)
    assert (result.outcome, result.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
    assert "JointGoal" in result.detail
    stale = planner.plan(request("stale", HOME[AGENT], HOME[AGENT], kb_revision=9))
    assert stale.reason is FailureReason.STALE_REVISION
    wrong = planner.plan(request("six", HOME[AGENT], HOME[AGENT][:6]))
    assert wrong.reason is FailureReason.INVALID_REQUEST and "6 joints" in wrong.detail
    other = planner.plan(request("left", HOME[AGENT], HOME[AGENT], agent="left_arm"))
    assert other.reason is FailureReason.INVALID_REQUEST
    with MotionPlanner(PR2_MODEL, AGENT) as empty:  # no KB snapshot yet
        assert empty.plan(request("early", HOME[AGENT], HOME[AGENT])).reason \
            is FailureReason.STALE_REVISION


def test_update_world_moves_bodies_and_leaves_who_holds_what_to_the_requests() -> None:
    with MotionPlanner(PR2_MODEL, AGENT) as mp:
        mp.update_world(snapshot(1))
        world = mp.world
        assert world is not None
        moved = [o if o.object_id != "disk1" else msgspec.structs.replace(
            o, pose=Pose(Vec3(0.5, 0.0, 0.9)), attached_to="left_arm") for o in OBJECTS]
        mp.update_world(snapshot(2, moved))
        assert mp.world is world and mp.revision == 2  # same bodies, moved
        assert world.object_pose("disk1")[0] == pytest.approx((0.5, 0.0, 0.9))
        # Only a request says what the hands hold (``attached``, ``other_held``).
        assert (world.other_held, world.held) == (None, None)
        mp.update_world(snapshot(4, [o for o in OBJECTS if o.object_id != "disk1"]))
        assert mp.world is not world and "disk1" not in mp.world.bodies  # rebuilt


def test_config_is_strict() -> None:
    with pytest.raises(msgspec.ValidationError, match="unknown field"):
        msgspec.json.decode(b'{"planner": "RRT", "time_limt_s": 3}', type=MotionPlannerConfig)
    with pytest.raises(msgspec.ValidationError, match="known planners"):
        msgspec.json.decode(b'{"planner": "RRTFast"}', type=MotionPlannerConfig)
    with pytest.raises(ValueError, match="no motion planner"):
        MotionPlanner(PR2_MODEL, "base")


def test_the_request_says_what_the_other_hand_holds() -> None:
    """Both hands pinch disk 1 in a handover, the right one holding it: its contacts with
    the left gripper are collisions unless the request says the left hand holds it too
    (the KB has not seen that grasp when the motion is planned ahead)."""
    center = PR2_MODEL.handover
    assert center is not None
    squeeze = ring_grasp.closed_gap(OUTER, HOLE) - 0.004
    left_names = [f"l_{n}" for n in ("shoulder_pan_joint", "shoulder_lift_joint",
                                      "upper_arm_roll_joint", "elbow_flex_joint",
                                      "forearm_roll_joint", "wrist_flex_joint",
                                      "wrist_roll_joint")]
    with ArmChecker(PR2_MODEL, AGENT, OBJECTS) as ck:
        ck.set_object_pose("disk1", (center, (0.0, 0.0, 0.0, 1.0)))
        q_left = ArmIK(ck.robot, "left_arm", seed=9).solve(
            *ring_grasp.rim_grasp(center, OUTER, HOLE, HANDOVER_THETA["left_arm"]), best_of=3)
        q_right = ArmIK(ck.robot, AGENT, seed=10).solve(
            *ring_grasp.rim_grasp(center, OUTER, HOLE, HANDOVER_THETA[AGENT]), best_of=3)
        assert q_left is not None and q_right is not None
        in_hand = ck.attach("disk1", q_right)
    fingers = {f"{side}_gripper_{f}_joint": PR2_MODEL.arms[0].gripper.command_for_gap(squeeze)
               for side in "lr" for f in ("l_finger", "r_finger", "l_finger_tip",
                                          "r_finger_tip")}
    with MotionPlanner(PR2_MODEL, AGENT) as mp:
        mp.update_world(snapshot(1))
        asked = request("handover", q_right, q_right, object_poses={
            "disk1": pose_from(center, (0.0, 0.0, 0.0, 1.0))},
            joints={**fingers, **dict(zip(left_names, q_left, strict=True))},
            attached=AttachedObject("disk1", pose_from(*in_hand)))
        alone = mp.plan(asked)
        assert alone.reason is FailureReason.START_IN_COLLISION, alone
        shared = mp.plan(msgspec.structs.replace(asked, other_held="disk1"))
        assert shared.outcome is Outcome.SUCCEEDED, shared.detail
        unknown = mp.plan(msgspec.structs.replace(asked, other_held="disk9"))
        assert unknown.reason is FailureReason.UNKNOWN_OBJECT
        assert mp.world is not None and mp.world.other_held is None  # put back after


def test_a_start_a_hair_inside_something_is_left_for_a_free_one_nearby(
        planner: MotionPlanner, poses: dict[str, list[float]]) -> None:
    """A disk pushed against the hand is believed a millimetre inside its finger: the plan
    leaves that start for a free configuration within a few hundredths of a radian (its
    first waypoint is still the measured start) instead of failing for ever; a start well
    inside something still fails, naming it."""
    world = planner.world
    assert world is not None
    ik = ArmIK(world.robot, AGENT, seed=3)
    quat = topdown_quat(0.0)
    grazing, seed = None, poses["pregrasp"]
    for mm in range(0, 60):  # the tool lowered onto the table until its fingers graze it
        q = ik.solve((0.60, -0.15, LAYOUT.table_top + 0.06 - mm / 1000), quat, seeds=[seed])
        if q is None:
            continue
        seed = q
        pairs = world.colliding_pairs(q)
        if pairs and 0.0015 <= -pairs[0][2] <= 0.0028:
            grazing = q
            break
    assert grazing is not None
    result = planner.plan(request("graze", grazing, poses["pregrasp"]))
    assert result.outcome is Outcome.SUCCEEDED, result.detail
    assert result.trajectory is not None and result.trajectory.points[0] == grazing
    first = result.trajectory.points[1]
    assert max(abs(a - b) for a, b in zip(first, grazing, strict=True)) <= 0.05 + 1e-9
    assert_densely_valid(result.trajectory.points[1:], OPEN)
    deep = planner.plan(request("deep", poses["in_table"], poses["pregrasp"]))
    assert deep.reason is FailureReason.START_IN_COLLISION and "table" in deep.detail
