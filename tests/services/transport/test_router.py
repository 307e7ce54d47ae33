"""The router process and clean exits: nothing hangs when sessions with callbacks close."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from eaog.services.transport.router import parse_args
from tests.services.transport.conftest import BOTH, Transport
from tests.support import RouterProcess, start_router

pytestmark = pytest.mark.integration

#: Generous bound on a child that should exit on its own (the machine is shared).
EXIT_BOUND_S = 30.0

NODE_SCRIPT = textwrap.dedent("""
    import sys
    from eaog.protocol import keys
    from eaog.protocol.keys import CallPolicy
    from eaog.protocol.messages import KbQuery, KbSnapshot, PlannerStatus, Stamp
    from eaog.services.transport import Node, TransportConfig

    cfg = TransportConfig(connect=(sys.argv[1],))
    with Node(cfg, name="server") as server, Node(cfg, name="client") as client:
        server.subscribe(keys.PLANNER_STATUS, lambda m: None)
        server.serve(keys.KB_QUERY, lambda q: KbSnapshot(revision=1, stamp=Stamp(0)))
        server.declare_alive("kb")
        client.wait_for(["kb"], 10)
        client.call(keys.KB_QUERY, KbQuery(request_id="r"), policy=CallPolicy(deadline_s=10))
        client.publish(keys.PLANNER_STATUS, PlannerStatus(Stamp(0), "m", 1, 0))
    print("done", flush=True)
""")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_router_stops_cleanly_on_signal(signum: signal.Signals) -> None:
    router = start_router()
    try:
        router.process.send_signal(signum)
        assert router.process.wait(EXIT_BOUND_S) == 0
        assert router.lines.get(timeout=EXIT_BOUND_S) == "eaog router stopped\n"
    finally:
        router.stop()


@BOTH
def test_node_process_with_callbacks_exits_without_hanging(transport: Transport) -> None:
    """A spawned process that opened two Nodes with callback subscribers, served, called and
    published, then left its ``with`` block, must exit by itself (on zenoh, through the
    router; in process, on one ``inproc/`` network of its own)."""
    done = subprocess.run([sys.executable, "-c", NODE_SCRIPT, transport.endpoint],
                          capture_output=True, text=True, timeout=EXIT_BOUND_S)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "done\n"


def test_forgotten_node_does_not_hang_the_exit(router: RouterProcess) -> None:
    """Without ``close`` a plain zenoh session with a callback subscriber hangs at exit (its
    callback thread is joined before ``atexit``); Node's exit hook closes it first."""
    script = textwrap.dedent("""
        import sys
        from eaog.protocol import keys
        from eaog.services.transport import Node, TransportConfig

        node = Node(TransportConfig(connect=(sys.argv[1],)), name="forgetful")
        node.subscribe(keys.PLANNER_STATUS, lambda m: None)
        node.declare_alive("forgetful")
        print("leaving", flush=True)
    """)
    done = subprocess.run([sys.executable, "-c", script, router.endpoint],
                          capture_output=True, text=True, timeout=EXIT_BOUND_S)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "leaving\n"


def test_router_on_a_taken_port_fails_fast(router: RouterProcess) -> None:
    done = subprocess.run([sys.executable, "-m", "eaog.services.transport.router",
                           "--listen", router.endpoint],
                          capture_output=True, text=True, timeout=EXIT_BOUND_S)
    assert done.returncode == 1
    assert "cannot start" in done.stderr


def test_parse_args_layers_file_then_flags(tmp_path: Path) -> None:
    config = tmp_path / "router.toml"
    config.write_text('lease_ms = 40000\nlisten = ["tcp/127.0.0.1:1"]\n')
    cfg = parse_args(["--config", str(config), "--listen", "tcp/127.0.0.1:2"])
    assert cfg.mode == "router"
    assert cfg.lease_ms == 40_000
    assert cfg.listen_endpoints == ("tcp/127.0.0.1:2",)
    assert parse_args([]).listen_endpoints == ("tcp/127.0.0.1:7447",)
    config.write_text("lease = 1\n")
    with pytest.raises(SystemExit):
        parse_args(["--config", str(config)])
