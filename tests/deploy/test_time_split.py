"""A mission's time split: intervals merged, subtracted and shared as they should be, and a
mission's requests and answers split into executing, planning not hidden, perceiving,
grounding and waiting that add up to the mission."""

from __future__ import annotations

import pytest

from eaog.deploy.time_split import TimeSplit, minus, union, within
from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    ActionResult,
    ExecuteAck,
    ExecuteRequest,
    MissionRequest,
    MissionResult,
    Outcome,
    PerceiveRequest,
    PerceiveResult,
    PlanResult,
    Trajectory,
)


def test_intervals_merge_subtract_and_intersect() -> None:
    assert union([(3, 4), (0, 1), (0.5, 2), (2, 2.5), (5, 5)]) == [(0, 2.5), (3, 4)]
    assert minus([(0, 10)], [(1, 2), (4, 6), (9, 12)]) == [(0, 1), (2, 4), (6, 9)]
    assert minus([(0, 1), (2, 3)], []) == [(0, 1), (2, 3)]
    assert within([(0, 10)], [(-1, 1), (9, 11)]) == [(0, 1), (9, 10)]


MOVING = Trajectory(["j"], [[0.0], [1.0]])


def test_a_missions_time_is_split_once_each_and_adds_up() -> None:
    """Planning while a motion runs is hidden; a look after it is perceiving; what else
    passes inside the hyper-arc is grounding; outside it, waiting."""
    split = TimeSplit()
    for at, message in [
            (0.0, MissionRequest("m", "hanoi")),
            (1.0, ActionRequest("a1", 0, "arc", [])),
            (3.0, PlanResult("p1", "arm", Outcome.SUCCEEDED, planning_s=1.5)),  # 1.5-3.0
            (3.0, ExecuteRequest("e1", "arm", MOVING)),
            (6.0, PlanResult("p2", "arm", Outcome.SUCCEEDED, planning_s=2.0)),  # hidden
            (7.0, ExecuteAck("e1", Outcome.SUCCEEDED)),
            (7.0, PerceiveRequest("l1", "pr2")),
            (8.0, PerceiveResult("l1", Outcome.SUCCEEDED)),
            (8.5, ActionResult("a1", Outcome.SUCCEEDED)),
            (8.5, ExecuteAck("e1", Outcome.SUCCEEDED)),  # a re-sent answer: the first counts
            (10.0, MissionResult("m", Outcome.SUCCEEDED))]:
        split.saw(message, at)
    time = split.split()
    assert time is not None
    assert (time.mission_s, time.executing_s, time.planning_not_hidden_s, time.perceiving_s,
            time.grounding_s, time.waiting_s) == pytest.approx((10, 4, 1.5, 1, 1, 2.5))
    assert "planning not hidden and waiting: 40 %" in time.describe()


def test_no_split_before_the_missions_answer() -> None:
    split = TimeSplit()
    split.saw(MissionRequest("m", "hanoi"), 0.0)
    assert split.split() is None


#: Robot b's left arm's pick, the hyper-arc both two-robot splits below hear.
PICK = Action(ActionKind.PICK, "left_arm", {"object": "box2", "at": "spot2"})


def _two_robots() -> TimeSplit:
    """A split of two robots: a's right arm and b's left arm."""
    split = TimeSplit()
    split.robot_of = {"right_arm": "a", "left_arm": "b"}
    return split


def test_two_robots_each_have_their_split_and_their_time_moving_together() -> None:
    """Robot a moves 1-5, robot b 3-6 (its plan 2-3 not hidden by its own motion, though a
    moves then); each robot's time is split from its own requests, and 3-5 they move
    together. The mission's own split counts both motions once."""
    split = _two_robots()
    for at, message in [
            (0.0, MissionRequest("m", "tidy")),
            (1.0, ExecuteRequest("ea", "a:right_arm", MOVING)),
            (2.0, ActionRequest("b1", 0, "bin/2/left_arm", [PICK])),
            (3.0, PlanResult("pb", "b:left_arm", Outcome.SUCCEEDED, planning_s=1.0)),
            (3.0, ExecuteRequest("eb", "b:left_arm", MOVING)),
            (5.0, ExecuteAck("ea", Outcome.SUCCEEDED)),
            (6.0, ExecuteAck("eb", Outcome.SUCCEEDED)),
            (6.0, PerceiveRequest("lb", "b")),
            (6.5, PerceiveResult("lb", Outcome.SUCCEEDED)),
            (7.0, ActionResult("b1", Outcome.SUCCEEDED)),
            (8.0, MissionResult("m", Outcome.SUCCEEDED))]:
        split.saw(message, at)
    time = split.split()
    assert time is not None
    assert (time.mission_s, time.executing_s) == pytest.approx((8, 5))
    a, b = time.by_robot["a"], time.by_robot["b"]
    assert (a.executing_s, a.planning_not_hidden_s, a.perceiving_s, a.grounding_s,
            a.waiting_s) == pytest.approx((4, 0, 0, 0, 4))
    assert (b.executing_s, b.planning_not_hidden_s, b.perceiving_s, b.grounding_s,
            b.waiting_s) == pytest.approx((3, 1, 0.5, 0.5, 3))
    assert time.moving_together_s == pytest.approx(2.0)
    assert [line.split(":")[0] for line in time.describe_all()] == [
        "mission 8.0 s", "robot a 8.0 s", "robot b 8.0 s",
        "robots executing at the same time"]


def test_a_claims_wait_for_another_robots_space_is_waiting_not_grounding() -> None:
    """Robot b's hyper-arc (request 1-9) plans 1-2, waits 2-6 for robot a's space (its answer
    says ``waited_s`` 4) and moves 6-8: of its 5 s of grounding by the spans, 4 s are
    waiting, named as waiting for space; the mission's own split (a moves 2-6) does not
    change."""
    split = _two_robots()
    for at, message in [
            (0.0, MissionRequest("m", "tidy")),
            (1.0, ActionRequest("b1", 0, "bin/2/left_arm", [PICK])),
            (2.0, PlanResult("pb", "b:left_arm", Outcome.SUCCEEDED, planning_s=1.0)),
            (2.0, ExecuteRequest("ea", "a:right_arm", MOVING)),
            (6.0, ExecuteAck("ea", Outcome.SUCCEEDED)),
            (6.0, ExecuteRequest("eb", "b:left_arm", MOVING)),
            (8.0, ExecuteAck("eb", Outcome.SUCCEEDED)),
            (9.0, ActionResult("b1", Outcome.SUCCEEDED, waited_s=4.0)),
            (10.0, MissionResult("m", Outcome.SUCCEEDED))]:
        split.saw(message, at)
    time = split.split()
    assert time is not None
    b = time.by_robot["b"]
    assert (b.executing_s, b.planning_not_hidden_s, b.grounding_s, b.waiting_s,
            b.for_space_s) == pytest.approx((2, 1, 1, 6, 4))
    assert "4.0 s of it for another robot's space" in b.describe()
    assert (time.executing_s, time.grounding_s, time.for_space_s) == pytest.approx((6, 1, 0))
