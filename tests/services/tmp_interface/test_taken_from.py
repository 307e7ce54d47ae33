"""What a failed hyper-arc leaves in a hand (graphs/habitat.scene.toml, real PR2, real
planners): the symbolic state still holds the object where it was taken from
(``taken_from``), so the same hyper-arc asked again goes on from its next action instead of
being refused for ever (``container1 is in the right_arm's hand``); what the hand carried hit
something, so the KB may take a less sharp sight of it; a receptacle is filled from its
roomy middle, where a push still leaves a grasp; a refused IK says why."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest

from eaog.protocol.messages import (
    Action,
    ActionRequest,
    ExecuteAck,
    FailureReason,
    GripperCommand,
    Outcome,
    VerifyRequest,
)
from eaog.services.tmp_interface import stops
from eaog.services.tmp_interface.skills.navigate import NavigateSkill
from eaog.services.tmp_interface.skills.objects import ROOMY_M
from eaog.services.tmp_interface.state import Held, PlanState
from tests.pr2 import HOME
from tests.support import TaskWorld, act, robot_stops, task_world


@pytest.fixture(scope="module")
def lab() -> Iterator[TaskWorld]:
    with task_world("habitat", {"samples": 1, "glassware": 1}, seed=3) as world:
        yield world


def aside(arm: str) -> list[Action]:
    return [act("navigate", "base", to="workbench"),
            act("pick", arm, object="container1", at="container_home1"),
            act("place", arm, object="container1", at="workbench_aside")]


def test_a_refused_ik_says_what_the_arm_would_hit(lab: TaskWorld) -> None:
    """The sample behind its container: the arm reaches it, through the container."""
    result = lab.tmpi.attempt(ActionRequest("direct", 0, "direct", [
        act("navigate", "base", to="workbench"),
        act("pick", "right_arm", object="sample1", at="workbench_slot1")]))
    assert (result.outcome, result.reason) == (Outcome.INFEASIBLE, FailureReason.NO_IK)
    assert "where it reaches, container1 / r_" in result.detail, result.detail


def test_a_hyper_arc_stopped_after_its_pick_is_resumed_from_its_place(lab: TaskWorld) -> None:
    # The first motion with the container in hand stops.
    with robot_stops(lab, lambda _: lab.sim.holding("right_arm") == "container1",
                     ["container1", "workbench"]) as stopped:
        first = lab.tmpi.attempt(ActionRequest("aside", 0, "aside", aside("right_arm")))
    assert first.outcome is Outcome.FAILED and stopped, first.detail
    assert lab.sim.holding("right_arm") == "container1"
    assert lab.kb.holds("holding", "right_arm", "container1")
    assert lab.kb.holds("taken_from", "container1", "container_home1")
    assert not lab.kb.holds("on", "container1", "container_home1")
    # What the hand carried hit something: it is not where it is believed in the hand.
    assert lab.kb.state().contradicted == ["container1"]

    # Had the graph gone on without it, the look at the goal would give it to a recovery,
    # whose pick "at" where it was taken from is done already: it drives for the place.
    seen = {d.object: d for d in lab.tmpi.verify(VerifyRequest("look")).displaced}
    assert (seen["container1"].place, seen["container1"].seen_at) == ("container_home1",
                                                                      "container_home1")
    world = PlanState.from_snapshot(lab.kb.snapshot(), lab.tmpi.joint_names, {},
                                    lab.tmpi.reach.model, robot=lab.tmpi.reach.robot_id)
    lab.tmpi.world_model.adopt_held(lab.kb.snapshot(), world)
    drive = next(k for k in lab.tmpi.skills if isinstance(k, NavigateSkill))
    assert drive._targets(aside("right_arm")[1:], world) == [
        ("right_arm", pytest.approx(drive.spot("container1", "workbench_aside", world,
                                               world.poses["container1"][0][:2])))]

    other = lab.tmpi.attempt(ActionRequest("aside-left", 0, "aside", aside("left_arm")))
    assert (other.outcome, other.reason) == (Outcome.INFEASIBLE, FailureReason.INVALID_REQUEST)
    assert "in the right_arm's hand" in other.detail

    again = lab.tmpi.attempt(ActionRequest("aside-again", 0, "aside", aside("right_arm")))
    assert again.outcome is Outcome.SUCCEEDED, again.detail
    assert lab.sim.holding("right_arm") is None
    assert lab.kb.holds("on", "container1", "workbench_aside")
    assert not any(f.predicate == "taken_from" for f in lab.kb.snapshot().facts)


def test_a_receptacle_is_filled_from_where_a_hand_has_room(lab: TaskWorld) -> None:
    outcome = lab.tmpi.attempt(ActionRequest("load", 0, "load", [
        act("navigate", "base", to="workbench"),
        act("pick", "right_arm", object="sample1", at="workbench_slot1"),
        act("navigate", "base", to="lab"),
        act("place", "right_arm", object="sample1", at="steriliser")]))
    assert outcome.outcome is Outcome.SUCCEEDED, outcome.detail
    x0, x1, y0, y1 = lab.scene.regions["steriliser"]
    pos = {o.object_id: o.pose.position for o in lab.sim.ground_truth()}["sample1"]
    room = min(pos.x - x0, x1 - pos.x, pos.y - y0, y1 - pos.y)
    # The spot nearest the shoulder was 5 cm from the front wall; a roomy one has ROOMY_M
    # to every wall (a spot of the 3 cm grid: to 1.5 cm).
    assert room >= ROOMY_M - 0.015, (pos, room)
    assert math.isclose(pos.z, lab.scene.places["steriliser"][2] + 0.025, abs_tol=0.005)


def test_a_refused_ik_says_out_of_reach(lab: TaskWorld) -> None:
    """From the workbench, the sample in the steriliser behind the robot."""
    result = lab.tmpi.attempt(ActionRequest("far", 0, "far", [
        act("navigate", "base", to="workbench"),
        act("pick", "left_arm", object="sample1", at="steriliser")]))
    assert (result.outcome, result.reason) == (Outcome.INFEASIBLE, FailureReason.NO_IK)
    assert result.detail.endswith(": none even ignoring collisions (out of reach)"), \
        result.detail


def test_an_empty_hand_that_failed_is_tucked_away_before_the_look(lab: TaskWorld) -> None:
    """Backed off to above what it reached for, the arm would hide it from the look that
    follows (and stand where the other arm reaches): an empty hand goes home first."""
    with robot_stops(lab, lambda r: r.gripper_after is GripperCommand.GRASP,
                     ["r_gripper_r_finger_tip_link", "container1"]) as stopped:
        result = lab.tmpi.attempt(ActionRequest("touch", 0, "touch", [
            act("navigate", "base", to="workbench"),
            act("pick", "right_arm", object="container1", at="workbench_aside")]))
    assert stopped
    assert result.outcome is Outcome.FAILED, result.detail
    assert lab.sim.holding("right_arm") is None
    assert lab.sim.arm_positions("right_arm") == pytest.approx(list(HOME["right_arm"]),
                                                               abs=1e-3)
    assert lab.kb.state().contradicted == ["container1"]


def test_what_a_stopped_motion_puts_in_doubt(lab: TaskWorld) -> None:
    """The movable object the hand or its load hit; the load only when what it hit cannot
    move (a partly hidden load's fit is often centimetres off: in doubt, it was taken in)."""
    world = PlanState.from_snapshot(lab.kb.snapshot(), lab.tmpi.joint_names, {},
                                    lab.tmpi.reach.model, robot=lab.tmpi.reach.robot_id)
    world.held["right_arm"] = Held("container1", ((0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0)))

    def doubted(*hit: str, reason: FailureReason = FailureReason.EXECUTION_COLLISION
                ) -> list[str]:
        ack = ExecuteAck("x", Outcome.FAILED, reason, hit=list(hit))
        return stops.contradicted_by(lab.tmpi, ack, world, "right_arm")

    assert doubted("container1", "sample1") == ["sample1"]
    assert doubted("container1", "workbench") == ["container1"]
    assert doubted("r_gripper_l_finger_tip_link", "glass1") == ["glass1"]
    assert doubted("container1", "l_gripper_palm_link") == []
    assert doubted("r_gripper_palm_link", "workbench") == []
    assert doubted("container1", "workbench", reason=FailureReason.NOT_HELD) == []
