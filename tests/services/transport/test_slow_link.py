"""Request/reply over a slow link: the client reaches the router through a DelayProxy.

Only lower bounds on wall-clock time are asserted (the machine is shared). The reply is
larger than the ~3 KB shared-memory threshold, so the test also proves that shared memory is
off: otherwise the payload would bypass the proxy.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from eaog.deploy.delay_proxy import DelayProxy
from eaog.protocol import keys
from eaog.protocol.keys import CallPolicy
from eaog.protocol.messages import Fact, KbQuery, KbSnapshot, Stamp
from eaog.services.transport import Node
from tests.services.transport.conftest import NodeFactory
from tests.support import RouterProcess

pytestmark = pytest.mark.integration

BIG_FACTS = [Fact("on", [f"ring{i}", "rodA"]) for i in range(200)]


def answer(query: KbQuery) -> KbSnapshot:
    return KbSnapshot(revision=query.min_revision, stamp=Stamp(sec=0), facts=BIG_FACTS)


def _serve_kb(make_node: NodeFactory) -> Node:
    server = make_node("kb")
    server.serve(keys.KB_QUERY, answer)
    server.declare_alive("kb")
    return server


@pytest.fixture
def half_second_proxy(router: RouterProcess) -> Iterator[DelayProxy]:
    with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", router.port), delay_s=0.5) as proxy:
        yield proxy


def test_call_over_half_second_link_takes_a_round_trip_and_the_session_survives(
        make_node: NodeFactory, half_second_proxy: DelayProxy) -> None:
    server = _serve_kb(make_node)
    client = make_node("client", f"tcp/127.0.0.1:{half_second_proxy.port}")
    client.declare_alive("client")
    client.wait_for(["kb"], 20.0)

    for i in range(3):
        started = time.monotonic()
        reply = client.call(keys.KB_QUERY, KbQuery(request_id=f"q{i}", min_revision=i),
                            policy=CallPolicy(deadline_s=10.0, retries=2))
        assert time.monotonic() - started >= 1.0  # 2 x 0.5 s one-way
        assert reply.revision == i and len(reply.facts) == len(BIG_FACTS)

    assert client.counters().retries == 0
    assert client.counters().late_replies == 0
    server.wait_for(["client"], 20.0)  # the client's session is still up, seen from afar
    assert half_second_proxy.connections == 1  # never reconnected
    assert half_second_proxy.bytes_down > 3 * 3072  # the big replies went through the proxy


@pytest.mark.slow
def test_session_opens_and_call_succeeds_over_one_second_link(
        make_node: NodeFactory, router: RouterProcess) -> None:
    """Opening takes 2 round trips (>= 4 s here); a call with a 10 s deadline succeeds."""
    _serve_kb(make_node)
    with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", router.port), delay_s=1.0) as proxy:
        opened = time.monotonic()
        client = make_node("client", f"tcp/127.0.0.1:{proxy.port}")
        assert time.monotonic() - opened >= 4.0
        client.wait_for(["kb"], 30.0)

        started = time.monotonic()
        reply = client.call(keys.KB_QUERY, KbQuery(request_id="far", min_revision=9),
                            policy=CallPolicy(deadline_s=10.0, retries=2))

        assert time.monotonic() - started >= 2.0
        assert reply.revision == 9
        assert client.counters().late_replies == 0
        client.close()  # before the proxy goes, so the session ends cleanly
