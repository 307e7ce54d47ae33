"""Profile variables (``[variables]``, ``--set NAME=VALUE``, ``{timestamp}``) and start waves
(``ready_before_next``), with a real router and real dummy services on a free loopback port.
A probe service writes the argv and environment it was given to a file, then runs the dummy
service; waits are liveliness events or bounded polling, never fixed sleeps."""

from __future__ import annotations

import json
import queue
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from eaog.deploy.profile import ProfileError, load_profile
from eaog.deploy.supervisor import StackFailed, Supervisor
from tests.deploy.test_supervisor import BOUND_S, Lines, dummy, gone, write_profile
from tests.support import free_port, line_queue, stop_process

pytestmark = pytest.mark.integration

#: ``python -c PROBE OUT ARGS... -- DUMMY_ARGS...``: writes ARGS and $PROBE_VALUE to OUT as
#: JSON, then runs the dummy service with DUMMY_ARGS. No braces: they would be placeholders.
PROBE = ("import json, os, pathlib, runpy, sys; args = sys.argv[1:]; cut = args.index('--'); "
         "pathlib.Path(args[0]).write_text(json.dumps(dict(argv=args[1:cut], "
         "env=os.environ.get('PROBE_VALUE')))); "
         "sys.argv = ['dummy_service', *args[cut + 1:]]; "
         "runpy.run_module('eaog.deploy.dummy_service', run_name='__main__')")

#: ``{timestamp}``: the supervisor's start time.
TIMESTAMP = re.compile(r"\d{8}-\d{6}\Z")


def probe(name: str, out: Path, *args: str, **fields: Any) -> str:
    """A ``[[services]]`` table whose process records ``args`` (after expansion) in ``out``."""
    command = ["{python}", "-c", PROBE, str(out), *args, "--",
               "--connect", "{connect}", "--name", name]
    lines = [f"name = {json.dumps(name)}", f"command = {json.dumps(command)}"]
    lines += [f"{key} = {value}" for key, value in fields.items()]
    return "[[services]]\n" + "\n".join(lines) + "\n"


def recorded(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(out.read_text())
    return data


VARIABLES = '[variables]\nwho = "default"\nrun = "run-{who}-{timestamp}"\n'



def supervisor_cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "eaog.deploy.cli", "up", *args]


def drain(lines: queue.Queue[str | None]) -> list[str]:
    """Every line up to EOF (the process has exited, so EOF comes soon)."""
    got: list[str] = []
    for _ in range(100_000):
        line = lines.get(timeout=BOUND_S)
        if line is None:
            break
        got.append(line)
    return got


def run_until_stack_up(argv: list[str]) -> tuple[int, str, str]:
    """Run a supervisor command until it prints ``stack up``, then SIGINT it; its exit code,
    stdout and stderr. Fails if it does not come up within the bound."""
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None and process.stderr is not None
        lines, errors = line_queue(process.stdout), line_queue(process.stderr)
        seen: list[str] = []
        deadline = time.monotonic() + BOUND_S
        while not any(line.startswith("[supervisor] stack up") for line in seen):
            left = deadline - time.monotonic()
            assert left > 0, "no 'stack up' within the bound:\n" + "".join(seen)
            try:
                line = lines.get(timeout=left)
            except queue.Empty:
                continue
            assert line is not None, "the supervisor ended before 'stack up':\n" + "".join(seen)
            seen.append(line)
        process.send_signal(signal.SIGINT)
        process.wait(BOUND_S)
        return process.returncode, "".join(seen + drain(lines)), "".join(drain(errors))
    finally:
        stop_process(process, BOUND_S)
        if process.stderr is not None:
            process.stderr.close()


# --- variables ------------------------------------------------------------------------------


def test_variables_reach_the_child_argv_and_env(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    out = tmp_path / "probe.json"
    path = write_profile(tmp_path, port,
                         probe("alpha", out, "--who", "{who}", "--run", "{run}",
                               "--py", "{python}", "--at", "{connect}",
                               env='{ PROBE_VALUE = "{who}@{connect}" }'),
                         top=VARIABLES)
    supervisor = Supervisor(load_profile(path), output=Lines())
    supervisors.append(supervisor)
    supervisor.start()  # the probe wrote its file before its token appeared
    got = recorded(out)
    endpoint = f"tcp/127.0.0.1:{port}"
    who, run, py, at = got["argv"][1::2]
    assert got["argv"][::2] == ["--who", "--run", "--py", "--at"]
    assert (who, py, at) == ("default", sys.executable, endpoint)
    # A variable's own value is expanded too: {run} uses {who} and the built-in {timestamp}.
    assert run.startswith("run-default-") and TIMESTAMP.match(run.removeprefix("run-default-"))
    assert got["env"] == f"default@{endpoint}"


def test_set_on_the_command_line_overrides_the_profile_default(tmp_path: Path,
                                                               port: int) -> None:
    out = tmp_path / "probe.json"
    path = write_profile(tmp_path, port,
                         probe("alpha", out, "{who}", "{run}", env='{ PROBE_VALUE = "{who}" }'),
                         top=VARIABLES)
    # Through `eaog up`, which hands its arguments to the supervisor.
    code, stdout, errors = run_until_stack_up(
        [sys.executable, "-m", "eaog.deploy.cli", "up", "--profile", str(path),
         "--set", "who=from-cli", "--set", "timestamp=then", "--set", "unused=x"])
    assert code == 0, errors
    assert recorded(out) == {"argv": ["from-cli", "run-from-cli-then"], "env": "from-cli"}
    assert "[alpha] dummy alpha up" in stdout


def test_unknown_placeholder_exits_2_naming_it_and_starts_nothing(tmp_path: Path,
                                                                  port: int) -> None:
    path = write_profile(tmp_path, port, dummy("alpha"),
                         dummy("beta", "--token", "{whom}", ready_token='"beta"'))
    done = subprocess.run(supervisor_cli("--profile", str(path)),
                          capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 2
    assert "bad profile" in done.stderr
    assert "unknown placeholder {whom}" in done.stderr
    assert "--set whom=VALUE" in done.stderr
    assert "started" not in done.stdout


@pytest.mark.parametrize(("service", "variables", "match"), [
    (dummy("alpha", env='{ X = "{nope}" }'), "", r"unknown placeholder \{nope\}"),
    (dummy("alpha", "{a}"), '[variables]\na = "{b}"\n', r"unknown placeholder \{b\} in '\{b\}'"),
    (dummy("alpha", "{a}"), '[variables]\na = "x{b}"\nb = "{a}"\n',
     r"cycle: \{a\} -> \{b\} -> \{a\}"),
    (dummy("alpha"), '[variables]\nconnect = "tcp/127.0.0.1:1"\n',
     r"\{connect\} is built in"),
], ids=["in-env", "in-a-variable", "cycle", "built-in"])
def test_bad_placeholders_are_profile_errors(tmp_path: Path, service: str, variables: str,
                                             match: str) -> None:
    profile = load_profile(write_profile(tmp_path, free_port(), service, top=variables))
    out = Lines()
    with pytest.raises(ProfileError, match=match):
        Supervisor(profile, output=out)
    assert out.text() == ""  # nothing started


def test_api_variables_override_the_profile_and_timestamp_is_built_in(tmp_path: Path) -> None:
    path = write_profile(tmp_path, free_port(), dummy("alpha", "{who}", "{run}"), top=VARIABLES)
    # Constructing a Supervisor starts nothing; _services holds the expanded commands.
    default = Supervisor(load_profile(path), output=Lines())._services[0].argv
    assert default[-2] == "default" and TIMESTAMP.match(default[-1].removeprefix("run-default-"))
    overridden = Supervisor(load_profile(path), output=Lines(),
                            variables={"who": "api"})._services[0].argv
    assert overridden[-2] == "api" and overridden[-1].startswith("run-api-")


def test_local_profile_records_to_a_new_timestamped_file() -> None:
    local = Path(__file__).resolve().parents[2] / "deploy" / "profiles" / "local.toml"
    recorder = Supervisor(load_profile(local), output=Lines())._services[0]
    assert recorder.name == "recorder"
    record = recorder.argv[recorder.argv.index("-o") + 1]
    assert TIMESTAMP.match(record.removeprefix("recordings/eaog-").removesuffix(".mcap")), record


@pytest.mark.parametrize("bad", ["disks", "=3", "1x=3", "a-b=3"])
def test_set_without_a_name_and_equals_sign_is_a_usage_error(tmp_path: Path, bad: str) -> None:
    path = write_profile(tmp_path, free_port(), dummy("alpha"))
    done = subprocess.run(supervisor_cli("--profile", str(path), "--set", bad),
                          capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 2
    assert "usage:" in done.stderr
    assert f"--set needs NAME=VALUE, got {bad!r}" in done.stderr
    assert "started" not in done.stdout


# --- start waves ----------------------------------------------------------------------------


def supervisor_lines(text: str) -> list[str]:
    return [line.removeprefix("[supervisor] ") for line in text.splitlines()
            if line.startswith("[supervisor] ")]


def position(lines: list[str], prefix: str) -> int:
    found = [i for i, line in enumerate(lines) if line.startswith(prefix)]
    assert len(found) == 1, (prefix, lines)
    return found[0]


def test_services_after_a_ready_before_next_one_start_once_it_is_ready(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    profile = load_profile(write_profile(
        tmp_path, port, dummy("first", ready_before_next="true"), dummy("second"),
        dummy("third", ready_before_next="true"), dummy("fourth")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    supervisor.start()
    lines = supervisor_lines(out.text())
    at = {f"{what} {name}": position(lines, f"started {name} " if what == "started"
                                     else f"{name} ready ")
          for name in ("first", "second", "third", "fourth") for what in ("started", "ready")}
    assert at["started first"] < at["ready first"] < at["started second"]
    # second and third are one wave: launched together, then awaited together.
    assert at["started second"] < at["started third"] < at["ready second"] < at["ready third"]
    assert at["ready third"] < at["started fourth"] < at["ready fourth"]
    assert set(supervisor.pids()) == {"router", "first", "second", "third", "fourth"}
    # Waves stop in reverse: the last wave first, the first wave (a recorder) last.
    supervisor.stop()
    lines = supervisor_lines(out.text())
    gone = {name: position(lines, f"{name} stopped ")
            for name in ("first", "second", "third", "fourth", "router")}
    assert gone["fourth"] < min(gone["second"], gone["third"])
    assert max(gone["second"], gone["third"]) < gone["first"] < gone["router"]


def test_without_ready_before_next_services_start_together(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    profile = load_profile(write_profile(tmp_path, port, dummy("first"), dummy("second")))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    supervisor.start()
    lines = supervisor_lines(out.text())
    assert position(lines, "started second ") < position(lines, "first ready ")


def test_a_ready_before_next_service_that_never_gets_ready_keeps_the_next_unstarted(
        tmp_path: Path, port: int, supervisors: list[Supervisor]) -> None:
    later = tmp_path / "later.json"
    profile = load_profile(write_profile(
        tmp_path, port, dummy("gate", "--no-token", ready_timeout_s="2.0",
                              ready_before_next="true"),
        probe("later", later)))
    out = Lines()
    supervisor = Supervisor(profile, output=out)
    supervisors.append(supervisor)
    with pytest.raises(StackFailed) as caught:
        supervisor.start()
    assert caught.value.failed == ("gate",)
    assert "gate did not declare eaog/alive/gate within 2 s" in str(caught.value)
    assert "started later" not in out.text()
    assert not later.exists()  # never launched, not just unreported
    pids = [int(line.rsplit("pid ", 1)[1].split(")")[0])
            for line in supervisor_lines(out.text()) if line.startswith("started ")]
    assert len(pids) == 2  # router and gate
    assert all(gone(pid) for pid in pids)


def test_a_delayed_service_connects_to_its_delay_proxy_and_others_to_the_router(
        tmp_path: Path) -> None:
    """``delays`` (``--delay NAME=S``) or a profile's ``delay_s``: the service's
    ``{connect}`` becomes a loopback proxy of its own; the others keep the router's. Bad
    names and delays are profile errors naming them, before anything starts."""
    port = free_port()
    path = write_profile(tmp_path, port, dummy("alpha"), dummy("beta", delay_s=0.3))
    supervisor = Supervisor(load_profile(path), output=Lines(), delays={"alpha": 1.0})
    argv = {child.name: child.argv for child in supervisor._services}
    proxies = supervisor._proxies
    assert sorted(proxies) == ["alpha", "beta"]
    assert (proxies["alpha"].delay_s, proxies["beta"].delay_s) == (1.0, 0.3)
    for name in ("alpha", "beta"):
        connect = argv[name][argv[name].index("--connect") + 1]
        assert connect == f"tcp/127.0.0.1:{proxies[name].port}" != f"tcp/127.0.0.1:{port}"
        assert proxies[name].target == ("127.0.0.1", port)
    (tmp_path / "plain").mkdir()
    plain = Supervisor(load_profile(write_profile(tmp_path / "plain", port, dummy("gamma"))),
                       output=Lines())._services[0].argv
    assert plain[plain.index("--connect") + 1] == f"tcp/127.0.0.1:{port}"
    with pytest.raises(ProfileError, match="no service 'delta' in the profile"):
        Supervisor(load_profile(path), output=Lines(), delays={"delta": 1.0})
    with pytest.raises(ProfileError, match="delay_s must be between 0 and 5 s"):
        Supervisor(load_profile(path), output=Lines(), delays={"alpha": 9.0})
