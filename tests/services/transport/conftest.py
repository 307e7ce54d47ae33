"""Fixtures for transport tests: nodes that are always closed, on either network, and raw
zenoh sessions on the real router of ``tests/conftest.py`` (the watchdog is there too).

``transport`` is zenoh (the test router) unless a test is parametrized over both networks
with :data:`BOTH`; in-process nodes of one test share an ``inproc/NAME`` endpoint that no
other test uses, and need no router.

Readiness is always an event (the router's ``ready`` line, a liveliness token, a matching
subscriber), never a fixed sleep. Processes are spawned, never forked (a process forked
after ``zenoh.open`` hangs)."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable, Iterator
from typing import Any, Literal, NamedTuple

import pytest
import zenoh

from eaog.services.transport import INPROC, Node, to_zenoh
from tests.support import RouterProcess, client_config

NodeFactory = Callable[..., Node]
Kind = Literal["zenoh", "inproc"]

#: Run a test once over zenoh (through the test router) and once in process.
BOTH = pytest.mark.parametrize("transport", ["zenoh", "inproc"], indirect=True)


class Transport(NamedTuple):
    kind: Kind
    endpoint: str

    @property
    def is_zenoh(self) -> bool:
        return self.kind == "zenoh"


def inproc_endpoint() -> str:
    """An in-process network no other test uses."""
    return f"{INPROC}test-{uuid.uuid4().hex}"


@pytest.fixture
def transport(request: pytest.FixtureRequest) -> Transport:
    """The network of this test's nodes: the test router, or a fresh in-process network."""
    kind: Kind = getattr(request, "param", "zenoh")
    if kind == "zenoh":
        router: RouterProcess = request.getfixturevalue("router")
        return Transport("zenoh", router.endpoint)
    return Transport("inproc", inproc_endpoint())


@pytest.fixture
def make_node(transport: Transport) -> Iterator[NodeFactory]:
    """``make_node(name, endpoint=None, **config)``: a client Node of the test's network
    (or of ``endpoint``), closed at teardown."""
    nodes: list[Node] = []

    def make(name: str, endpoint: str | None = None, **overrides: Any) -> Node:
        node = Node(client_config(endpoint or transport.endpoint, **overrides), name=name)
        nodes.append(node)
        return node

    try:
        yield make
    finally:
        for node in reversed(nodes):
            node.close()


@pytest.fixture
def raw_session(router: RouterProcess) -> Iterator[zenoh.Session]:
    """A plain zenoh client session (for what Node deliberately cannot do), closed after."""
    session = zenoh.open(to_zenoh(client_config(router.endpoint)))
    try:
        yield session
    finally:
        closer: Any = session  # close() is unannotated in zenoh's stubs
        closer.close()


def wait_matching(session: zenoh.Session, key: str, timeout_s: float = 10.0) -> Any:
    """A RELIABLE publisher on ``key`` once some subscriber matches it (an event, no sleep)."""
    publisher: Any = session.declare_publisher(key, reliability=zenoh.Reliability.RELIABLE)
    matched = threading.Event()
    listener: Any = publisher.declare_matching_listener(
        lambda status: matched.set() if status.matching else None)
    if publisher.matching_status.matching:  # already matched before the listener existed
        matched.set()
    ok = matched.wait(timeout_s)
    listener.undeclare()
    assert ok, f"no subscriber matched {key} within {timeout_s} s"
    return publisher
