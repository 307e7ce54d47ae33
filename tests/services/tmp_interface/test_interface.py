"""The TMP Interface on the real PR2: grounding, planning through the per-arm motion
planners, execution on the ground-truth robot, and the reasons it gives when it cannot."""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import wait
from dataclasses import dataclass
from typing import Any

import msgspec
import pytest

from eaog.graphs.robot import shipped_robot
from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    BoxShape,
    ExecuteAck,
    ExecuteRequest,
    Fact,
    FailureReason,
    KbUpdate,
    NextRequest,
    ObjectState,
    Outcome,
    PlanRequest,
    PlanResult,
    Pose,
    Vec3,
)
from eaog.services.knowledge_base.kb import KnowledgeBase
from eaog.services.motion_planner.service import MotionPlanner, MotionPlannerConfig
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects
from eaog.services.tmp_interface import PlanAhead
from eaog.services.tmp_interface.interface import TmpConfig, TmpInterface
from eaog.services.world.sim import RobotSim
from tests.pr2 import ARM_AGENTS
from tests.support import MirroredPlanner, RobotLink

PR2_MODEL = shipped_robot("pr2")


@dataclass
class Loop:
    sim: RobotSim
    kb: KnowledgeBase
    tmpi: TmpInterface
    planners: dict[str, MotionPlanner]


def _loop(obstacles: list[ObjectState], known: bool = True, disks: int = 1,
          plan_ahead: PlanAhead = "next") -> Iterator[Loop]:
    """The loop on ``disks`` disks on rod A; ``known=False`` leaves the obstacles out of the
    KB (the world turns out different from the robot's model of it)."""
    layout = HanoiLayout(disks)
    stacks = {"A": list(range(disks, 0, -1)), "B": [], "C": []}
    sim = RobotSim(layout, hanoi_objects(layout, stacks), obstacles=obstacles, model=PR2_MODEL)
    robot = RobotLink(sim)
    kb = KnowledgeBase([*hanoi_objects(layout, stacks), *(obstacles if known else [])],
                       [Fact("on", [f"disk{d}", "rodA"]) for d in stacks["A"]],
                       robot.measured_states())
    planners = {a: MotionPlanner(PR2_MODEL, a, MotionPlannerConfig()) for a in ARM_AGENTS}
    tmpi = TmpInterface(kb, {a: MirroredPlanner(p, kb) for a, p in planners.items()},
                        robot, TmpConfig(seed=1, plan_ahead=plan_ahead), model=PR2_MODEL,
                        layout=layout)
    try:
        yield Loop(sim, kb, tmpi, planners)
    finally:
        tmpi.close()
        for planner in planners.values():
            planner.close()
        sim.close()


@pytest.fixture
def loop() -> Iterator[Loop]:
    yield from _loop([])


@pytest.fixture
def two_disks() -> Iterator[Loop]:
    """Disk 1 on disk 2: the fingers start open for disk 2, wider than disk 1 needs."""
    yield from _loop([], disks=2)


@pytest.fixture
def covered_b() -> Iterator[Loop]:
    """Rod B under a lid: a box just above its top, wide enough for no ring to go on it."""
    layout = HanoiLayout(1)
    x, y = layout.rods["B"]
    z = layout.table_top + layout.rod_height + 0.012
    lid = ObjectState("lid", "obstacle", Pose(Vec3(x, y, z)), Vec3(0.3, 0.3, 0.02),
                      shape=BoxShape(Vec3(0.15, 0.15, 0.01)))
    yield from _loop([lid])


@pytest.fixture
def unseen_box() -> Iterator[Loop]:
    """A box in the right arm's way to rod A that the KB does not know about."""
    box = ObjectState("unseen", "obstacle", Pose(Vec3(0.45, -0.45, 0.85)), Vec3(0.08, 0.08, 0.08),
                      shape=BoxShape(Vec3(0.04, 0.04, 0.04)))
    yield from _loop([box], known=False)


def _request(rid: str, kind: ActionKind, agent: str, **params: str) -> ActionRequest:
    return ActionRequest(rid, 0, f"{kind.value}_{agent}", [Action(kind, agent, params)])


def test_pick_and_place_moves_the_real_ring_and_updates_the_kb(loop: Loop) -> None:
    picked = loop.tmpi.attempt(_request("p1", ActionKind.PICK, "right_arm", object="disk1",
                                        at="rodA"))
    assert picked.outcome is Outcome.SUCCEEDED, picked.detail
    assert loop.sim.holding("right_arm") == "disk1"
    assert loop.kb.holds("holding", "right_arm", "disk1")
    placed = loop.tmpi.attempt(_request("p2", ActionKind.PLACE, "right_arm", object="disk1",
                                        at="rodB"))
    assert placed.outcome is Outcome.SUCCEEDED, placed.detail
    assert loop.sim.stacks() == {"A": [], "B": [1], "C": []}
    assert loop.kb.holds("on", "disk1", "rodB") and not loop.kb.facts("holding")
    assert placed.attempts >= 1 and placed.motion_planning_s > 0


def test_the_right_arm_cannot_place_on_the_far_rod_and_says_why(loop: Loop) -> None:
    assert loop.tmpi.attempt(_request("p1", ActionKind.PICK, "right_arm", object="disk1",
                                      at="rodA")).outcome is Outcome.SUCCEEDED
    before = loop.sim.arm_positions("right_arm")
    result = loop.tmpi.attempt(_request("p2", ActionKind.PLACE, "right_arm", object="disk1",
                                        at="rodC"))
    assert result.outcome is Outcome.INFEASIBLE and result.reason is FailureReason.NO_IK
    assert result.failed_action == 0 and "right_arm" in result.detail
    assert loop.sim.arm_positions("right_arm") == before  # nothing was executed
    assert loop.sim.holding("right_arm") == "disk1"


def test_a_covered_rod_is_refused_with_a_geometric_reason(covered_b: Loop) -> None:
    loop = covered_b
    assert loop.tmpi.attempt(_request("p1", ActionKind.PICK, "right_arm", object="disk1",
                                      at="rodA")).outcome is Outcome.SUCCEEDED
    result = loop.tmpi.attempt(_request("p2", ActionKind.PLACE, "right_arm", object="disk1",
                                        at="rodB"))
    assert result.outcome is Outcome.INFEASIBLE
    assert result.reason in {FailureReason.NO_IK, FailureReason.NO_PATH,
                             FailureReason.GOAL_IN_COLLISION}
    assert loop.sim.stacks()["B"] == []


def test_a_handover_passes_the_ring_between_the_arms(loop: Loop) -> None:
    assert loop.tmpi.attempt(_request("p1", ActionKind.PICK, "right_arm", object="disk1",
                                      at="rodA")).outcome is Outcome.SUCCEEDED
    handover = ActionRequest("h1", 0, "handover", [
        Action(ActionKind.GIVE, "right_arm", {"object": "disk1", "to": "left_arm"}),
        Action(ActionKind.TAKE, "left_arm", {"object": "disk1", "from": "right_arm"})])
    result = loop.tmpi.attempt(handover)
    assert result.outcome is Outcome.SUCCEEDED, result.detail
    assert loop.sim.holding("left_arm") == "disk1" and loop.sim.holding("right_arm") is None
    assert loop.tmpi.handovers == 1


def test_every_motion_is_planned_with_the_fingers_the_robot_has_when_it_starts(
        two_disks: Loop) -> None:
    """A pick and a handover of disk 1, the fingers open for disk 2 at first: each executed
    trajectory that a planner planned was planned with the agent's fingers where the
    robot's were as it began (the approach runs with them as they are; they open for disk
    1 at its end). Planning an approach with the fingers already at disk 1's opening let
    the taker graze the ring in the giver's hand (Hanoi N=8)."""
    loop = two_disks
    planned: list[tuple[PlanRequest, PlanResult]] = []
    executed: list[tuple[ExecuteRequest, dict[str, float]]] = []
    for wrapper in loop.tmpi.planners.values():
        def plan(request: PlanRequest, inner: Any = wrapper.plan) -> PlanResult:
            result = inner(request)
            planned.append((request, result))
            return result
        wrapper.plan = plan  # type: ignore[method-assign]

    def execute(request: ExecuteRequest, inner: Any = loop.tmpi.robot.execute) -> ExecuteAck:
        states = loop.sim.joint_states()
        executed.append((request, dict(zip(states.names, states.positions, strict=True))))
        return inner(request)
    loop.tmpi.robot.execute = execute
    assert loop.tmpi.attempt(_request("p1", ActionKind.PICK, "right_arm", object="disk1",
                                      at="rodA")).outcome is Outcome.SUCCEEDED
    handover = ActionRequest("h1", 0, "handover", [
        Action(ActionKind.GIVE, "right_arm", {"object": "disk1", "to": "left_arm"}),
        Action(ActionKind.TAKE, "left_arm", {"object": "disk1", "from": "right_arm"})])
    assert loop.tmpi.attempt(handover).outcome is Outcome.SUCCEEDED
    checked = 0
    for request, fingers in executed:
        plan = next((q for q, r in planned if r.trajectory is not None
                     and r.trajectory.points == request.trajectory.points), None)
        if plan is None or len(request.trajectory.points) < 2:
            continue
        prefix = "r_gripper" if request.agent == "right_arm" else "l_gripper"
        for name, angle in plan.joints.items():
            if name.startswith(prefix) and name in fingers:
                assert angle == pytest.approx(fingers[name], abs=1e-3), \
                    f"{request.request_id}: planned {name} at {angle}, robot {fingers[name]}"
        checked += 1
    assert checked >= 5  # the pick's approach and descent, and the taker's approach


def test_an_unknown_obstacle_stops_the_arm_which_backs_off_and_then_goes_around(
        unseen_box: Loop) -> None:
    loop = unseen_box
    home = loop.sim.arm_positions("right_arm")
    first = loop.tmpi.attempt(_request("p1", ActionKind.PICK, "right_arm", object="disk1",
                                       at="rodA"))
    assert first.outcome is Outcome.FAILED
    assert first.reason is FailureReason.EXECUTION_COLLISION and "unseen" in first.detail
    assert loop.tmpi.back_offs == 1
    assert loop.sim.arm_positions("right_arm") == pytest.approx(home, abs=1e-6)
    assert loop.sim.holding("right_arm") is None and loop.kb.holds("on", "disk1", "rodA")
    # Once the KB knows the box (as perception of obstacles would tell it), the same action
    # under a new request id is planned around it.
    box = loop.sim.ground_truth()
    seen = next(o for o in box if o.object_id == "unseen")
    assert loop.kb.update(KbUpdate("learn", "test", objects=[seen])).outcome is \
        Outcome.SUCCEEDED
    second = loop.tmpi.attempt(_request("p2", ActionKind.PICK, "right_arm", object="disk1",
                                        at="rodA"))
    assert second.outcome is Outcome.SUCCEEDED, second.detail
    assert loop.sim.holding("right_arm") == "disk1"


def test_a_return_home_stopped_short_after_the_ring_is_placed_leaves_the_place_done(
        loop: Loop) -> None:
    """A collision while moving away after letting go (here the robot stops halfway home, as
    when a finger grazes the ring it let go) leaves the ring where the place put it: the
    place is done, and the next action plans from where the arm stopped."""
    assert loop.tmpi.attempt(_request("p1", ActionKind.PICK, "right_arm", object="disk1",
                                      at="rodA")).outcome is Outcome.SUCCEEDED
    real = loop.tmpi.robot.execute

    def stop_halfway_home(request: ExecuteRequest) -> ExecuteAck:
        if not request.request_id.endswith("p2/x3"):  # carry, lower, retreat, return home
            return real(request)
        points = request.trajectory.points
        half = msgspec.structs.replace(request, trajectory=msgspec.structs.replace(
            request.trajectory, points=points[:len(points) // 2]))
        assert real(half).outcome is Outcome.SUCCEEDED
        return ExecuteAck(request.request_id, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                          "r_gripper_l_finger_tip_link hit something; stopped at the step "
                          "before")

    loop.tmpi.robot.execute = stop_halfway_home
    placed = loop.tmpi.attempt(_request("p2", ActionKind.PLACE, "right_arm", object="disk1",
                                        at="rodB"))
    assert placed.outcome is Outcome.SUCCEEDED, placed.detail
    assert "return home stopped short, after the effect" in placed.detail
    assert loop.tmpi.stopped_after_effect == 1 and loop.tmpi.back_offs == 1
    assert loop.sim.stacks() == {"A": [], "B": [1], "C": []}
    assert loop.kb.holds("on", "disk1", "rodB") and not loop.kb.facts("holding")
    loop.tmpi.robot.execute = real
    again = loop.tmpi.attempt(_request("p3", ActionKind.PICK, "right_arm", object="disk1",
                                       at="rodB"))
    assert again.outcome is Outcome.SUCCEEDED, again.detail
    assert loop.sim.holding("right_arm") == "disk1"


def test_a_collision_before_the_ring_is_let_go_still_fails_the_place(loop: Loop) -> None:
    assert loop.tmpi.attempt(_request("p1", ActionKind.PICK, "right_arm", object="disk1",
                                      at="rodA")).outcome is Outcome.SUCCEEDED
    real = loop.tmpi.robot.execute

    def stop_carrying(request: ExecuteRequest) -> ExecuteAck:
        if request.request_id.endswith("p2/x0"):  # carry
            return ExecuteAck(request.request_id, Outcome.FAILED,
                              FailureReason.EXECUTION_COLLISION, "stopped at the first step")
        return real(request)

    loop.tmpi.robot.execute = stop_carrying
    placed = loop.tmpi.attempt(_request("p2", ActionKind.PLACE, "right_arm", object="disk1",
                                        at="rodB"))
    assert placed.outcome is Outcome.FAILED and loop.tmpi.stopped_after_effect == 0
    assert loop.sim.holding("right_arm") == "disk1"


# --- planning the next hyper-arcs while the robot executes --------------------------------

FAR_BOX = ObjectState("far_box", "obstacle", Pose(Vec3(-1.5, 0.0, 0.05)), Vec3(0.1, 0.1, 0.1),
                      shape=BoxShape(Vec3(0.05, 0.05, 0.05)))


def _next(rid: str, kind: ActionKind, agent: str, **params: str) -> NextRequest:
    request = _request(rid, kind, agent, **params)
    return NextRequest(rid, request.graph_index, request.hyperarc, request.actions)


def _pick_then_place(plan_ahead: PlanAhead, place_named: str, move_box: bool = False
                     ) -> tuple[list[ExecuteRequest], list[tuple[str, int]], TmpInterface]:
    """Pick disk 1 naming two requests next (a place on ``place_named``, then a handover),
    then place it on rod B. Returns what the robot executed, each plan request's id with
    the number of hyper-arc requests the TMP Interface had been asked when it was sent,
    and the TMP Interface (closed). ``move_box``: the KB's far box moves 1 cm in between,
    as perception could have it."""
    gen = _loop([FAR_BOX], plan_ahead=plan_ahead)
    loop = next(gen)
    executed: list[ExecuteRequest] = []
    planned: list[tuple[str, int]] = []
    asked = [0]
    for wrapper in loop.tmpi.planners.values():
        def plan(request: PlanRequest, inner: Any = wrapper.plan) -> PlanResult:
            planned.append((request.request_id, asked[0]))
            return inner(request)
        wrapper.plan = plan  # type: ignore[method-assign]

    def execute(request: ExecuteRequest, inner: Any = loop.tmpi.robot.execute) -> ExecuteAck:
        executed.append(request)
        return inner(request)
    loop.tmpi.robot.execute = execute
    pick = msgspec.structs.replace(
        _request("p1", ActionKind.PICK, "right_arm", object="disk1", at="rodA"),
        next=[_next("p2", ActionKind.PLACE, "right_arm", object="disk1", at=place_named),
              NextRequest("p3", 0, "handover", [
                  Action(ActionKind.GIVE, "right_arm", {"object": "disk1", "to": "left_arm"}),
                  Action(ActionKind.TAKE, "left_arm", {"object": "disk1",
                                                       "from": "right_arm"})])])
    asked[0] = 1
    assert loop.tmpi.attempt(pick).outcome is Outcome.SUCCEEDED
    if loop.tmpi._next is not None:  # let the grounding ahead end before the place is asked
        loop.tmpi._next[0].join(60.0)
    if loop.tmpi._ahead is not None:  # and the planners' threads answer what it sent
        wait([future for _, future in loop.tmpi._ahead._sent.values()], timeout=60.0)
    if move_box:
        box = loop.kb.object("far_box")
        moved = msgspec.structs.replace(box, pose=Pose(Vec3(box.pose.position.x + 0.01,
                                                            box.pose.position.y, 0.05)))
        loop.kb.update(KbUpdate("perceived", "perception", objects=[moved]))
    asked[0] = 2
    placed = loop.tmpi.attempt(_request("p2", ActionKind.PLACE, "right_arm", object="disk1",
                                        at="rodB"))
    assert placed.outcome is Outcome.SUCCEEDED, placed.detail
    assert loop.sim.stacks() == {"A": [], "B": [1], "C": []}
    tmpi = loop.tmpi
    gen.close()
    return executed, planned, tmpi


def _trajectories(executed: list[ExecuteRequest]) -> list[tuple[str, list[list[float]]]]:
    return [(e.request_id, e.trajectory.points) for e in executed]


def test_the_named_next_hyperarc_is_planned_while_the_robot_executes_and_taken() -> None:
    """The place is grounded and sent to the planner while the pick executes; when it
    comes, its plans are those answers, and the robot does exactly what it does when
    every motion is asked when reached."""
    executed, planned, tmpi = _pick_then_place("next", "rodB")
    place = [rid for rid, _ in planned if rid.startswith("p2/")]
    assert next(asked for rid, asked in planned if rid.startswith("p2/")) == 1, \
        "nothing of the place was planned before it was asked"
    assert len(place) == len(set(place)) >= 3  # each of its motions planned once: ahead
    assert tmpi.taken_as_planned == 1 and tmpi.planned_while_executing == 2
    reference, _, _ = _pick_then_place("off", "rodB")
    assert _trajectories(executed) == _trajectories(reference)


@pytest.mark.parametrize(("place_named", "move_box"), [("rodC", False), ("rodB", True)],
                         ids=["another-request", "the-world-moved"])
def test_a_named_request_that_does_not_come_as_planned_is_planned_again(
        place_named: str, move_box: bool) -> None:
    """Named ahead: a place on C, but B is asked; or the place on B is asked, but the KB
    moved an object since. What was planned ahead is not taken, and the robot still does
    what it does without planning ahead."""
    executed, planned, tmpi = _pick_then_place("next", place_named, move_box)
    assert tmpi.taken_as_planned == 0
    ahead = {rid for rid, asked in planned if rid.startswith("p2/") and asked == 1}
    again = {rid for rid, asked in planned if rid.startswith("p2/") and asked == 2}
    # Asked again from another world, a motion is another question with another id: the
    # planner's reply cache goes by id and would hand back the first world's path.
    assert again and not ahead & again
    reference, _, _ = _pick_then_place("off", "rodB", move_box)
    assert _trajectories(executed) == _trajectories(reference)
