"""Fixtures for transport tests: a real router subprocess on a free loopback port, nodes
that are always closed, raw zenoh sessions, and a watchdog so nothing can hang CI.

Readiness is always an event (the router's ``ready`` line, a liveliness token, a matching
subscriber), never a fixed sleep. Processes are spawned, never forked (FACTS.md)."""

from __future__ import annotations

import queue
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import IO, Any

import pytest
import zenoh

from eaog.services.transport import Node, TransportConfig, to_zenoh
from tests.support import free_port, stop_process

#: Bound on the router coming up (its ``ready`` line) and on it going down.
ROUTER_START_S = 30.0
ROUTER_STOP_S = 15.0




def _lines(stream: IO[str]) -> queue.Queue[str | None]:
    """A queue fed with ``stream``'s lines by a daemon thread (None at EOF)."""
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        for line in stream:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return lines


@dataclass
class RouterProcess:
    process: subprocess.Popen[str]
    port: int
    lines: queue.Queue[str | None]

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def stop(self) -> None:
        stop_process(self.process, ROUTER_STOP_S)


def start_router(*extra: str) -> RouterProcess:
    """Spawn ``python -m eaog.services.transport.router`` on a free port; returns once it
    printed its ``ready`` line (retries another port if one was taken meanwhile)."""
    for _ in range(3):
        port = free_port()
        process = subprocess.Popen(
            [sys.executable, "-m", "eaog.services.transport.router",
             "--listen", f"tcp/127.0.0.1:{port}", *extra],
            stdout=subprocess.PIPE, text=True)
        assert process.stdout is not None
        router = RouterProcess(process, port, _lines(process.stdout))
        try:
            line = router.lines.get(timeout=ROUTER_START_S)
        except queue.Empty:
            line = None
        if line is not None and line.startswith("eaog router ready"):
            return router
        router.stop()
    raise RuntimeError("the router did not start on three free ports")


@pytest.fixture
def router() -> Iterator[RouterProcess]:
    router = start_router()
    try:
        yield router
    finally:
        router.stop()


def client_config(endpoint: str, **overrides: Any) -> TransportConfig:
    return TransportConfig(mode="client", connect=(endpoint,), **overrides)


NodeFactory = Callable[..., Node]


@pytest.fixture
def make_node(router: RouterProcess) -> Iterator[NodeFactory]:
    """``make_node(name, endpoint=None, **config)``: a client Node of the test router
    (or of ``endpoint``), closed at teardown."""
    nodes: list[Node] = []

    def make(name: str, endpoint: str | None = None, **overrides: Any) -> Node:
        node = Node(client_config(endpoint or router.endpoint, **overrides), name=name)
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
