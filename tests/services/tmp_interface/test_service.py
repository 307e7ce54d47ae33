"""The TMP Interface's service, in front of its parts (one per robot): a hyper-arc goes to
the part of its agents' robot, in that robot's lane, with its base agent named as the part
knows it."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, cast

import pytest

from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    ActionResult,
    Alike,
    Fact,
    FailureReason,
    GoalVerification,
    KbSnapshot,
    NextRequest,
    Outcome,
    VerifyRequest,
)
from eaog.services.tmp_interface import node
from eaog.services.tmp_interface.interface import TmpInterface
from eaog.services.tmp_interface.looks import MakeRoom
from eaog.services.tmp_interface.node import TmpInterfaceService
from eaog.services.tmp_interface.reserve import Reservations


class Part:
    """A robot's part that notes what it was asked (and may hold the caller a while)."""

    def __init__(self, no_room_for: int = 0, in_the_way: tuple[str, ...] = ()) -> None:
        self.asked: list[ActionRequest] = []
        self.release = threading.Event()
        self.release.set()
        self.entered = threading.Event()
        self.no_room_for = no_room_for  # the first this many attempts: no room
        self.in_the_way: tuple[str, ...] = ()
        self._blocked_by = in_the_way
        self.made_way: list[str] = []
        self.avoided: list[str] = []  # the areas the last make_way was to keep clear of
        self.crowded = False  # another robot stood on a base pose the attempt weighed

    def attempt(self, request: ActionRequest) -> ActionResult:
        self.asked.append(request)
        self.entered.set()
        self.release.wait(10.0)
        if len(self.asked) <= self.no_room_for:
            self.in_the_way = self._blocked_by
            return ActionResult(request.request_id, Outcome.INFEASIBLE, FailureReason.NO_ROOM)
        self.in_the_way = ()
        return ActionResult(request.request_id, Outcome.SUCCEEDED)

    def make_way(self, request_id: str, avoid: Sequence[str] = ()) -> ActionResult:
        self.made_way.append(request_id)
        self.avoided = list(avoid)
        return ActionResult(f"{request_id}/way", Outcome.SUCCEEDED)


def _service(a: Part, b: Part, space: Reservations | None = None) -> TmpInterfaceService:
    cores = cast(dict[str, TmpInterface], {"pr2": a, "pr2-b": b})
    robot_of = {"a_arm": "pr2", "a_base": "pr2", "b_arm": "pr2-b", "b_base": "pr2-b"}
    return TmpInterfaceService(cores, robot_of, None, {"a_base": "base", "b_base": "base"},
                               space=space)


def _drive(base: str, arm: str, to: str) -> list[Action]:
    return [Action(ActionKind.NAVIGATE, base, {"to": to}),
            Action(ActionKind.PICK, arm, {"object": "x", "at": to})]


@contextlib.contextmanager
def _busy(service: TmpInterfaceService, b: Part, request_id: str) -> Iterator[None]:
    """pr2-b busy with a hyper-arc of its own (``request_id``), its part holding the call
    until the block ends (or ``b.release`` is set)."""
    b.release.clear()
    busy = threading.Thread(target=lambda: service.attempt(ActionRequest(
        request_id, 0, "take/b", _drive("b_base", "b_arm", "v"))))
    busy.start()
    try:
        assert b.entered.wait(10.0)
        yield
    finally:
        b.release.set()
        busy.join(10.0)


def test_a_renamed_base_reaches_its_robots_part_as_the_base() -> None:
    """A graph of two robots names their bases a_base and b_base; each robot's part knows its
    own as ``base`` (a part refused every drive as 'b_base is not the base')."""
    a, b = Part(), Part()
    service = _service(a, b)
    request = ActionRequest("r-1", 0, "take/b", _drive("b_base", "b_arm", "bench"),
                            next=[NextRequest("r-2", 0, "take/a", _drive("a_base", "a_arm", "w")),
                                  NextRequest("r-3", 0, "put/b", _drive("b_base", "b_arm", "v"))])
    assert service.lane(request) == "pr2-b"
    assert service.attempt(request).outcome is Outcome.SUCCEEDED
    assert not a.asked
    (seen,) = b.asked
    assert [x.agent for x in seen.actions] == ["base", "b_arm"]
    assert [(n.request_id, [x.agent for x in n.actions]) for n in seen.next] == [
        ("r-3", ["base", "b_arm"])]  # only pr2-b's hints, renamed too


def test_two_robots_parts_answer_at_the_same_time() -> None:
    """While pr2's part is busy, pr2-b's answers: a lock per robot, not one for all."""
    a, b = Part(), Part()
    a.release.clear()
    service = _service(a, b)
    results: list[Any] = []
    busy = threading.Thread(target=lambda: results.append(service.attempt(ActionRequest(
        "r-1", 0, "take/a", _drive("a_base", "a_arm", "w")))))
    busy.start()
    try:
        assert a.entered.wait(10.0)
        other = service.attempt(ActionRequest("r-2", 0, "take/b", _drive("b_base", "b_arm", "v")))
        assert other.outcome is Outcome.SUCCEEDED and not results
    finally:
        a.release.set()
        busy.join(10.0)
    assert results and results[0].outcome is Outcome.SUCCEEDED


def test_an_idle_robot_in_the_way_makes_way_and_the_request_is_tried_again() -> None:
    """pr2's drive finds no room where pr2-b stands: pr2-b, idle, drives back to its start
    (``make_way``) and pr2's request is tried once more; pr2-b busy with a hyper-arc of its
    own, the no room is the answer (the Task Planner puts the request off)."""
    a, b = Part(no_room_for=1, in_the_way=("pr2-b",)), Part()
    service = _service(a, b)
    result = service.attempt(ActionRequest("r-1", 0, "take/a", _drive("a_base", "a_arm", "w")))
    assert result.outcome is Outcome.SUCCEEDED and len(a.asked) == 2
    assert b.made_way == ["r-1"] and not b.asked
    assert b.avoided == ["w"]  # the area pr2's request drives to

    a, b = Part(no_room_for=2, in_the_way=("pr2-b",)), Part()
    service = _service(a, b)
    with _busy(service, b, "r-2"):
        result = service.attempt(ActionRequest("r-3", 0, "take/a",
                                               _drive("a_base", "a_arm", "w")))
        assert result.reason is FailureReason.NO_ROOM and len(a.asked) == 1
        assert not b.made_way


def test_a_busy_robot_in_the_way_is_waited_for_until_a_motion_of_it_ends(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """pr2's drive finds no room where pr2-b stands, busy with a hyper-arc: pr2's request
    waits until one of pr2-b's motions ends (its claim shrinks: it drives off) and is tried
    again, the wait in its answer; pr2-b still in the way after ``MOVE_WAIT_S``: no room."""
    space = Reservations()
    a, b = Part(no_room_for=1, in_the_way=("pr2-b",)), Part()
    service = _service(a, b, space)
    with _busy(service, b, "r-1"):
        threading.Timer(0.5, lambda: space.release("pr2-b")).start()  # pr2-b drove off
        result = service.attempt(ActionRequest("r-2", 0, "take/a",
                                               _drive("a_base", "a_arm", "w")))
        assert result.outcome is Outcome.SUCCEEDED and len(a.asked) == 2
        assert 0.4 < result.waited_s < 10.0 and not b.made_way
        monkeypatch.setattr(node, "MOVE_WAIT_S", 0.3)
        a.asked.clear()
        result = service.attempt(ActionRequest("r-3", 0, "take/a",
                                               _drive("a_base", "a_arm", "w")))
        assert result.reason is FailureReason.NO_ROOM and len(a.asked) == 1


def test_a_busy_robot_in_the_way_that_never_moves_makes_way_once_its_lane_is_free() -> None:
    """pr2-b, in pr2's way, is busy with a hyper-arc that fails before any motion (out of
    reach): no motion of it ends to wait for, but its lane is free once that answer is in,
    and it makes way then: pr2's request waits about as long as pr2-b's attempt took, not
    ``MOVE_WAIT_S``."""
    space = Reservations()
    a, b = Part(no_room_for=1, in_the_way=("pr2-b",)), Part()
    service = _service(a, b, space)
    with _busy(service, b, "r-1"):
        threading.Timer(0.3, b.release.set).start()  # its answer, no motion ended
        result = service.attempt(ActionRequest("r-2", 0, "take/a",
                                               _drive("a_base", "a_arm", "w")))
        assert result.outcome is Outcome.SUCCEEDED and len(a.asked) == 2
        assert b.made_way == ["r-2"] and 0.2 < result.waited_s < 5.0


class Looker(Part):
    """The first robot's part, whose look at the goal finds ``in_the_way`` standing where
    its drive to the experiment bench must stop."""

    def __init__(self, in_the_way: tuple[str, ...]) -> None:
        super().__init__()
        self.blocked_by = in_the_way
        self.cleared: list[bool] = []
        self.lookers: list[str] = []  # the other robots whose cameras it may look through

    def verify(self, request: VerifyRequest, make_room: MakeRoom | None = None,
               lookers: Mapping[str, object] | None = None) -> GoalVerification:
        assert make_room is not None
        self.lookers = sorted(lookers or {})
        self.cleared.append(make_room(self.blocked_by, f"{request.request_id}/look0",
                                      ["experiment_bench"]))
        return GoalVerification(request.request_id, Outcome.SUCCEEDED)


def test_a_robot_standing_where_the_look_at_the_goal_drives_makes_way() -> None:
    """Habitat with two PR2s, samples=1: pr2-b made the last hyper-arc and stood at the
    experiment bench, where pr2 must drive to look at the goal: the look failed "no room:
    pr2-b stands there" and the mission ended unverified. Every lane held, pr2-b drives
    off for the look; the looking robot itself is never asked to."""
    a, b = Looker(("pr2-b",)), Part()
    service = _service(a, b)
    assert service.verify(VerifyRequest("goal")).outcome is Outcome.SUCCEEDED
    assert a.cleared == [True] and b.made_way == ["goal/look0"] and a.lookers == ["pr2-b"]
    assert b.avoided == ["experiment_bench"] and not a.made_way

    a, b = Looker(("pr2",)), Part()
    service = _service(a, b)
    service.verify(VerifyRequest("goal"))
    assert a.cleared == [False] and not a.made_way and not b.made_way


class _Kb:
    def __init__(self) -> None:
        self.revision = 0
        self.facts = [Fact("on", ["x", "w"])]

    def snapshot(self) -> KbSnapshot:
        return KbSnapshot(self.revision, [], list(self.facts))


class OutOfReach(Part):
    """A part whose every hyper-arc is out of reach (``no_ik``), the KB beside it."""

    def __init__(self, kb: _Kb, detail: str = "no collision-free IK solution") -> None:
        super().__init__()
        self.kb, self.detail = kb, detail

    def attempt(self, request: ActionRequest) -> ActionResult:
        self.asked.append(request)
        return ActionResult(request.request_id, Outcome.INFEASIBLE, FailureReason.NO_IK, 1,
                            self.detail)


def test_a_robot_alike_is_answered_out_of_reach_as_the_first_was_in_the_same_world() -> None:
    """Two PR2s: pr2 found pr2's pick out of reach; pr2-b, the same robot file, asked the
    same pick of its own arm in the same world, is answered at once, as for pr2's; once the
    world changes, asked by the robot that found it, or when pr2's answer named a robot in
    the way or another robot stood on its drive's poses, it is searched anew."""
    kb = _Kb()

    def service(detail: str = "no collision-free IK solution") -> tuple[
            TmpInterfaceService, OutOfReach, OutOfReach]:
        a, b = OutOfReach(kb, detail), OutOfReach(kb, detail)
        cores = cast(dict[str, TmpInterface], {"pr2": a, "pr2-b": b})
        robot_of = {"a_arm": "pr2", "a_base": "pr2", "b_arm": "pr2-b", "b_base": "pr2-b"}
        return TmpInterfaceService(
            cores, robot_of, None, {"a_base": "base", "b_base": "base"},
            alike={"pr2": "pr2", "pr2-b": "pr2"},
            own_agents={"a_arm": "arm", "b_arm": "arm", "a_base": "base",
                        "b_base": "base"}), a, b

    tmpi, _, b = service()
    first = tmpi.attempt(ActionRequest("r-1", 0, "take/a", _drive("a_base", "a_arm", "w")))
    again = tmpi.attempt(ActionRequest("r-2", 0, "take/b", _drive("b_base", "b_arm", "w")))
    assert first.reason is again.reason is FailureReason.NO_IK and not b.asked
    assert again.request_id == "r-2" and "as for r-1, on a robot alike" in again.detail
    assert tmpi.shared_verdicts == 1
    # Each answer names the robot alike and its agents: the Task Planner strikes theirs.
    assert first.alike == [Alike("pr2-b", {"a_base": "b_base", "a_arm": "b_arm"})]
    assert again.alike == [Alike("pr2", {"b_base": "a_base", "b_arm": "a_arm"})]
    other = tmpi.attempt(ActionRequest("r-3", 0, "take/b", _drive("b_base", "b_arm", "v")))
    assert other.reason is FailureReason.NO_IK and len(b.asked) == 1  # another place
    kb.revision += 1  # the revision alone is not the world: still the same
    tmpi.attempt(ActionRequest("r-4", 0, "take/b", _drive("b_base", "b_arm", "w")))
    assert len(b.asked) == 1
    kb.facts = [Fact("on", ["x", "v"])]  # x moved: searched anew
    tmpi.attempt(ActionRequest("r-5", 0, "take/b", _drive("b_base", "b_arm", "w")))
    assert len(b.asked) == 2
    # The robot that found a verdict asks again itself (a new graph of the network asks).
    tmpi.attempt(ActionRequest("r-6", 0, "take/b", _drive("b_base", "b_arm", "w")))
    assert len(b.asked) == 3
    # A verdict found with another robot on a pose the drive weighed is not shared.
    tmpi, a, b = service()
    a.crowded = True
    crowded = tmpi.attempt(ActionRequest("r-1", 0, "take/a", _drive("a_base", "a_arm", "w")))
    tmpi.attempt(ActionRequest("r-2", 0, "take/b", _drive("b_base", "b_arm", "w")))
    assert len(b.asked) == 1 and tmpi.shared_verdicts == 0 and not crowded.alike
    tmpi, _, b = service("where it reaches, pr2-b:r_forearm_link (4 mm)")
    tmpi.attempt(ActionRequest("r-1", 0, "take/a", _drive("a_base", "a_arm", "w")))
    tmpi.attempt(ActionRequest("r-2", 0, "take/b", _drive("b_base", "b_arm", "w")))
    assert len(b.asked) == 1 and tmpi.shared_verdicts == 0
