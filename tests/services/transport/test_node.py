"""Node against a real router subprocess: pub/sub, idempotent request/reply, retries, late
replies, liveliness, bad payloads, and the threading model."""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import pytest
import zenoh

from eaog.protocol import codec, keys
from eaog.protocol.messages import (
    Fact,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
    Outcome,
    PlannerStatus,
    Stamp,
)
from eaog.services.transport import DeadlineExceeded, Node, NodeClosed, ServicesMissing
from tests.services.transport.conftest import NodeFactory, wait_matching

pytestmark = pytest.mark.integration

WAIT_S = 10.0


def status(depth: int) -> PlannerStatus:
    return PlannerStatus(stamp=Stamp(sec=1, nsec=2), mission="hanoi", depth=depth,
                         graph_index=0, hyperarc="h1", outcome=Outcome.SUCCEEDED)


def snapshot_for(query: KbQuery) -> KbSnapshot:
    return KbSnapshot(revision=query.min_revision, stamp=Stamp(sec=0))


def test_pubsub_round_trip_of_a_protocol_message(make_node: NodeFactory) -> None:
    listener, talker = make_node("listener"), make_node("talker")
    got: queue.Queue[PlannerStatus] = queue.Queue()
    listener.subscribe("planner_status", PlannerStatus, got.put)
    listener.declare_alive("listener")
    talker.wait_for(["listener"], WAIT_S)

    talker.publish("planner_status", status(3))

    assert got.get(timeout=WAIT_S) == status(3)
    key = keys.key("planner_status")
    assert talker.counters().sent == {key: 1}
    assert listener.wait_counters(lambda c: c.received.get(key) == 1, WAIT_S)


def test_request_reply_is_idempotent_and_fully_recorded(
        make_node: NodeFactory, raw_session: zenoh.Session) -> None:
    """Two sends of one request id: the handler runs once, both get the same reply, and a
    subscriber on ``eaog/**`` (the recorder's view) sees every request and reply."""
    recorded: list[str] = []
    lock = threading.Condition()

    def record(sample: zenoh.Sample) -> None:
        with lock:
            recorded.append(str(sample.key_expr))
            lock.notify_all()

    recorder: Any = raw_session.declare_subscriber("eaog/**", record)
    recorder_token: Any = raw_session.liveliness().declare_token(
        keys.key("alive", service="recorder"))
    server, client = make_node("kb"), make_node("client")
    calls: list[KbUpdate] = []

    def apply(update: KbUpdate) -> KbUpdateResult:
        calls.append(update)
        return KbUpdateResult(request_id=update.request_id, outcome=Outcome.SUCCEEDED,
                              revision=len(calls))

    server.serve("kb_update_req", apply)
    server.declare_alive("kb")
    client.wait_for(["kb", "recorder"], WAIT_S)
    update = KbUpdate(request_id="u-1", source="test", add_facts=[Fact("on", ["a", "b"])])

    first = client.call("kb_update_req", update, KbUpdateResult, deadline_s=WAIT_S)
    second = client.call("kb_update_req", update, KbUpdateResult, deadline_s=WAIT_S)

    assert first == second == KbUpdateResult("u-1", Outcome.SUCCEEDED, revision=1)
    assert calls == [update]
    assert server.counters().cached_replies == 1
    sent = sum(client.counters().sent.values()) + sum(server.counters().sent.values())
    assert sent == 4
    with lock:
        assert lock.wait_for(lambda: len(recorded) >= sent, WAIT_S)
        assert sorted(recorded) == sorted(["eaog/kb/update/req", "eaog/kb/update/rep"] * 2)
    recorder_token.undeclare()
    recorder.undeclare()


def test_retry_carries_the_same_request_id(make_node: NodeFactory) -> None:
    """The first attempt's handler is held until the retry has been seen, so the call only
    succeeds if the retry carried the same id (the server answers it from its cache)."""
    server, client, spy = make_node("kb"), make_node("client"), make_node("spy")
    seen: list[str] = []
    retried = threading.Event()

    def watch(query: KbQuery) -> None:
        seen.append(query.request_id)
        if len(seen) >= 2:
            retried.set()

    def slow_first(query: KbQuery) -> KbSnapshot:
        assert retried.wait(WAIT_S)
        return snapshot_for(query)

    spy.subscribe("kb_query_req", KbQuery, watch)
    spy.declare_alive("spy")
    server.serve("kb_query_req", slow_first)
    server.declare_alive("kb")
    client.wait_for(["kb", "spy"], WAIT_S)

    reply = client.call("kb_query_req", KbQuery(request_id="q-7", min_revision=7), KbSnapshot,
                        deadline_s=3.0, retries=2)

    assert reply.revision == 7
    assert len(seen) >= 2 and set(seen) == {"q-7"}
    assert client.counters().retries >= 1
    assert server.counters().handler_calls == 1


def test_reply_after_the_deadline_is_dropped_and_counted(make_node: NodeFactory) -> None:
    server, client = make_node("kb"), make_node("client")
    release = threading.Event()

    def held(query: KbQuery) -> KbSnapshot:
        release.wait(WAIT_S)
        return snapshot_for(query)

    server.serve("kb_query_req", held)
    server.declare_alive("kb")
    client.wait_for(["kb"], WAIT_S)

    started = time.monotonic()
    with pytest.raises(DeadlineExceeded) as raised:
        client.call("kb_query_req", KbQuery(request_id="late", min_revision=1), KbSnapshot,
                    deadline_s=0.5, retries=0)
    assert time.monotonic() - started >= 0.5
    assert raised.value.request_id == "late" and raised.value.attempts == 1

    release.set()
    assert client.wait_counters(lambda c: c.late_replies == 1, WAIT_S)
    reply = client.call("kb_query_req", KbQuery(request_id="next", min_revision=2), KbSnapshot,
                        deadline_s=WAIT_S)
    assert reply.revision == 2  # its own reply, not the late one
    assert client.counters().late_replies == 1


def test_wait_for_sees_tokens_and_names_the_missing(make_node: NodeFactory) -> None:
    server, client = make_node("kb"), make_node("client")
    server.declare_alive("kb")
    client.wait_for(["kb", "router"], WAIT_S)

    with pytest.raises(ServicesMissing) as raised:
        client.wait_for(["kb", "ghost", "phantom"], 0.3)
    assert raised.value.missing == ("ghost", "phantom")
    assert "ghost" in str(raised.value)

    server.close()  # its token goes with its session
    with pytest.raises(ServicesMissing, match="kb"):
        client.wait_for(["kb"], 0.3)


def test_bad_payload_is_counted_not_raised(make_node: NodeFactory,
                                           raw_session: zenoh.Session) -> None:
    listener = make_node("listener")
    got: queue.Queue[PlannerStatus] = queue.Queue()
    listener.subscribe("planner_status", PlannerStatus, got.put)
    publisher = wait_matching(raw_session, keys.key("planner_status"))

    publisher.put(b"{not json")
    publisher.put(codec.encode(KbQuery(request_id="wrong type")))
    publisher.put(codec.encode(status(1)))

    assert got.get(timeout=WAIT_S) == status(1)
    assert listener.counters().decode_errors == 2
    assert got.empty()
    publisher.undeclare()


def test_a_blocked_handler_does_not_block_other_keys(make_node: NodeFactory) -> None:
    """One worker per key: while the KB-query handler is stuck, the same node still
    answers updates and delivers subscriptions."""
    server, client = make_node("kb"), make_node("client")
    release, entered = threading.Event(), threading.Event()
    got: queue.Queue[PlannerStatus] = queue.Queue()

    def stuck(query: KbQuery) -> KbSnapshot:
        entered.set()
        release.wait(WAIT_S)
        return snapshot_for(query)

    def update(request: KbUpdate) -> KbUpdateResult:
        return KbUpdateResult(request.request_id, Outcome.SUCCEEDED, revision=5)

    server.serve("kb_query_req", stuck)
    server.serve("kb_update_req", update)
    server.subscribe("planner_status", PlannerStatus, got.put)
    server.declare_alive("kb")
    client.wait_for(["kb"], WAIT_S)

    caller = threading.Thread(target=lambda: client.call(
        "kb_query_req", KbQuery(request_id="stuck"), KbSnapshot, deadline_s=WAIT_S))
    caller.start()
    try:
        assert entered.wait(WAIT_S)
        result = client.call("kb_update_req", KbUpdate(request_id="u", source="t"),
                             KbUpdateResult, deadline_s=WAIT_S)
        client.publish("planner_status", status(2))
        assert result.revision == 5
        assert got.get(timeout=WAIT_S) == status(2)
    finally:
        release.set()
        caller.join(WAIT_S)


def test_wrong_types_and_keys_are_refused(make_node: NodeFactory) -> None:
    node = make_node("node")
    with pytest.raises(TypeError, match="carries PlannerStatus"):
        node.publish("planner_status", KbQuery(request_id="x"))
    with pytest.raises(TypeError, match="carries KbQuery"):
        node.subscribe("kb_query_req", KbSnapshot, lambda m: None)
    with pytest.raises(TypeError, match="carries KbSnapshot"):
        node.call("kb_query_req", KbQuery(request_id="x"), KbUpdateResult, deadline_s=1.0)
    with pytest.raises(ValueError, match="liveliness"):
        node.publish("alive", status(0), service="x")
    with pytest.raises(KeyError, match="no key named"):
        node.publish("nope", status(0))
    with pytest.raises(TypeError, match="request_id"):
        node.call("kb_query_req", KbQuery(request_id=""), KbSnapshot, deadline_s=1.0)


def test_closed_node_refuses_work_and_closes_twice(make_node: NodeFactory) -> None:
    node: Node = make_node("node")
    node.subscribe("planner_status", PlannerStatus, lambda m: None)
    node.close()
    node.close()
    assert node.closed
    with pytest.raises(NodeClosed):
        node.publish("planner_status", status(0))


def test_a_service_serves_and_publishes_only_what_the_table_gives_it(
        make_node: NodeFactory) -> None:
    robot = make_node("robot")
    with pytest.raises(ValueError, match="gives it to motion_planner_left_arm"):
        robot.serve("plan_req", lambda request: request, agent="left_arm")
    with pytest.raises(ValueError, match="gives it to knowledge_base"):
        robot.publish("kb_snapshot", KbSnapshot(revision=1, stamp=Stamp(0)))
    robot.serve("robot_state_req", lambda request: request)  # its own: accepted
    planner = make_node("motion_planner_left_arm")
    with pytest.raises(ValueError, match="gives it to motion_planner_right_arm"):
        planner.serve("plan_req", lambda request: request, agent="right_arm")
    tool = make_node("bench-tool")  # not a stack service: not held to the table
    tool.serve("plan_req", lambda request: request, agent="left_arm")
