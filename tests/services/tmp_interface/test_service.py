"""The TMP Interface's service, in front of its parts (one per robot): a hyper-arc goes to
the part of its agents' robot, in that robot's lane, with its base agent named as the part
knows it."""

from __future__ import annotations

import threading
from typing import Any, cast

from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    ActionResult,
    NextRequest,
    Outcome,
)
from eaog.services.tmp_interface.interface import TmpInterface
from eaog.services.tmp_interface.node import TmpInterfaceService


class Part:
    """A robot's part that notes what it was asked (and may hold the caller a while)."""

    def __init__(self) -> None:
        self.asked: list[ActionRequest] = []
        self.release = threading.Event()
        self.release.set()
        self.entered = threading.Event()

    def attempt(self, request: ActionRequest) -> ActionResult:
        self.asked.append(request)
        self.entered.set()
        self.release.wait(10.0)
        return ActionResult(request.request_id, Outcome.SUCCEEDED)


def _service(a: Part, b: Part) -> TmpInterfaceService:
    cores = cast(dict[str, TmpInterface], {"pr2": a, "pr2-b": b})
    robot_of = {"a_arm": "pr2", "a_base": "pr2", "b_arm": "pr2-b", "b_base": "pr2-b"}
    return TmpInterfaceService(cores, robot_of, None, {"a_base": "base", "b_base": "base"})


def _drive(base: str, arm: str, to: str) -> list[Action]:
    return [Action(ActionKind.NAVIGATE, base, {"to": to}),
            Action(ActionKind.PICK, arm, {"object": "x", "at": to})]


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
