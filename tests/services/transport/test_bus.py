"""The in-process network (``inproc/NAME`` endpoints): key-expression matching as in zenoh,
liveliness history and changes, one delivery at a time per subscriber, a node's own samples,
isolation between names, and the network's lifetime. No router: delivery is synchronous on
the publisher's thread, so what a put delivered is counted when it returns."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh

from eaog.protocol import codec, keys
from eaog.protocol.keys import CallPolicy
from eaog.protocol.messages import KbQuery, KbSnapshot, Outcome, PlannerStatus, Stamp
from eaog.services.transport import (
    INPROC,
    LocalNetwork,
    Node,
    Sample,
    ServicesMissing,
    TransportConfig,
)
from eaog.services.transport.bus import Bus, BusClosed, LocalBus, open_bus
from tests.services.transport.conftest import inproc_endpoint

WAIT_S = 10.0


def status(depth: int) -> PlannerStatus:
    return PlannerStatus(Stamp(depth), "hanoi", depth, 0, outcome=Outcome.SUCCEEDED)


def inproc(endpoint: str) -> TransportConfig:
    return TransportConfig(connect=(endpoint,))


@pytest.fixture
def endpoint() -> str:
    return inproc_endpoint()


BusFactory = Callable[..., Bus]
NodeFactory = Callable[..., Node]


@pytest.fixture
def buses(endpoint: str) -> Iterator[BusFactory]:
    """``open(endpoint=None)``: a bus on this test's network (or another), closed after."""
    opened: list[Bus] = []

    def open_(other: str | None = None) -> Bus:
        opened.append(bus := open_bus(inproc(other or endpoint), "test"))
        return bus

    yield open_
    for bus in reversed(opened):
        bus.close()


@pytest.fixture
def nodes(endpoint: str) -> Iterator[NodeFactory]:
    """``make(name, endpoint=None)``: a Node on this test's network (or another), closed
    after."""
    made: list[Node] = []

    def make(name: str, other: str | None = None) -> Node:
        made.append(node := Node(inproc(other or endpoint), name=name))
        return node

    yield make
    for node in reversed(made):
        node.close()


# --- key expressions ------------------------------------------------------------------------


@pytest.mark.parametrize(("expr", "key", "expected"), [
    ("eaog/kb/snapshot", "eaog/kb/snapshot", True),
    ("eaog/kb/snap", "eaog/kb/snapshot", False),  # chunks, not prefixes
    ("eaog/kb", "eaog/kb/snapshot", False),
    ("eaog/kb/snapshot", "eaog/kb", False),
    ("eaog/kb/*", "eaog/kb/snapshot", True),
    ("eaog/*/snapshot", "eaog/kb/snapshot", True),
    ("eaog/*", "eaog/kb/snapshot", False),  # * is one chunk ...
    ("eaog/*", "eaog", False),  # ... never none
    ("eaog/mp/*/*/plan/req", "eaog/mp/pr2/right_arm/plan/req", True),
    ("eaog/mp/*/plan/req", "eaog/mp/pr2/right_arm/plan/req", False),
    ("eaog/alive/*", "eaog/alive/kb", True),
    ("eaog/**", "eaog/kb/snapshot", True),  # ** is any number of chunks ...
    ("eaog/**", "eaog", True),  # ... zero too
    ("**", "eaog/mp/pr2/right_arm/plan/rep", True),
    ("eaog/**/rep", "eaog/rep", True),
    ("eaog/**/rep", "eaog/mp/pr2/right_arm/plan/rep", True),
    ("eaog/**/rep", "eaog/mp/pr2/right_arm/plan/req", False),
    ("eaog/**/plan/**", "eaog/mp/pr2/right_arm/plan/req", True),
    ("eaog/**/kb/*", "eaog/kb", False),
    ("other/**", "eaog/kb/snapshot", False),
])
def test_matches_like_zenoh(expr: str, key: str, expected: bool) -> None:
    assert keys.includes(expr, key) is expected
    assert zenoh.KeyExpr(expr).includes(zenoh.KeyExpr(key)) is expected  # the reference


def test_each_channels_wildcard_matches_its_own_keys_only() -> None:
    for channel in keys.CHANNELS:
        key = channel.key(**{f: "pr2" if f == "robot" else "right_arm" for f in channel.fields})
        assert keys.includes(keys.EVERYTHING, key)
        assert [c for c in keys.CHANNELS if keys.includes(c.wildcard(), key)] == [channel], key
    assert keys.includes(keys.ALIVE.wildcard(), keys.ALIVE.key(service="kb"))
    assert not any(keys.includes(c.wildcard(), keys.ALIVE.key(service="kb")) for c in keys.CHANNELS)


# --- the bus --------------------------------------------------------------------------------


def test_inproc_endpoints_open_a_local_bus(buses: BusFactory) -> None:
    bus = buses()
    assert isinstance(bus, LocalBus)
    got: list[Sample] = []
    bus.subscribe("eaog/tp/*", got.append)
    bus.put("eaog/tp/status", b"payload", b"id-1", droppable=False)
    bus.put("eaog/kb/snapshot", b"elsewhere", None, droppable=True)
    assert [(s.key, s.payload, s.attachment) for s in got] == [
        ("eaog/tp/status", b"payload", b"id-1")]
    assert got[0].timestamp_ns is not None and got[0].timestamp_ns > 0


def test_a_token_watcher_sees_existing_tokens_then_changes(buses: BusFactory) -> None:
    a, b, watcher_bus = buses(), buses(), buses()
    token_a = a.declare_token("eaog/alive/a")
    a.declare_token("eaog/elsewhere/a")  # outside the watched expression
    events: list[tuple[str, bool]] = []

    watcher = watcher_bus.watch_tokens("eaog/alive/*", lambda key, present:
                                       events.append((key, present)))
    assert events == [("eaog/alive/a", True)]  # history, before watch_tokens returned

    twice = [b.declare_token("eaog/alive/b"), b.declare_token("eaog/alive/b")]
    assert events[1:] == [("eaog/alive/b", True)]  # a second declaration changes nothing
    twice[0].undeclare()
    assert events[2:] == []  # still declared once
    token_a.undeclare()
    token_a.undeclare()  # idempotent
    assert events[2:] == [("eaog/alive/a", False)]
    b.close()  # closing a session undeclares what it left
    assert events[3:] == [("eaog/alive/b", False)]

    watcher.undeclare()
    a.declare_token("eaog/alive/late")
    assert len(events) == 4  # no more changes after undeclare


def test_a_subscribers_callback_never_runs_twice_at_once(buses: BusFactory) -> None:
    """Two threads publish on one key at the same time: the callback runs one sample at a
    time (as zenoh's callback thread), and each publisher's samples arrive in order."""
    per_thread = 300
    bus = buses()
    inside = 0
    overlaps = 0
    seen: dict[bytes, list[int]] = {b"a": [], b"b": []}
    guard = threading.Lock()

    def callback(sample: Sample) -> None:
        nonlocal inside, overlaps
        with guard:
            inside += 1
            overlaps += inside > 1
        time.sleep(0.0002)  # long enough for the other thread to come in
        assert sample.attachment is not None
        seen[sample.attachment].append(int(sample.payload))
        with guard:
            inside -= 1

    bus.subscribe("eaog/tp/status", callback)
    start = threading.Barrier(2)

    def publish(name: bytes) -> None:
        publisher = buses()
        start.wait()
        for i in range(per_thread):
            publisher.put("eaog/tp/status", str(i).encode(), name, droppable=False)

    threads = [threading.Thread(target=publish, args=(name,)) for name in seen]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(WAIT_S)
    assert overlaps == 0
    assert seen == {b"a": list(range(per_thread)), b"b": list(range(per_thread))}


def test_two_names_are_isolated(buses: BusFactory, endpoint: str) -> None:
    other = inproc_endpoint()
    here, there, also_here = buses(), buses(other), buses()
    got_here: list[str] = []
    got_there: list[str] = []
    also_here.subscribe("eaog/**", lambda s: got_here.append(s.key))
    there.subscribe("eaog/**", lambda s: got_there.append(s.key))
    tokens: list[str] = []
    there.watch_tokens("eaog/alive/*", lambda key, present: tokens.append(key))

    here.put("eaog/tp/status", b"{}", None, droppable=False)
    here.declare_token("eaog/alive/here")

    assert got_here == ["eaog/tp/status"] and got_there == [] and tokens == []


def test_nodes_on_two_names_do_not_see_each_other(nodes: NodeFactory) -> None:
    other = inproc_endpoint()
    talker, listener, stranger = nodes("talker"), nodes("listener"), nodes("stranger", other)
    listener.subscribe(keys.PLANNER_STATUS, lambda message: None)
    stranger.subscribe(keys.PLANNER_STATUS, lambda message: None)
    stranger.declare_alive("stranger")

    talker.publish(keys.PLANNER_STATUS, status(1))

    key = keys.PLANNER_STATUS.key()
    assert listener.counters().received == {key: 1}  # synchronous: counted at the put
    assert stranger.counters().received == {}
    with pytest.raises(ServicesMissing, match="stranger"):
        talker.wait_for(["stranger"], 0.2)


def test_a_node_receives_its_own_samples_and_answers_its_own_calls(nodes: NodeFactory) -> None:
    node = nodes("self")
    got: queue.Queue[PlannerStatus] = queue.Queue()
    raw: list[str] = []
    node.subscribe(keys.PLANNER_STATUS, got.put)
    node.subscribe_raw(keys.EVERYTHING, lambda sample: raw.append(sample.key))
    node.serve(keys.KB_QUERY, lambda q: KbSnapshot(revision=q.min_revision, stamp=Stamp(0)))

    node.publish(keys.PLANNER_STATUS, status(4))
    reply = node.call(keys.KB_QUERY, KbQuery("own", min_revision=4),
                      policy=CallPolicy(deadline_s=WAIT_S))

    assert got.get(timeout=WAIT_S) == status(4)
    assert (reply.request_id, reply.revision) == ("own", 4)
    assert raw == ["eaog/tp/status", "eaog/kb/query/req", "eaog/kb/query/rep"]


def test_a_bad_payload_is_counted_not_raised(nodes: NodeFactory, buses: BusFactory) -> None:
    listener = nodes("listener")
    got: queue.Queue[PlannerStatus] = queue.Queue()
    listener.subscribe(keys.PLANNER_STATUS, got.put)
    raw = buses()
    key = keys.PLANNER_STATUS.key()

    raw.put(key, b"{not json", None, droppable=False)
    raw.put(key, codec.encode(KbQuery(request_id="wrong type")), None, droppable=False)
    raw.put(key, codec.encode(status(1)), None, droppable=False)

    assert got.get(timeout=WAIT_S) == status(1)
    assert listener.counters().decode_errors == 2
    assert got.empty()


def test_a_network_lives_while_some_bus_is_open(endpoint: str) -> None:
    name = endpoint.removeprefix(INPROC)
    first = LocalNetwork.named(name)
    a = LocalBus(first)
    second = LocalNetwork.named(name)
    b = LocalBus(second)
    assert second is first
    a.close()
    a.close()  # idempotent: gives the network back once
    joined = LocalNetwork.named(name)
    probe = LocalBus(joined)
    try:
        assert joined is first  # b still holds it
        got: list[str] = []
        probe.subscribe("eaog/**", lambda s: got.append(s.key))
        b.put("eaog/tp/status", b"{}", None, droppable=False)
        assert got == ["eaog/tp/status"]
    finally:
        probe.close()
        b.close()
    fresh = LocalNetwork.named(name)  # every bus closed: a new network of that name
    try:
        assert fresh is not first
    finally:
        LocalBus(fresh).close()
    with pytest.raises(BusClosed):
        a.put("eaog/tp/status", b"{}", None, droppable=False)
    with pytest.raises(BusClosed):
        a.subscribe("eaog/**", lambda s: None)


def test_nodes_release_their_network_on_close(endpoint: str) -> None:
    """A token left by a node of a network that has been released is not seen by a later
    network of the same name: every node closed its bus."""
    name = endpoint.removeprefix(INPROC)
    with Node(inproc(endpoint), name="first") as first:
        first.declare_alive("first")
        network = LocalNetwork.named(name)
        LocalBus(network).close()  # a look at the network, given back at once
    later = LocalNetwork.named(name)
    try:
        assert later is not network
    finally:
        LocalBus(later).close()
    with Node(inproc(endpoint), name="second") as second, \
            pytest.raises(ServicesMissing, match="first"):
        second.wait_for(["first"], 0.2)
