"""Node on both networks (a real router subprocess, and the in-process network): pub/sub,
idempotent request/reply, retries, late replies, deadline policies, liveliness, ownership and
the threading model; on zenoh only, what takes a raw zenoh session (bad payloads)."""

from __future__ import annotations

import os
import queue
import threading
import time

import pytest
import zenoh

from eaog.protocol import codec, keys
from eaog.protocol.keys import CallPolicy
from eaog.protocol.messages import (
    ExecuteAck,
    ExecuteRequest,
    Fact,
    FailureReason,
    JointGoal,
    JointStates,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
    Outcome,
    PlannerStatus,
    PlanRequest,
    PlanResult,
    Rejected,
    RobotStateQuery,
    Stamp,
    StatsRequest,
)
from eaog.services.transport import (
    CalleeGone,
    DeadlineExceeded,
    Node,
    NodeClosed,
    RequestRejected,
    Sample,
    ServicesMissing,
    serving,
)
from tests.services.transport.conftest import BOTH, NodeFactory, Transport, wait_matching

pytestmark = pytest.mark.integration

WAIT_S = 10.0
LONG = CallPolicy(deadline_s=WAIT_S)


def status(depth: int) -> PlannerStatus:
    return PlannerStatus(stamp=Stamp(sec=1, nsec=2), mission="hanoi", depth=depth,
                         graph_index=0, hyperarc="h1", outcome=Outcome.SUCCEEDED)


def snapshot_for(query: KbQuery) -> KbSnapshot:
    return KbSnapshot(revision=query.min_revision, stamp=Stamp(sec=0))


def plan_for(request: PlanRequest) -> PlanResult:
    return PlanResult(request.request_id, request.agent, Outcome.SUCCEEDED)


def joints_for(query: RobotStateQuery) -> JointStates:
    return JointStates(Stamp(0), [], [])


def ack_for(request: ExecuteRequest) -> ExecuteAck:
    return ExecuteAck(request.request_id, Outcome.SUCCEEDED)


@BOTH
def test_pubsub_round_trip_of_a_protocol_message(make_node: NodeFactory) -> None:
    listener, talker = make_node("listener"), make_node("talker")
    got: queue.Queue[PlannerStatus] = queue.Queue()
    listener.subscribe(keys.PLANNER_STATUS, got.put)
    listener.declare_alive("listener")
    talker.wait_for(["listener"], WAIT_S)

    talker.publish(keys.PLANNER_STATUS, status(3))

    assert got.get(timeout=WAIT_S) == status(3)
    key = keys.PLANNER_STATUS.key()
    assert talker.counters().sent == {key: 1}
    assert listener.wait_counters(lambda c: c.received.get(key) == 1, WAIT_S)


@BOTH
def test_request_reply_is_idempotent_and_fully_recorded(make_node: NodeFactory) -> None:
    """Two sends of one request id: the handler runs once, both get the same reply, and a
    raw subscriber on ``eaog/**`` (the recorder's view) sees every request and reply, each
    carrying the request id as its attachment."""
    recorded: list[tuple[str, bytes | None]] = []
    lock = threading.Condition()

    def record(sample: Sample) -> None:
        with lock:
            recorded.append((sample.key, sample.attachment))
            lock.notify_all()

    recorder = make_node("recorder")
    recorder.subscribe_raw(keys.EVERYTHING, record)
    recorder.declare_alive("recorder")
    server, client = make_node("kb"), make_node("client")
    calls: list[KbUpdate] = []

    def apply(update: KbUpdate) -> KbUpdateResult:
        calls.append(update)
        return KbUpdateResult(request_id=update.request_id, outcome=Outcome.SUCCEEDED,
                              revision=len(calls))

    server.serve(keys.KB_UPDATE, apply)
    server.declare_alive("kb")
    client.wait_for(["kb", "recorder"], WAIT_S)
    update = KbUpdate(request_id="u-1", source="test", add_facts=[Fact("on", ["a", "b"])])

    first = client.call(keys.KB_UPDATE, update, policy=LONG)
    second = client.call(keys.KB_UPDATE, update, policy=LONG)

    assert first == second == KbUpdateResult("u-1", Outcome.SUCCEEDED, revision=1)
    assert calls == [update]
    assert server.counters().cached_replies == 1
    assert server.wait_counters(lambda c: sum(c.sent.values()) == 2, WAIT_S)
    sent = sum(client.counters().sent.values()) + sum(server.counters().sent.values())
    assert sent == 4
    with lock:
        assert lock.wait_for(lambda: len(recorded) >= sent, WAIT_S)
        assert sorted(recorded) == sorted(
            [("eaog/kb/update/req", b"u-1"), ("eaog/kb/update/rep", b"u-1")] * 2)
    assert recorder.counters().received == {"eaog/kb/update/req": 2, "eaog/kb/update/rep": 2}


class _SkewedClock:
    """The time module with a monotonic clock that can be moved on, so a test passes a
    cache's age limit at once and no machine's stall can pass it early."""

    def __init__(self) -> None:
        self.skew_s = 0.0

    def monotonic(self) -> float:
        return time.monotonic() + self.skew_s

    def __getattr__(self, name: str) -> object:
        return getattr(time, name)


@BOTH
def test_a_cached_reply_is_forgotten_once_no_retry_can_come(
        make_node: NodeFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """The reply cache keeps an id for twice its call's deadline (the longest a caller
    re-sends it), then lets it go: bounded in age as in count and bytes."""
    clock = _SkewedClock()
    monkeypatch.setattr(serving, "time", clock)
    quick = {"kb_update": CallPolicy(deadline_s=0.2, retries=0)}
    server, client = make_node("kb", deadlines=quick), make_node("client")
    calls: list[str] = []

    def apply(update: KbUpdate) -> KbUpdateResult:
        calls.append(update.request_id)
        return KbUpdateResult(request_id=update.request_id, outcome=Outcome.SUCCEEDED,
                              revision=len(calls))

    server.serve(keys.KB_UPDATE, apply)
    server.declare_alive("kb")
    client.wait_for(["kb"], WAIT_S)
    for request_id in ("old", "old"):  # a retry within the window: served from the cache
        client.call(keys.KB_UPDATE, KbUpdate(request_id, "test"), policy=LONG)
    clock.skew_s = 0.5  # past 2 x 0.2 s
    client.call(keys.KB_UPDATE, KbUpdate("new", "test"), policy=LONG)  # evicts "old"
    client.call(keys.KB_UPDATE, KbUpdate("old", "test"), policy=LONG)
    assert calls == ["old", "new", "old"]
    assert server.counters().cached_replies == 1


@BOTH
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

    spy.subscribe(keys.KB_QUERY.requests, watch)
    spy.declare_alive("spy")
    server.serve(keys.KB_QUERY, slow_first)
    server.declare_alive("kb")
    client.wait_for(["kb", "spy"], WAIT_S)

    reply = client.call(keys.KB_QUERY, KbQuery(request_id="q-7", min_revision=7),
                        policy=CallPolicy(deadline_s=3.0, retries=2))

    assert reply.revision == 7
    assert reply.request_id == "q-7"  # stamped by serve: the handler left it empty
    assert len(seen) >= 2 and set(seen) == {"q-7"}
    assert client.counters().retries >= 1
    assert server.counters().handler_calls == 1


@BOTH
def test_a_handler_that_raises_answers_at_once_with_its_error(make_node: NodeFactory) -> None:
    """A handler bug is answered, not dropped: the caller hears why on the first attempt,
    instead of re-sending to a handler that raises again until its deadline."""
    server, client = make_node("kb"), make_node("client")
    calls: list[str] = []

    def broken(query: KbQuery) -> KbSnapshot:
        calls.append(query.request_id)
        raise ZeroDivisionError("a bug in the handler")

    server.serve(keys.KB_QUERY, broken)
    server.declare_alive("kb")
    client.wait_for(["kb"], WAIT_S)
    with pytest.raises(RequestRejected) as raised:
        client.call(keys.KB_QUERY, KbQuery(request_id="q-8"),
                    policy=CallPolicy(deadline_s=WAIT_S, retries=3))
    assert raised.value.reason is FailureReason.INTERNAL_ERROR
    assert "ZeroDivisionError: a bug in the handler" in raised.value.detail
    assert calls == ["q-8"]  # one attempt: no retry was needed to learn it
    assert server.counters().handler_errors == 1


@BOTH
def test_reply_after_the_deadline_is_dropped_and_counted(make_node: NodeFactory) -> None:
    server, client = make_node("kb"), make_node("client")
    release = threading.Event()

    def held(query: KbQuery) -> KbSnapshot:
        release.wait(WAIT_S)
        return snapshot_for(query)

    server.serve(keys.KB_QUERY, held)
    server.declare_alive("kb")
    client.wait_for(["kb"], WAIT_S)

    started = time.monotonic()
    with pytest.raises(DeadlineExceeded) as raised:
        client.call(keys.KB_QUERY, KbQuery(request_id="late", min_revision=1),
                    policy=CallPolicy(deadline_s=0.5, retries=0))
    assert time.monotonic() - started >= 0.5
    assert raised.value.request_id == "late" and raised.value.attempts == 1

    release.set()
    assert client.wait_counters(lambda c: c.late_replies == 1, WAIT_S)
    reply = client.call(keys.KB_QUERY, KbQuery(request_id="next", min_revision=2), policy=LONG)
    assert reply.revision == 2  # its own reply, not the late one
    assert client.counters().late_replies == 1


@BOTH
def test_a_call_without_policy_takes_the_configs_override(make_node: NodeFactory) -> None:
    """Nobody serves: the call re-sends the same request ``retries`` times inside the
    deadline the config gives ``kb_query``, then raises."""
    client = make_node("client", deadlines={"kb_query": CallPolicy(deadline_s=0.6, retries=1)})
    started = time.monotonic()
    with pytest.raises(DeadlineExceeded) as raised:
        client.call(keys.KB_QUERY, KbQuery(request_id="nobody"))
    assert time.monotonic() - started >= 0.6
    assert (raised.value.deadline_s, raised.value.attempts) == (0.6, 2)
    assert raised.value.key == "eaog/kb/query/req"
    counters = client.counters()
    assert counters.sent == {"eaog/kb/query/req": 2} and counters.retries == 1


@BOTH
def test_wait_for_sees_tokens_and_names_the_missing(make_node: NodeFactory,
                                                    transport: Transport) -> None:
    server, client = make_node("kb"), make_node("client")
    server.declare_alive("kb")
    # The router announces itself too; the in-process network has none.
    assert client.wait_for(["kb", "router"] if transport.is_zenoh else ["kb"], WAIT_S)

    with pytest.raises(ServicesMissing) as raised:
        client.wait_for(["kb", "ghost", "phantom"], 0.3)
    assert raised.value.missing == ("ghost", "phantom")
    assert "ghost" in str(raised.value)

    stop = threading.Event()
    stop.set()
    # Asked to stop: no raise (waiting would raise ServicesMissing after WAIT_S).
    assert client.wait_for(["ghost"], WAIT_S, stop=stop) is False

    server.close()  # its token goes with its session, once the router has passed that on
    deadline = time.monotonic() + WAIT_S
    for _ in range(1000):  # bounded: the removal travels through the router (a loaded CI
        try:                # machine once took longer than one 0.3 s look)
            client.wait_for(["kb"], 0.3)
        except ServicesMissing as gone:
            assert "kb" in str(gone)
            break
        # Still there: a look returns at once, so look again a little later (100 quick
        # looks had once passed in no time on a loaded machine, before the removal came).
        assert time.monotonic() < deadline, "the closed server's token never went away"
        time.sleep(0.05)
    else:
        raise AssertionError("the closed server's token never went away")


@BOTH
def test_declare_alive_serves_the_nodes_stats(make_node: NodeFactory) -> None:
    server, client = make_node("kb"), make_node("client")
    server.declare_alive("kb", detail="revision 0", parameters={"disks": 3, "seed": 7})
    client.wait_for(["kb"], WAIT_S)

    stats = client.call(keys.STATS, StatsRequest("s-1"), policy=LONG, service="kb")

    assert (stats.request_id, stats.service, stats.pid) == ("s-1", "kb", os.getpid())
    assert (stats.detail, stats.parameters) == ("revision 0", {"disks": 3, "seed": 7})
    assert (stats.sent, stats.received) == (1, 1)  # the reply itself, the request
    assert stats.sent_by_key == {"eaog/stats/kb/rep": 1}  # what ``sent`` counts, by key
    assert server.wait_counters(lambda c: c.sent == {"eaog/stats/kb/rep": 1}, WAIT_S)


@pytest.mark.parametrize("transport", ["zenoh"], indirect=True)
def test_bad_payload_is_counted_not_raised(make_node: NodeFactory,
                                           raw_session: zenoh.Session) -> None:
    listener = make_node("listener")
    got: queue.Queue[PlannerStatus] = queue.Queue()
    listener.subscribe(keys.PLANNER_STATUS, got.put)
    publisher = wait_matching(raw_session, keys.PLANNER_STATUS.key())

    publisher.put(b"{not json")
    publisher.put(codec.encode(KbQuery(request_id="wrong type")))
    publisher.put(codec.encode(status(1)))

    assert got.get(timeout=WAIT_S) == status(1)
    assert listener.counters().decode_errors == 2
    assert got.empty()
    publisher.undeclare()


@pytest.mark.parametrize("transport", ["zenoh"], indirect=True)
def test_a_rejected_reply_goes_by_a_replies_subscriber_as_no_error(
        make_node: NodeFactory, raw_session: zenoh.Session) -> None:
    """A server answers a request it cannot read with ``Rejected``: the run's client, which
    watches the replies go by, logged it as an undecodable sample."""
    watcher = make_node("watcher")
    got: queue.Queue[KbSnapshot] = queue.Queue()
    watcher.subscribe(keys.KB_QUERY.replies, got.put)
    publisher = wait_matching(raw_session, keys.KB_QUERY.replies.key())

    publisher.put(codec.encode(Rejected("q-1", "unreadable")))
    publisher.put(codec.encode(snapshot_for(KbQuery(request_id="q-2", min_revision=3))))

    assert got.get(timeout=WAIT_S).revision == 3
    counters = watcher.counters()
    assert (counters.decode_errors, counters.rejected_replies_seen) == (0, 1)
    assert got.empty()
    publisher.undeclare()


@BOTH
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

    server.serve(keys.KB_QUERY, stuck)
    server.serve(keys.KB_UPDATE, update)
    server.subscribe(keys.PLANNER_STATUS, got.put)
    server.declare_alive("kb")
    client.wait_for(["kb"], WAIT_S)

    caller = threading.Thread(target=lambda: client.call(
        keys.KB_QUERY, KbQuery(request_id="stuck"), policy=LONG))
    caller.start()
    try:
        assert entered.wait(WAIT_S)
        result = client.call(keys.KB_UPDATE, KbUpdate(request_id="u", source="t"), policy=LONG)
        client.publish(keys.PLANNER_STATUS, status(2))
        assert result.revision == 5
        assert got.get(timeout=WAIT_S) == status(2)
    finally:
        release.set()
        caller.join(WAIT_S)


def test_a_key_served_in_lanes_handles_lanes_at_once_and_each_id_once(
        make_node: NodeFactory) -> None:
    """Lanes (the TMP Interface's robots): while lane a's handler is stuck, lane b's request
    is answered; a second request of lane a waits behind the first; a retried id of the
    stuck request waits in its lane too and gets the cached reply, the handler once."""
    server, client, again = make_node("kb"), make_node("client"), make_node("again")
    release, entered = threading.Event(), threading.Event()
    calls: list[str] = []
    lock = threading.Lock()

    def apply(update: KbUpdate) -> KbUpdateResult:
        with lock:
            calls.append(update.request_id)
            revision = len(calls)
        if update.request_id == "a-1":
            entered.set()
            release.wait(WAIT_S)
        return KbUpdateResult(update.request_id, Outcome.SUCCEEDED, revision=revision)

    server.serve(keys.KB_UPDATE, apply, lanes=lambda update: update.source)
    server.declare_alive("kb")
    client.wait_for(["kb"], WAIT_S)
    replies: queue.Queue[KbUpdateResult] = queue.Queue()

    def call(request_id: str, lane: str, caller: Node | None = None) -> threading.Thread:
        thread = threading.Thread(target=lambda: replies.put((caller or client).call(
            keys.KB_UPDATE, KbUpdate(request_id=request_id, source=lane), policy=LONG)))
        thread.start()
        return thread

    callers = [call("a-1", "a")]
    try:
        assert entered.wait(WAIT_S)
        callers += [call("a-2", "a"), call("a-1", "a", again)]
        other = client.call(keys.KB_UPDATE, KbUpdate(request_id="b-1", source="b"),
                            policy=LONG)
        assert other.outcome is Outcome.SUCCEEDED
        with lock:
            assert calls == ["a-1", "b-1"]  # a-2 waits behind a-1, in lane a
    finally:
        release.set()
        for caller in callers:
            caller.join(WAIT_S)
    got = sorted((r.request_id, r.revision) for r in (replies.get(timeout=WAIT_S)
                                                     for _ in callers))
    assert calls == ["a-1", "b-1", "a-2"]
    assert got == [("a-1", 1), ("a-1", 1), ("a-2", 3)]
    assert server.counters().handler_calls == 3


@BOTH
def test_wrong_types_and_keys_are_refused(make_node: NodeFactory) -> None:
    """mypy refuses these; at run time the node still does, before anything is sent."""
    node = make_node("node")
    with pytest.raises(TypeError, match="carries PlannerStatus"):
        node.publish(keys.PLANNER_STATUS, KbQuery(request_id="x"))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="carries KbQuery"):
        node.call(keys.KB_QUERY, KbUpdate(request_id="x", source="t"),  # type: ignore[arg-type]
                  policy=CallPolicy(deadline_s=1.0))
    with pytest.raises(TypeError, match="request_id"):
        node.call(keys.KB_QUERY, KbQuery(request_id=""), policy=CallPolicy(deadline_s=1.0))
    with pytest.raises(ValueError, match="takes"):
        node.publish(keys.PLANNER_STATUS, status(0), agent="right_arm")
    with pytest.raises(ValueError, match="takes"):  # the agent is missing
        node.call(keys.PLAN, PlanRequest("p", "right_arm", [], JointGoal([])), robot="pr2",
                  policy=CallPolicy(deadline_s=1.0))
    with pytest.raises(ValueError, match="plain key segment"):
        node.subscribe(keys.PLAN.replies, lambda message: None, robot="pr2", agent="**")
    with pytest.raises(ValueError, match="not a robot id"):
        node.subscribe(keys.JOINT_STATES, lambda message: None, robot="pr2_b")
    node.serve(keys.KB_QUERY, snapshot_for)
    with pytest.raises(ValueError, match="already served"):
        node.serve(keys.KB_QUERY, snapshot_for)
    assert node.counters().sent == {}


@BOTH
def test_closed_node_refuses_work_and_closes_twice(make_node: NodeFactory) -> None:
    node: Node = make_node("node")
    node.subscribe(keys.PLANNER_STATUS, lambda message: None)
    node.close()
    node.close()
    assert node.closed
    with pytest.raises(NodeClosed):
        node.publish(keys.PLANNER_STATUS, status(0))
    with pytest.raises(NodeClosed):
        node.subscribe(keys.KB_SNAPSHOT, lambda message: None)
    with pytest.raises(NodeClosed):
        node.call(keys.KB_QUERY, KbQuery(request_id="after"), policy=LONG)


@BOTH
def test_closing_a_node_ends_its_pending_call(make_node: NodeFactory) -> None:
    node = make_node("client")
    raised: list[BaseException] = []

    def call() -> None:
        try:
            node.call(keys.KB_QUERY, KbQuery(request_id="pending"),
                      policy=CallPolicy(deadline_s=60.0, retries=0))
        except BaseException as exc:
            raised.append(exc)

    caller = threading.Thread(target=call)
    caller.start()
    assert node.wait_counters(lambda c: c.sent.get("eaog/kb/query/req") == 1, WAIT_S)
    node.close()
    caller.join(WAIT_S)  # far inside the call's 60 s deadline: only close() ends it
    assert not caller.is_alive()
    assert len(raised) == 1 and isinstance(raised[0], NodeClosed), raised


@BOTH
def test_a_service_serves_and_publishes_only_what_the_table_gives_it(
        make_node: NodeFactory) -> None:
    robot = make_node("robot_pr2")
    with pytest.raises(ValueError, match="gives it to motion_planner_pr2_left_arm"):
        robot.serve(keys.PLAN, plan_for, robot="pr2", agent="left_arm")
    with pytest.raises(ValueError, match="gives it to knowledge_base"):
        robot.publish(keys.KB_SNAPSHOT, KbSnapshot(revision=1, stamp=Stamp(0)))
    with pytest.raises(ValueError, match="gives it to robot_tiago"):  # another robot's
        robot.serve(keys.ROBOT_STATE, joints_for, robot="tiago")
    robot.serve(keys.ROBOT_STATE, joints_for, robot="pr2")  # its own: accepted
    robot.serve(keys.EXECUTE, ack_for, robot="pr2", agent="left_arm")  # each of its agents'
    robot.publish(keys.JOINT_STATES, JointStates(Stamp(0), [], []), robot="pr2")
    planner = make_node("motion_planner_pr2_left_arm")
    with pytest.raises(ValueError, match="gives it to motion_planner_pr2_right_arm"):
        planner.serve(keys.PLAN, plan_for, robot="pr2", agent="right_arm")
    planner.serve(keys.PLAN, plan_for, robot="pr2", agent="left_arm")
    tool = make_node("bench-tool")  # not a stack service: not held to the table
    tool.serve(keys.PLAN, plan_for, robot="pr2", agent="right_arm")
    tool.publish(keys.KB_SNAPSHOT, KbSnapshot(revision=1, stamp=Stamp(0)))


def _dying_callee(make_node: NodeFactory
                  ) -> tuple[Node, Node, threading.Event, threading.Event]:
    """A knowledge base that takes a request and dies with it in hand once ``release`` is
    set (``started``: it has the request), and a client that sees it alive."""
    started, release = threading.Event(), threading.Event()

    def dying(update: KbUpdate) -> KbUpdateResult:
        started.set()
        release.wait(WAIT_S)
        first.close()  # dies: a handler that raises in a live node answers its error
        raise RuntimeError("killed before it could answer")

    first, client = make_node("knowledge_base"), make_node("client")
    first.serve(keys.KB_UPDATE, dying)
    first.declare_alive("knowledge_base")
    client.wait_for(["knowledge_base"], WAIT_S)
    return first, client, started, release


def _answering_callee(make_node: NodeFactory) -> None:
    """The knowledge base come back: it answers every update."""
    second = make_node("knowledge_base")
    second.serve(keys.KB_UPDATE, lambda u: KbUpdateResult(u.request_id, Outcome.SUCCEEDED,
                                                          revision=1))
    second.declare_alive("knowledge_base")


@BOTH
def test_a_call_asks_a_restarted_callee_again_at_once(make_node: NodeFactory) -> None:
    """The callee dies with the request in hand (its token goes) and a new one comes up:
    the caller asks the new one at once, within the one attempt it has (retries=0), where
    it used to wait the attempt out."""
    first, client, started, release = _dying_callee(make_node)
    got: list[KbUpdateResult] = []
    caller = threading.Thread(target=lambda: got.append(client.call(
        keys.KB_UPDATE, KbUpdate("u-9", "test"), policy=CallPolicy(deadline_s=60.0, retries=0))))
    caller.start()
    assert started.wait(WAIT_S)
    release.set()
    first.close()
    _answering_callee(make_node)
    caller.join(WAIT_S * 2)
    assert got == [KbUpdateResult("u-9", Outcome.SUCCEEDED, revision=1)]
    counters = client.counters()
    assert counters.restart_resends == 1 and counters.retries == 0


@BOTH
def test_a_callee_away_longer_than_the_deadline_is_waited_for_not_given_up_on(
        make_node: NodeFactory) -> None:
    """The callee dies with the request in hand and its restart takes longer than the
    call's whole deadline: the clock stands still while it is away, so the call gets its
    answer from the new one instead of failing for the restart (a hyper-arc would have
    failed and been re-planned for a fault of the plumbing)."""
    first, client, started, release = _dying_callee(make_node)
    policy = CallPolicy(deadline_s=1.0, retries=1, gone_s=30.0)
    got: list[object] = []

    def call() -> None:
        try:
            got.append(client.call(keys.KB_UPDATE, KbUpdate("u-7", "test"), policy=policy))
        except BaseException as exc:
            got.append(exc)

    caller = threading.Thread(target=call)
    caller.start()
    assert started.wait(WAIT_S)
    release.set()
    first.close()
    time.sleep(3 * policy.deadline_s)  # away three deadlines long
    assert got == []
    _answering_callee(make_node)
    caller.join(WAIT_S * 2)
    assert got == [KbUpdateResult("u-7", Outcome.SUCCEEDED, revision=1)]


@BOTH
def test_a_call_to_a_callee_gone_for_good_ends_before_its_deadline(
        make_node: NodeFactory) -> None:
    """The callee dies and nothing comes back: the call ends ``gone_s`` after its token
    went, not at its deadline (a mission's is hours); a later call to it ends at once."""
    started = threading.Event()

    def dying(update: KbUpdate) -> KbUpdateResult:
        started.set()
        callee.close()  # dies: a handler that raises in a live node answers its error
        raise RuntimeError("killed before it could answer")

    callee, client = make_node("knowledge_base"), make_node("client")
    callee.serve(keys.KB_UPDATE, dying)
    callee.declare_alive("knowledge_base")
    client.wait_for(["knowledge_base"], WAIT_S)
    policy = CallPolicy(deadline_s=600.0, retries=0, gone_s=1.0)
    errors: list[BaseException] = []

    def call() -> None:
        try:
            client.call(keys.KB_UPDATE, KbUpdate("u-1", "test"), policy=policy)
        except BaseException as exc:
            errors.append(exc)

    caller = threading.Thread(target=call)
    caller.start()
    assert started.wait(WAIT_S)
    callee.close()
    caller.join(WAIT_S * 2)
    assert not caller.is_alive()
    assert len(errors) == 1 and isinstance(errors[0], CalleeGone)
    assert "knowledge_base is gone" in str(errors[0])
    with pytest.raises(CalleeGone):  # still gone: no new wait of gone_s
        client.call(keys.KB_UPDATE, KbUpdate("u-2", "test"), policy=policy)
