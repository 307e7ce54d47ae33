"""The Task Planner's operator desk over a real network: a pending decision is published
until an operator's verdict comes over ``keys.DECIDE`` or its timeout policy decides, and a
verdict that names no pending decision of the running mission is refused with why."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from eaog.protocol import keys
from eaog.protocol.messages import (
    DecisionKind,
    DecisionTaken,
    MissionRequest,
    OperatorDecision,
    PendingDecision,
    Stamp,
    TimeoutPolicy,
    Verdict,
)
from eaog.services.task_planner.journal import MissionJournal
from eaog.services.task_planner.node import OperatorDesk, TaskPlannerService
from eaog.services.transport import INPROC, Node
from tests.support import client_config


@pytest.fixture
def nodes() -> Iterator[tuple[Node, Node]]:
    """The planner's node and an operator's, on an in-process network of their own."""
    endpoint = f"{INPROC}desk-{uuid.uuid4().hex}"
    planner = Node(client_config(endpoint), name="task_planner")
    operator = Node(client_config(endpoint), name="operator")
    try:
        yield planner, operator
    finally:
        operator.close()
        planner.close()


def _pending(decision_id: str, timeout_s: float, policy: TimeoutPolicy) -> PendingDecision:
    return PendingDecision(stamp=Stamp.from_ns(time.time_ns()), mission="m1",
                           decision_id=decision_id, kind=DecisionKind.ALTERNATIVE,
                           graph_index=0, proposal="handover_right_to_left",
                           reason="place_right: no_ik", timeout_s=timeout_s,
                           on_timeout=policy)


def _verdict(decision_id: str, verdict: Verdict = Verdict.VETO, mission: str = "m1",
             by: str = "ada") -> OperatorDecision:
    return OperatorDecision(request_id=f"r-{uuid.uuid4().hex[:8]}", mission=mission,
                            decision_id=decision_id, verdict=verdict, by=by)


def test_a_verdict_reaches_the_waiting_planner_and_every_other_is_refused(
        nodes: tuple[Node, Node]) -> None:
    planner, operator = nodes
    desk = OperatorDesk(planner)
    planner.serve(keys.DECIDE, desk.take)
    seen: list[PendingDecision] = []
    taken: list[DecisionTaken] = []
    arrived = threading.Event()

    def on_pending(p: PendingDecision) -> None:
        seen.append(p)
        arrived.set()
    operator.subscribe(keys.PENDING_DECISION, on_pending)
    operator.subscribe(keys.DECISION_TAKEN, taken.append)
    # No mission runs yet.
    ack = operator.call(keys.DECIDE, _verdict("m1-d1"))
    assert not ack.accepted and "no mission 'm1' is running" in ack.detail
    desk.mission_started("m1")
    ack = operator.call(keys.DECIDE, _verdict("m1-d1"))
    assert not ack.accepted and "waits for no decision now" in ack.detail
    answer: list[DecisionTaken] = []
    waiting = threading.Thread(target=lambda: answer.append(desk.decide(
        _pending("m1-d1", 30.0, TimeoutPolicy.STOP))))
    waiting.start()
    assert arrived.wait(10.0)
    assert seen[0].decision_id == "m1-d1" and seen[0].proposal == "handover_right_to_left"
    for wrong, says in [(_verdict("m1-d7"), "'m1-d7' is not pending (pending: 'm1-d1'"),
                        (_verdict("m1-d1", mission="m2"), "no mission 'm2' is running"),
                        (_verdict("m1-d1", by=" "), "must say who")]:
        ack = operator.call(keys.DECIDE, wrong)
        assert not ack.accepted and says in ack.detail, ack.detail
    ack = operator.call(keys.DECIDE, _verdict("m1-d1"))
    assert ack.accepted, ack.detail
    waiting.join(10.0)
    assert answer and answer[0].verdict is Verdict.VETO and answer[0].by == "operator ada"
    deadline = time.monotonic() + 10.0
    while not taken and time.monotonic() < deadline:
        time.sleep(0.02)
    assert taken and taken[0].decision_id == "m1-d1" and taken[0].verdict is Verdict.VETO
    # A second verdict on the same decision finds nothing pending; an ended mission says so.
    ack = operator.call(keys.DECIDE, _verdict("m1-d1", Verdict.APPROVE))
    assert not ack.accepted and "waits for no decision now" in ack.detail
    desk.mission_ended("m1")
    ack = operator.call(keys.DECIDE, _verdict("m1-d2"))
    assert not ack.accepted and "mission 'm1' has ended" in ack.detail


@pytest.mark.parametrize(("policy", "verdict"), [(TimeoutPolicy.CONTINUE, Verdict.APPROVE),
                                                 (TimeoutPolicy.STOP, Verdict.STOP)])
def test_a_decision_nobody_takes_follows_its_timeout_policy(
        nodes: tuple[Node, Node], policy: TimeoutPolicy, verdict: Verdict) -> None:
    planner, operator = nodes
    desk = OperatorDesk(planner)
    seen: list[PendingDecision] = []
    operator.subscribe(keys.PENDING_DECISION, seen.append)
    desk.mission_started("m1")
    t0 = time.monotonic()
    taken = desk.decide(_pending("m1-d1", 0.5, policy))
    assert time.monotonic() - t0 >= 0.5
    assert taken.verdict is verdict and taken.by == f"timeout ({policy.value})"
    assert "no operator answered within 0.5 s" in taken.note


def test_decisions_are_journaled_and_a_resumed_mission_takes_them_without_asking(
        nodes: tuple[Node, Node], tmp_path: Path) -> None:
    planner, _ = nodes
    journal = MissionJournal(tmp_path / "mission.jsonl")
    journal.begin(MissionRequest("r/mission", "hanoi", {"disks": 3}, mission="m1"), 1)
    service = TaskPlannerService(planner, journal)
    service.desk.mission_started("m1")
    first = service._decider([])(_pending("m1-d1", 0.2, TimeoutPolicy.CONTINUE))
    assert first.verdict is Verdict.APPROVE and first.by == "timeout (continue)"
    log = journal.read()
    assert log.decisions == [first]
    # The restarted planner's decider answers from the journal, in order (waiting instead
    # would end in a stop by timeout, not the journal's approval), and refuses a journal
    # whose next decision is another one.
    again = service._decider(log.decisions)(_pending("m1-d1", 30.0, TimeoutPolicy.STOP))
    assert again == first
    with pytest.raises(ValueError, match="waits for 'm1-d2' where the journal has 'm1-d1'"):
        service._decider(log.decisions)(_pending("m1-d2", 30.0, TimeoutPolicy.STOP))
