"""Optional services (the operator console): switched on and off by a variable, never waited
for, and never a reason for the stack to stop."""

from __future__ import annotations

import socket
import threading
from pathlib import Path

import pytest

from eaog.deploy.profile import DEFAULT_PROFILE, ProfileError, expanded, load_profile
from eaog.deploy.supervisor import Supervisor
from eaog.protocol import keys
from eaog.protocol.messages import StatsRequest
from eaog.services.console import node as console_node
from eaog.services.transport import Node
from tests.deploy.test_supervisor import BOUND_S, Lines, dummy, eventually, write_profile


def test_the_shipped_console_is_off_unless_asked_and_optional_when_on() -> None:
    profile = load_profile(DEFAULT_PROFILE)
    assert "console" not in {s.name for s in expanded(profile).services}
    on = {s.name: s for s in expanded(profile, {"console": "0"}).services}
    assert on["console"].optional
    assert "--port" in on["console"].command
    # Optional: the console and the viewer (for people); every other service is needed.
    assert {name for name, s in on.items() if s.optional} == {"console", "viewer"}


def test_a_switch_names_a_variable(tmp_path: Path) -> None:
    profile = load_profile(write_profile(tmp_path, 7447, dummy("x", switch='"nowhere"')))
    with pytest.raises(ProfileError, match=r"unknown placeholder \{nowhere\}"):
        expanded(profile)


@pytest.mark.integration
def test_an_optional_service_that_cannot_start_never_stops_the_stack(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    """The console's port is taken: it exits at once, is restarted up to its limit, then
    given up on; the stack came up without waiting for it and keeps being supervised."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        console_port = taken.getsockname()[1]
        console = ("[[services]]\nname = \"console\"\noptional = true\n"
                   "switch = \"console\"\nrestart = { max_restarts = 1, "
                   "backoff_initial_s = 0.1, backoff_max_s = 0.1 }\n"
                   "command = [\"{python}\", \"-m\", \"eaog.deploy.cli\", \"service\", "
                   "\"console\", \"--connect\", \"{connect}\", \"--port\", \"{console}\"]\n")
        profile = load_profile(write_profile(
            tmp_path, port, dummy("needed"), console,
            top=f"[variables]\nconsole = \"{console_port}\"\n"))
        out = Lines()
        supervisor = Supervisor(profile, output=out)
        supervisors.append(supervisor)
        supervisor.start()
        assert "needed" in supervisor.pids()
        supervisor.watch(until=lambda: "the stack goes on without it" in out.text(),
                         timeout_s=2 * BOUND_S)
        assert "console is optional: the stack goes on without it" in out.text(), out.text()
        assert "Address already in use" in out.text()
        assert set(supervisor.pids()) == {"router", "needed"}
        supervisor.watch(timeout_s=0.3)  # still supervising, nothing raised
        assert eventually(lambda: "needed" in supervisor.pids())


def test_a_console_switched_off_is_left_out(tmp_path: Path) -> None:
    profile = load_profile(write_profile(
        tmp_path, 7447, dummy("a"), dummy("console", switch='"console"', optional="true"),
        top="[variables]\nconsole = \"off\"\n"))
    assert [s.name for s in expanded(profile).services] == ["a"]
    assert [s.name for s in expanded(profile, {"console": "8470"}).services] == ["a", "console"]


@pytest.mark.integration
def test_a_console_can_join_by_hand_a_stack_brought_up_without_one(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    """``eaog up`` without the console still makes the console's credentials (new at every
    start), so the operator can start one later; it joins as itself."""
    supervisor = Supervisor(load_profile(write_profile(tmp_path, port, dummy("a"))),
                            output=Lines())
    supervisors.append(supervisor)
    supervisor.start()
    _, body = console_node.PROGRAM.prepare(
        [], supervisor.client_config(keys.CONSOLE), announce=False)
    stop = threading.Event()
    thread = threading.Thread(target=body, args=(stop,), daemon=True)
    thread.start()
    try:
        with Node(supervisor.client_config(), name="eaog-run") as operator:
            assert operator.wait_for([keys.CONSOLE], BOUND_S)
            stats = operator.call(keys.STATS, StatsRequest("t/by-hand"), service=keys.CONSOLE)
        assert stats.detail.startswith("http://127.0.0.1:")
    finally:
        stop.set()
        thread.join(timeout=15)


def test_the_live_view_is_off_unless_asked() -> None:
    """Foxglove's WebSocket has no authentication: every user of the machine could watch a
    live view, so neither the shipped stack nor the viewer alone serves one unless asked."""
    from eaog.services.viewer import node as viewer_node

    profile = load_profile(DEFAULT_PROFILE)
    viewer = next(s for s in profile.services if s.name == "viewer")
    at = viewer.command.index("--live")
    assert viewer.command[at + 1] == "{view}" and profile.variables["view"] == "off"
    parser = viewer_node.PROGRAM.parser()
    assert not viewer_node._configure(parser.parse_args([])).live
    assert viewer_node._configure(parser.parse_args(["--live", "on"])).live
