"""The supervisor with a real router and real dummy services on a free loopback port: coming
up, prefixed output, restarts, giving up, a service that never gets ready, staged shutdown
with no leftovers, and the command's exit codes. Waits are liveliness events or bounded
polling, never fixed sleeps."""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from eaog.deploy.profile import ProfileError, expanded, load_profile
from eaog.deploy.supervisor import ServiceGaveUp, StackFailed, Supervisor
from eaog.protocol import keys
from eaog.services.transport import TransportConfig, to_zenoh
from eaog.services.transport.access import AccessFolder
from tests.support import RouterProcess, free_port, start_router

pytestmark = pytest.mark.integration

#: Bound on anything that should happen "soon" on a shared 2-core machine.
BOUND_S = 30.0


class Lines(io.TextIOBase):
    """A thread-safe output sink tests can search."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._text: list[str] = []

    def write(self, text: str) -> int:
        with self._lock:
            self._text.append(text)
        return len(text)

    def text(self) -> str:
        with self._lock:
            return "".join(self._text)


def eventually(predicate: Callable[[], bool], timeout_s: float = BOUND_S) -> bool:
    """Bounded polling for conditions that have no event to wait on."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def gone(pid: int) -> bool:
    """No process and no process group with this id any more."""
    try:
        os.killpg(pid, 0)
    except ProcessLookupError:
        return True
    return False


def dummy(name: str, *extra: str, **fields: Any) -> str:
    """A ``[[services]]`` table running ``eaog.deploy.dummy_service``."""
    command = ["{python}", "-m", "eaog.deploy.dummy_service", "--connect", "{connect}",
               "--name", name, *extra]
    lines = [f"name = {json.dumps(name)}", f"command = {json.dumps(command)}"]
    lines += [f"{key} = {value}" for key, value in fields.items()]
    return "[[services]]\n" + "\n".join(lines) + "\n"


def write_profile(tmp_path: Path, port: int, *services: str, top: str = "") -> Path:
    path = tmp_path / "profile.toml"
    path.write_text(f"ready_timeout_s = 20.0\nsigint_timeout_s = 5.0\nsigterm_timeout_s = 5.0\n"
                    f"{top}\n[router]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n\n"
                    + "\n".join(services))
    return path



class Tokens:
    """A liveliness subscriber of the test's own (plain zenoh client), recording every
    appearance and disappearance of ``eaog/alive/*``."""

    def __init__(self, endpoint: str, credentials: Path) -> None:
        self._cond = threading.Condition()
        self.events: list[tuple[str, str]] = []
        cfg = TransportConfig(connect=(endpoint,), credentials=str(credentials))
        self._session: Any = zenoh.open(to_zenoh(cfg))
        self._subscriber: Any = self._session.liveliness().declare_subscriber(
            "eaog/alive/*", self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
        with self._cond:
            self.events.append((kind, str(sample.key_expr).rsplit("/", 1)[1]))
            self._cond.notify_all()

    def wait(self, predicate: Callable[[list[tuple[str, str]]], bool]) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self.events), timeout=BOUND_S)

    def close(self) -> None:
        self._subscriber.undeclare()
        self._session.close()


def alive(events: list[tuple[str, str]]) -> set[str]:
    """The tokens present after ``events``."""
    present: set[str] = set()
    for kind, name in events:
        (present.add if kind == "put" else present.discard)(name)
    return present


def test_stack_comes_up_with_prefixed_output_and_stops_without_leftovers(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    profile = load_profile(write_profile(tmp_path, port, dummy("alpha"),
                                         dummy("beta", "--token", "beta_ready",
                                               ready_token='"beta_ready"'),
                                         dummy("gamma")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    supervisor.start()
    pids = supervisor.pids()
    assert set(pids) == {"router", "alpha", "beta", "gamma"}
    tokens = Tokens(f"tcp/127.0.0.1:{port}", supervisor.credentials())
    try:
        assert tokens.wait(lambda ev: {n for k, n in ev if k == "put"}
                           >= {"router", "alpha", "beta_ready", "gamma"})
    finally:
        tokens.close()
    # stdout and stderr of each child, each line prefixed with its name.
    assert eventually(lambda: all(f"[{n}] dummy {n} says hello on stderr" in out.text()
                                  for n in ("alpha", "beta", "gamma")))
    for name in ("alpha", "beta", "gamma"):
        assert f"[{name}] dummy {name} up (pid {pids[name]})" in out.text()
    assert "[router] eaog router ready" in out.text()
    supervisor.stop()
    assert supervisor.pids() == {}
    assert all(gone(pid) for pid in pids.values())
    text = out.text()
    # One wave, stopped together, each on SIGINT; the router after them.
    stopping = [text.index(f"[{n}] dummy {n} stopping on SIGINT") for n in ("gamma", "beta",
                                                                           "alpha")]
    assert text.index("[router] eaog router stopped") > max(stopping)


def test_killed_child_is_restarted_and_its_token_reappears(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    profile = load_profile(write_profile(
        tmp_path, port, dummy("steady"),
        dummy("victim", restart="{ max_restarts = 2, backoff_initial_s = 0.2 }")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    supervisor.start()
    old = supervisor.pids()
    tokens = Tokens(f"tcp/127.0.0.1:{port}", supervisor.credentials())
    try:
        assert tokens.wait(lambda ev: ("put", "victim") in ev)
        os.kill(old["victim"], signal.SIGKILL)
        supervisor.watch(timeout_s=BOUND_S, until=lambda: "victim ready again" in out.text())
        assert "victim ready again" in out.text()
        assert tokens.wait(lambda ev: ev[ev.index(("delete", "victim")):].count(
            ("put", "victim")) >= 1 if ("delete", "victim") in ev else False)
    finally:
        tokens.close()
    new = supervisor.pids()
    assert new["victim"] != old["victim"]
    assert new["steady"] == old["steady"] and new["router"] == old["router"]
    assert "[supervisor] victim was killed by SIGKILL; restart 1 of 2" in out.text()
    supervisor.stop()
    assert all(gone(pid) for pid in (*old.values(), *new.values()))


def test_a_stopped_child_is_found_by_its_state_killed_and_restarted(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    """SIGSTOP: the kernel holds the process stopped (its session lives on until the
    router's 20 s lease runs out); the supervisor reads that state, kills the child and
    restarts it, and a child stopped for a moment only is left alone."""
    from eaog.deploy.supervision.child import process_state

    profile = load_profile(write_profile(
        tmp_path, port, dummy("steady"),
        dummy("frozen", restart="{ max_restarts = 2, backoff_initial_s = 0.2 }")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    supervisor.start()
    old = supervisor.pids()
    assert process_state(old["frozen"]) in ("R", "S")
    os.kill(old["steady"], signal.SIGSTOP)  # a moment only: well under a second
    assert eventually(lambda: process_state(old["steady"]) == "T")
    supervisor.watch(timeout_s=0.3)
    os.kill(old["steady"], signal.SIGCONT)
    os.kill(old["frozen"], signal.SIGSTOP)
    supervisor.watch(timeout_s=BOUND_S, until=lambda: "frozen ready again" in out.text())
    text = out.text()
    assert (f"[supervisor] frozen (pid {old['frozen']}) has been stopped (SIGSTOP) for "
            in text and "frozen, not busy; killing it" in text)
    assert "frozen ready again" in text
    assert f"steady (pid {old['steady']}) has been stopped" not in text
    new = supervisor.pids()
    assert new["frozen"] != old["frozen"] and new["steady"] == old["steady"]
    supervisor.stop()


def test_a_hung_child_is_found_by_its_silent_heartbeat_killed_and_restarted(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    """A child that runs but runs no Python (one C call holding the GIL): its session lives
    and the kernel says it is running, but its heartbeat stops; the supervisor kills it
    after ``SILENT_S`` and restarts it, and leaves a busy neighbour alone."""
    from eaog.services.transport.heartbeat import SILENT_S

    hang = tmp_path / "hang-now"
    profile = load_profile(write_profile(
        tmp_path, port, dummy("steady"),
        dummy("stuck", "--hang-file", str(hang),
              restart="{ max_restarts = 2, backoff_initial_s = 0.2 }")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    supervisor.start()
    old = supervisor.pids()
    supervisor.watch(timeout_s=2 * SILENT_S)  # beating: nobody is judged hung
    assert "has not beaten" not in out.text()
    hang.touch()
    supervisor.watch(timeout_s=BOUND_S, until=lambda: "dummy stuck hanging" in out.text())
    hang.unlink()  # the restarted one runs on
    supervisor.watch(timeout_s=BOUND_S, until=lambda: "stuck ready again" in out.text())
    text = out.text()
    assert (f"[supervisor] stuck (pid {old['stuck']}) has not beaten for " in text
            and "hung, not busy; killing it" in text)
    assert float(text.split("has not beaten for ")[1].split(" s")[0]) >= SILENT_S
    new = supervisor.pids()
    assert new["stuck"] != old["stuck"] and new["steady"] == old["steady"]
    supervisor.stop()


def test_child_crashing_past_its_limit_makes_the_supervisor_give_up(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    crash = tmp_path / "crash-now"
    profile = load_profile(write_profile(
        tmp_path, port, dummy("other"),
        dummy("flaky", "--crash-file", str(crash), "--exit-code", "7",
              restart="{ max_restarts = 2, backoff_initial_s = 0.1, backoff_max_s = 0.2 }")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    supervisor.start()
    crash.touch()  # every generation of flaky now crashes as soon as it is up
    with pytest.raises(ServiceGaveUp) as caught:
        supervisor.watch(timeout_s=2 * BOUND_S)
    assert caught.value.name == "flaky"
    assert caught.value.restarts == 2
    assert caught.value.returncode == 7
    assert "flaky exited with code 7 after 2 restart(s) (limit 2); giving up" in str(caught.value)
    assert "[flaky] dummy flaky crashing with code 7" in str(caught.value)
    assert "restart 2 of 2" in out.text()
    # The others keep running and are still supervised.
    assert set(supervisor.pids()) == {"router", "other"}
    supervisor.watch(timeout_s=0.3)


def test_service_that_never_declares_its_token_fails_start_naming_it(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    profile = load_profile(write_profile(tmp_path, port, dummy("fine"),
                                         dummy("mute", "--no-token", ready_timeout_s="3.0")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    with pytest.raises(StackFailed) as caught:
        supervisor.start()
    assert caught.value.failed == ("mute",)
    message = str(caught.value)
    assert "mute did not declare eaog/alive/mute within 3 s" in message
    assert "[mute] dummy mute running without a token" in message
    # start() stopped everything it had started.
    assert supervisor.pids() == {}
    pids = [int(line.rsplit("pid ", 1)[1].split(")")[0]) for line in out.text().splitlines()
            if line.startswith("[supervisor] started ")]
    assert len(pids) == 3
    assert all(gone(pid) for pid in pids)


def test_service_exiting_during_start_fails_start_at_once(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    profile = load_profile(write_profile(
        tmp_path, port, dummy("quitter", "--no-token", "--crash-after", "0", "--exit-code", "5")))
    supervisor = Supervisor(profile, output=Lines())
    supervisors.append(supervisor)
    with pytest.raises(StackFailed, match="quitter exited with code 5 before declaring"):
        supervisor.start()


def test_stop_escalates_to_sigkill_for_a_child_ignoring_signals(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    path = write_profile(tmp_path, port, dummy("stubborn", "--ignore", "INT", "--ignore", "TERM"))
    path.write_text(path.read_text().replace("sigint_timeout_s = 5.0", "sigint_timeout_s = 0.5")
                    .replace("sigterm_timeout_s = 5.0", "sigterm_timeout_s = 0.5"))
    out = Lines()
    supervisor = Supervisor(load_profile(path), output=out)
    supervisors.append(supervisor)
    supervisor.start()
    pid = supervisor.pids()["stubborn"]
    supervisor.stop()
    assert gone(pid)
    assert "stubborn (pid" in out.text() and "after SIGTERM" in out.text()
    assert "stubborn stopped (was killed by SIGKILL)" in out.text()


def test_cli_exits_nonzero_when_the_router_port_is_taken(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        path = write_profile(tmp_path, taken.getsockname()[1], dummy("never"))
        done = subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "up",
                               "--profile", str(path)],
                              capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 1
    assert "router exited with code 1 before listening" in done.stderr
    assert "[router] eaog router: cannot start" in done.stderr
    assert "started never" not in done.stdout


def test_cli_runs_until_sigint_and_exits_zero(tmp_path: Path, port: int) -> None:
    path = write_profile(tmp_path, port, dummy("solo"))
    process = subprocess.Popen([sys.executable, "-m", "eaog.deploy.cli", "up",
                                "--profile", str(path)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        for line in process.stdout:  # bounded by the watchdog
            if line.startswith("[supervisor] stack up"):
                break
        process.send_signal(signal.SIGINT)
        rest, errors = process.communicate(timeout=BOUND_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate(timeout=BOUND_S)
    assert process.returncode == 0, errors
    assert "[solo] dummy solo stopping on SIGINT" in rest
    assert rest.rstrip().endswith("[supervisor] stopped")


def test_cli_and_loader_refuse_a_bad_profile(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('[router]\nlisten = ["tcp/127.0.0.1:1"]\nlisen = []\n')
    with pytest.raises(ProfileError, match="lisen"):
        load_profile(path)
    path.write_text(dummy("router"))
    with pytest.raises(ProfileError, match="reserved"):
        load_profile(path)
    done = subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "up",
                           "--profile", str(path)],
                          capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 2
    assert "bad profile" in done.stderr


def test_shipped_profiles_load() -> None:
    profiles = Path(__file__).resolve().parents[2] / "deploy" / "profiles"
    local = load_profile(profiles / "local.toml")
    assert local.router.endpoint == "tcp/127.0.0.1:7447"
    assert not local.router.external
    assert load_profile(profiles / "multihost.toml").router.connect == "tls/ROUTER_HOST:7447"
    planner = load_profile(profiles / "multihost-planner.toml")
    assert planner.router.listen == ("tls/ROUTER_HOST:7447",)
    assert set(planner.router.identities) == {"world", "robot_{robot}", "perception"}
    run = expanded(planner)  # the task's robots by their ids
    assert set(run.router.identities) == {"world", "robot_pr2", "perception"}
    assert not {"world", "robot_pr2", "perception"} & {s.name for s in run.services}


def test_multihost_profile_runs_robot_side_services_against_an_external_router() -> None:
    multihost = load_profile(Path(__file__).resolve().parents[2] / "deploy" / "profiles"
                             / "multihost.toml")
    assert multihost.router.external
    assert multihost.router.endpoint == "tls/ROUTER_HOST:7447"
    commands = {s.name: s.command for s in multihost.services}
    assert commands == {
        "world": ("{python}", "-m", "eaog.deploy.cli", "service", "world", "--connect",
                  "{connect}", "--task", "{task}", "--scene", "{scene}", "--params", "{params}"),
        "robot_{robot}": ("{python}", "-m", "eaog.deploy.cli", "service", "robot",
                          "--robot", "{robot}", "--connect", "{connect}", "--task", "{task}",
                          "--scene", "{scene}", "--params", "{params}"),
        "perception": ("{python}", "-m", "eaog.deploy.cli", "service", "perception",
                       "--connect", "{connect}"),
    }
    # Expanded (constructing starts nothing): every service connects to the other host.
    supervisor = Supervisor(multihost, output=Lines(), variables={"disks": "4"})
    argv = {c.name: c.argv for c in supervisor._services}
    assert argv["robot_pr2"][1:] == ["-m", "eaog.deploy.cli", "service", "robot", "--robot",
                                     "pr2", "--connect", "tls/ROUTER_HOST:7447", "--task",
                                     "hanoi", "--scene", "", "--params", "disks=4"]
    assert argv["perception"][-2:] == ["--connect", "tls/ROUTER_HOST:7447"]
    assert argv["world"][-2:] == ["--params", "disks=4"]
    assert supervisor.pids() == {}


def external_profile(tmp_path: Path, endpoint: str, *services: str,
                     ready_timeout_s: float = 20.0) -> Path:
    """A profile whose router is another host's: its access folder (``tmp_path/access``,
    see :func:`secured_router`) copied here as it would be from that host."""
    path = tmp_path / "external.toml"
    path.write_text(f"ready_timeout_s = {ready_timeout_s}\nsigint_timeout_s = 5.0\n"
                    f"sigterm_timeout_s = 5.0\n\n[router]\nexternal = true\n"
                    f"connect = {json.dumps(endpoint)}\n"
                    f"access = {json.dumps(str(tmp_path / 'access'))}\n\n"
                    + "\n".join(services))
    return path


@pytest.fixture
def secured_router(tmp_path: Path) -> Iterator[tuple[RouterProcess, AccessFolder]]:
    """Another host's router, with the access folder it made for the services here."""
    folder = AccessFolder.create(tmp_path / "access", [keys.SUPERVISOR, keys.OPERATOR,
                                                       "alpha", "beta", "never"])
    router = start_router("--users", str(folder.users), "--acl", str(folder.acl))
    try:
        yield router, folder
    finally:
        router.stop()


def test_external_router_needs_connect(tmp_path: Path) -> None:
    path = tmp_path / "external.toml"
    path.write_text("[router]\nexternal = true\n" + dummy("alpha"))
    with pytest.raises(ProfileError, match=r"router\.external needs router\.connect"):
        load_profile(path)
    # listen does not matter for an external router, not even an empty one.
    path.write_text('[router]\nexternal = true\nlisten = []\nconnect = "tcp/127.0.0.1:1"\n')
    assert load_profile(path).router.endpoint == "tcp/127.0.0.1:1"


def test_external_router_mode_supervises_only_the_services_and_leaves_the_router_running(
        tmp_path: Path, secured_router: tuple[RouterProcess, AccessFolder],
        supervisors: list[Supervisor]) -> None:
    router, folder = secured_router
    profile = load_profile(external_profile(
        tmp_path, router.endpoint, dummy("alpha"),
        dummy("beta", restart="{ max_restarts = 1, backoff_initial_s = 0.2 }")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    supervisor.start()
    pids = supervisor.pids()
    assert set(pids) == {"alpha", "beta"}
    text = out.text()
    assert "started router" not in text and "[router]" not in text
    assert f"[supervisor] router ready (external, {router.endpoint})" in text
    assert (f"[supervisor] stack up: 2 service(s) alive, external router at {router.endpoint}"
            in text)
    tokens = Tokens(router.endpoint, supervisor.credentials())
    try:
        assert tokens.wait(lambda ev: alive(ev) >= {"alpha", "beta"})
        # Crashes are still restarted, and the restart confirmed, through the external router.
        os.kill(pids["beta"], signal.SIGKILL)
        supervisor.watch(timeout_s=BOUND_S, until=lambda: "beta ready again" in out.text())
        assert "beta ready again" in out.text()
        new = supervisor.pids()
        supervisor.stop()
        assert tokens.wait(lambda ev: not alive(ev) & {"alpha", "beta"})
    finally:
        tokens.close()
    assert supervisor.pids() == {}
    assert all(gone(pid) for pid in (*pids.values(), *new.values()))
    assert "[alpha] dummy alpha stopping on SIGINT" in out.text()
    # The router is not ours: still running, and still routing for a new client.
    assert router.process.poll() is None
    again = Tokens(router.endpoint, folder.credentials(keys.OPERATOR))
    try:
        assert again.wait(lambda ev: ("put", "router") in ev)
    finally:
        again.close()


def test_external_router_that_is_not_there_fails_start_naming_the_endpoint(
        tmp_path: Path, supervisors: list[Supervisor]) -> None:
    AccessFolder.create(tmp_path / "access", [keys.SUPERVISOR, keys.OPERATOR, "never"])
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    profile = load_profile(external_profile(tmp_path, endpoint, dummy("never"),
                                            ready_timeout_s=2.0))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    started = time.monotonic()
    with pytest.raises(StackFailed) as caught:
        supervisor.start()
    assert time.monotonic() - started >= 1.5  # it waited for the router, as long as asked
    assert caught.value.failed == ("router",)
    assert f"cannot reach the external router at {endpoint} within 2 s" in str(caught.value)
    assert "started never" not in out.text()
    assert supervisor.pids() == {}


def test_cli_exits_1_naming_an_external_router_it_cannot_reach(tmp_path: Path) -> None:
    AccessFolder.create(tmp_path / "access", [keys.SUPERVISOR, keys.OPERATOR, "never"])
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = external_profile(tmp_path, endpoint, dummy("never"), ready_timeout_s=2.0)
    done = subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "up",
                           "--profile", str(path)],
                          capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 1
    assert f"cannot reach the external router at {endpoint} within 2 s" in done.stderr
    assert "started never" not in done.stdout


def test_killed_router_is_restarted_and_services_reconnect(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    path = write_profile(tmp_path, port, dummy("client"))
    path.write_text(path.read_text().replace(
        "[router]\n", "[router]\nrestart = { max_restarts = 1, backoff_initial_s = 0.2 }\n"))
    out = Lines()
    supervisor = Supervisor(load_profile(path), output=out)
    supervisors.append(supervisor)
    supervisor.start()
    old = supervisor.pids()
    os.kill(old["router"], signal.SIGKILL)
    supervisor.watch(timeout_s=BOUND_S, until=lambda: "router ready again" in out.text())
    assert "router ready again" in out.text()
    # The untouched service reconnects on its own and its token is seen through the new router.
    tokens = Tokens(f"tcp/127.0.0.1:{port}", supervisor.credentials())
    try:
        assert tokens.wait(lambda ev: ("put", "client") in ev)
    finally:
        tokens.close()
    assert supervisor.pids()["client"] == old["client"]
