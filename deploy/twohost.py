"""Two hosts on one machine: a robot behind a slow link, and its ground station.

The paper's case is a robot with little human oversight, reached over a link that is slow
and sometimes down. Here each side runs in a network namespace of its own (root is needed
to make them), joined by a veth pair, and only that link is slow:

- the **robot** namespace (``10.77.N.1``): the whole stack, ``eaog up`` with the local
  profile, its router listening on loopback (its services) and on the veth (the ground's
  link), its access folder kept so that the ground holds a copy of the operator's
  credentials;
- the **ground** namespace (``10.77.N.2``): the delay proxy (loopback to the robot's veth
  address, the delay in each direction, a blackout on SIGUSR1), the ground station's
  router (``deploy/profiles/ground.toml``: joined to the robot's router through the proxy,
  as the robot stack's operator), a second recorder, and the operator's ``eaog run``.

The mission runs at local speed on the robot's side; the operator waits for its result over
the slow link, and the ground recorder records what crosses it, fetching from the robot's
publishers what it missed while the link was down.

    sudo .venv/bin/eaog twohost --disks 3 --delay 1.0 --blackout 30
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import re
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Final

from eaog.deploy.children import Child
from eaog.deploy.profile import DEFAULT_PROFILE
from eaog.services.recorder.node import identity
from eaog.services.recorder.recording import open_recording

GROUND_PROFILE: Final = DEFAULT_PROFILE.parent / "ground.toml"
#: The proxy's port in the ground namespace (nothing else listens there).
_LINK_PORT: Final = 17447
#: Longest a side may take to come up, and a mission to end.
_UP_S: Final = 300.0
_MISSION_S: Final = 1800.0
_STATUS = re.compile(r"\[graph +\d+\] ")
#: Messages missing on the ground that the detail names one by one.
_MISSING_NAMED: Final = 12


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=30)


def delete_namespace(ns: str) -> None:
    """Kill everything in network namespace ``ns`` and delete it (its veth ends with it)."""
    found = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True,
                           timeout=30, check=False)
    for pid in found.stdout.split():
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)
    subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30, check=False)


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "no `ip` command (Debian's iproute2)"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    probe = f"eaog-probe-{secrets.token_hex(3)}"
    try:
        ip("netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"cannot make a network namespace: {getattr(exc, 'stderr', '') or exc}"
    ip("netns", "del", probe)
    return None


#: One end of a veth pair: its namespace, interface and address (a /30 with the other).
End = tuple[str, str, str]


def make_namespaces(names: Sequence[str], pairs: Sequence[tuple[End, End]]) -> None:
    """Network namespaces ``names``, loopback up in each, and a veth pair for each of
    ``pairs``; on a failure, the namespaces made so far are deleted."""
    made: list[str] = []
    try:
        for ns in names:
            ip("netns", "add", ns)
            made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        for pair in pairs:
            ip("link", "add", pair[0][1], "type", "veth", "peer", "name", pair[1][1])
            for ns, end, address in pair:
                ip("link", "set", end, "netns", ns)
                ip("-n", ns, "addr", "add", f"{address}/30", "dev", end)
                ip("-n", ns, "link", "set", end, "up")
    except BaseException:
        for ns in made:
            delete_namespace(ns)
        raise


class Namespaces:
    """The robot's and the ground's network namespaces and the veth pair between them;
    everything in them is killed and they are deleted on exit."""

    def __init__(self) -> None:
        tag = secrets.token_hex(3)
        self.robot, self.ground = f"eaog-r-{tag}", f"eaog-g-{tag}"
        self._veth = (f"vr-{tag}", f"vg-{tag}")
        #: The robot's end of the link: its router drops rather than blocks there.
        self.robot_link = self._veth[0]
        subnet = random.randrange(256)
        self.robot_ip, self.ground_ip = f"10.77.{subnet}.1", f"10.77.{subnet}.2"

    def __enter__(self) -> Namespaces:
        robot_end, ground_end = self._veth
        make_namespaces((self.robot, self.ground), [((self.robot, robot_end, self.robot_ip),
                                                     (self.ground, ground_end, self.ground_ip))])
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for ns in (self.ground, self.robot):
            delete_namespace(ns)

    def argv(self, side: str, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.robot if side == "robot" else self.ground, *argv]


@dataclass
class TwoHostRun:
    """One mission across the two hosts, and what each side's recording holds."""

    delay_s: float
    blackout_s: float
    success: bool
    final_state_ok: bool
    wall_s: float
    mission_s: float
    sent: int
    recorded: int
    #: Messages of the robot's recording; of them, those the ground's does not hold.
    robot_recorded: int
    ground_missing: int
    ground_recorded: int
    report: dict[str, object]
    detail: str = ""


def mission(disks: int, seed: int, delay_s: float, out: Path, *, blackout_s: float = 0.0,
            blackout_after: int = 3, log: IO[str] | None = sys.stderr) -> TwoHostRun:
    """One Hanoi mission from the ground station, the robot behind ``delay_s`` one way
    (and, with ``blackout_s``, a link down that long once the run printed decision
    ``blackout_after``)."""
    out = out.resolve()
    if out.exists() and any(out.iterdir()) and not (out / "twohost.json").exists():
        raise ValueError(f"{out} holds files that are not an earlier `eaog twohost` run's: "
                         "give an empty or new folder")
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    python = sys.executable
    cli = [python, "-m", "eaog.deploy.cli"]
    # Each side's access and state folders are per endpoint: a port of its own keeps them
    # apart from any other stack's on this machine.
    port = random.randrange(20000, 60000, 2)
    robot_ep, ground_ep = f"tcp/127.0.0.1:{port}", f"tcp/127.0.0.1:{port + 1}"
    access = out / "robot-access"
    report_path = out / "report.json"
    children: list[Child] = []
    start: float | None = None
    with Namespaces() as ns:
        try:
            robot = Child("robot-side", ns.argv("robot", [
                *cli, "up", "--listen", robot_ep, "--listen", f"tcp/{ns.robot_ip}:{port}",
                "--access", str(access), "--slow-link", ns.robot_link,
                "--set", f"disks={disks}", "--set", f"seed={seed}",
                "--set", f"record={out / 'robot.mcap'}"]), log)
            children.append(robot)
            robot.wait_for(r"\[supervisor\] stack up", _UP_S)
            proxy = Child("link", ns.argv("ground", [
                python, "-m", "eaog.deploy.delay_proxy", "--listen",
                f"127.0.0.1:{_LINK_PORT}", "--target", f"{ns.robot_ip}:{port}", "--delay",
                f"{delay_s:g}", "--blackout", f"{blackout_s:g}"]), log)
            children.append(proxy)
            proxy.wait_for(r"delay proxy ready", _UP_S)
            ground = Child("ground-side", ns.argv("ground", [
                *cli, "up", "--profile", str(GROUND_PROFILE), "--listen", ground_ep,
                "--set", f"link=tcp/127.0.0.1:{_LINK_PORT}",
                "--set", f"link_credentials={access / 'identities' / 'operator'}",
                "--set", f"record={out / 'ground.mcap'}"]), log)
            children.append(ground)
            ground.wait_for(r"\[supervisor\] stack up", _UP_S)
            start = time.monotonic()
            run = Child("operator", ns.argv("ground", [
                *cli, "run", "hanoi", "--disks", str(disks), "--seed", str(seed),
                "--connect", ground_ep, "--json", str(report_path)]), log)
            children.append(run)
            decisions, dark = 0, blackout_s <= 0
            for line in run.until(None, _MISSION_S):
                decisions += bool(_STATUS.search(line))
                if not dark and decisions >= blackout_after:
                    proxy.process.send_signal(signal.SIGUSR1)
                    dark = True
                    if log is not None:
                        print(f"[twohost] the link is down for {blackout_s:g} s", file=log,
                              flush=True)
        except RuntimeError as exc:
            detail = str(exc)
        else:
            detail = ""
        finally:
            wall_s = 0.0 if start is None else time.monotonic() - start
            for child in reversed(children):
                child.stop()
    return _figures(out, report_path, delay_s, blackout_s, wall_s, detail)


def _identities(path: Path) -> dict[tuple[str, int | None, bytes], tuple[str, int]]:
    """Each message of the recording at ``path`` by its identity: its key and publisher's
    sequence number."""
    if not path.exists():
        return {}
    return {identity(m.key, m.publish_time_ns, m.payload): (m.key, m.sequence)
            for m in open_recording(path).messages()}


def _figures(out: Path, report_path: Path, delay_s: float, blackout_s: float,
             wall_s: float, detail: str) -> TwoHostRun:
    report: dict[str, object] = (json.loads(report_path.read_text(encoding="utf-8"))
                                 if report_path.exists() else {})
    messages = report.get("messages") or {}
    assert isinstance(messages, dict)
    robot, ground = _identities(out / "robot.mcap"), _identities(out / "ground.mcap")
    missing = sorted(robot[i] for i in robot.keys() - ground.keys())
    if missing:  # which: the key and each message's number in its publisher's sequence
        named = ", ".join(f"{key} #{n}" for key, n in missing[:_MISSING_NAMED])
        detail = "; ".join(filter(None, [detail, f"missing on the ground: {named}"
                                         + (" ..." if len(missing) > _MISSING_NAMED else "")]))
    mission_s = report.get("mission_s", 0.0)
    run = TwoHostRun(delay_s, blackout_s, bool(report.get("success")),
                     bool(report.get("final_state_ok")), wall_s,
                     float(mission_s) if isinstance(mission_s, (int, float)) else 0.0,
                     int(messages.get("sent", 0)), int(messages.get("recorded", 0)),
                     len(robot), len(missing), len(ground), report,
                     detail or ("" if report else "no report"))
    (out / "twohost.json").write_text(json.dumps(asdict(run), indent=2) + "\n",
                                      encoding="utf-8")
    return run


def summary(run: TwoHostRun) -> str:
    """What ``eaog twohost`` prints."""
    lines = [f"two hosts, the ground<->robot link {run.delay_s:g} s each way"
             + (f", down {run.blackout_s:g} s mid-mission" if run.blackout_s else "") + ": "
             + ("SUCCESS" if run.success and run.final_state_ok else "FAILED"),
             f"  mission {run.mission_s:.1f} s, the operator's run {run.wall_s:.1f} s",
             f"  messages: {run.sent} sent, {run.recorded} recorded on the robot",
             f"  the ground's recording: {run.ground_recorded} messages, "
             + ("everything the robot's holds" if not run.ground_missing
                else f"{run.ground_missing} of the robot's {run.robot_recorded} missing")]
    if run.detail:
        lines.append(f"  {run.detail}")
    return "\n".join(lines)

