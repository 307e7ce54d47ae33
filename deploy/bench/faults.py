"""``eaog bench faults`` and ``eaog bench delay``: missions on the stack (Hanoi, Habitat, any
shipped task) with one process killed or hung mid-mission, or with one service behind a
slow link, and what each costs against the same mission undisturbed.

Each mission is ``eaog run TASK`` in a process of its own, as a user runs it, on a stack
of its own (a free loopback port): the fault is done from outside, by signal, to the pid
the supervisor printed, once the run has printed its ``after``-th decision. Figures come
from the run's JSON report (success on ground truth, wall and mission time, ``sent`` and
``recorded``) and from its recording (answers that differ for one request id: a command
executed twice would answer twice differently; requests sent more than once).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Final, Literal

from eaog.deploy.bench import pictures, write_results
from eaog.deploy.children import Child
from eaog.deploy.profile import ROUTER
from eaog.protocol import keys
from eaog.services.recorder.recording import open_recording


def targets_of(task: str, params: Mapping[str, int]) -> tuple[str, ...]:
    """Every process of the shipped stack for ``task``, as the profile makes them: the
    router, then each service in start order (the recorder, the viewer, a planner per
    agent, a process per device...)."""
    from eaog.deploy.profile import DEFAULT_PROFILE, expanded, load_profile
    from eaog.graphs.task import format_params, load_task

    loaded = load_task(task, params)
    variables = {"task": task, "params": format_params(loaded.params)}
    if "disks" in loaded.params:
        variables["disks"] = str(loaded.params["disks"])
    profile = expanded(load_profile(DEFAULT_PROFILE), variables)
    return (ROUTER, *(s.name for s in profile.services))


def hung_by_default(task: str, params: Mapping[str, int]) -> str:
    """The service a SIGSTOP hangs by default: the planner of the task's first arm (the one
    that moves first)."""
    from eaog.graphs.task import load_task
    from eaog.protocol.messages import AgentKind

    loaded = load_task(task, params)
    agent = loaded.agents_of(AgentKind.ARM)[0]
    return keys.PLAN.owner_of(robot=loaded.robot_of(agent).id, agent=loaded.robot_agent(agent))
#: Longest one mission may take, whatever happens to it.
_MISSION_LIMIT_S: Final = 900.0
_STATUS = re.compile(r"\[graph +\d+\] ")
_STARTED = re.compile(r"\[supervisor\] started (\S+) \(pid (\d+)\)")
_RESTART = re.compile(r"restart \d+ of \d+")
#: The supervisor's word on each process it stopped at the end.
_ENDED = re.compile(r"\[supervisor\] (\S+) (?:stopped \((.*)\)|\(pid \d+\) still running)")
_CLEAN_END = "exited with code 0"
_READY_AGAIN = re.compile(r"\[supervisor\] (\S+) ready again")

Fault = Literal["none", "kill", "stop"]


@dataclass
class MissionFigures:
    """One mission under one fault (or delay), as the bench's files hold it."""

    fault: str
    target: str
    success: bool
    final_state_ok: bool
    wall_s: float
    mission_s: float
    restarts: int
    #: Request ids answered with two different payloads (an answer that changed: a
    #: command run twice), over the execute and action keys.
    differing_answers: int
    #: Copies of requests beyond the first per id (retries and restart resends).
    resent_requests: int
    sent: int
    recorded: int
    detail: str = ""
    delay_s: float = 0.0
    #: Messages missing from their publishers' sequences in the recording.
    gaps: int = 0
    #: The processes the faults were done to (a fault due after the mission ended is not).
    faults_done: list[str] = field(default_factory=list)
    depth: int = 0
    actions: int = 0
    expansions: int = 0
    #: Processes that did not exit 0 when the stack stopped, or were left running.
    unclean_ends: int = 0
    #: Per SIGSTOP done: seconds until the supervisor had the process ready again (found
    #: hung, killed, restarted); -1 when it was not back before the run ended.
    hangs_s: list[float] = field(default_factory=list)


#: The answers of requests that act on the world: one answered twice differently was run twice.
_COMMANDED: Final = (keys.EXECUTE.replies, keys.ACTION.replies)


def _recorded_figures(record: Path) -> tuple[int, int, int]:
    """(request ids answered differently twice, extra copies of requests, messages missing
    from their publishers' sequences)."""
    answers: dict[tuple[str, str], set[bytes]] = {}
    requests: dict[tuple[str, str], int] = {}
    try:
        recording = open_recording(record)
    except (OSError, ValueError):
        return 0, 0, 0
    for message in recording.messages():
        channel = keys.channel_of(message.key)
        if channel is None or channel.pattern is keys.Pattern.PUBSUB:
            continue
        try:
            request_id = json.loads(message.payload).get("request_id", "")
        except (ValueError, AttributeError):
            continue
        if channel.pattern is keys.Pattern.REQUEST:
            requests[(message.key, request_id)] = requests.get((message.key, request_id), 0) + 1
        elif channel in _COMMANDED:
            answers.setdefault((message.key, request_id), set()).add(message.payload)
    differing = sum(1 for payloads in answers.values() if len(payloads) > 1)
    gaps = sum(gap.missing for gap in recording.gaps())
    return differing, sum(n - 1 for n in requests.values()), gaps


@dataclass(frozen=True)
class FaultStep:
    """One fault done to a process of a running mission, from outside, by signal."""

    kind: Literal["kill", "stop"]
    target: str
    #: Done once the run printed this many decisions...
    after: int = 3
    #: ...and this many seconds passed since its first decision.
    at_s: float = 0.0
    #: ``stop``: SIGCONT after this long, if the supervisor has not killed it by then
    #: (0: never).
    hold_s: float = 0.0


class _Schedule:
    """The steps of one mission, each done on a thread of its own at its moment (a hung
    service can hold back the run's output, and one step's hold must not delay another)."""

    def __init__(self, steps: Sequence[FaultStep]) -> None:
        self._pids: dict[str, int] = {}
        self._cond = threading.Condition()
        self._decisions = 0
        self._first: float | None = None
        self._ended = False
        self.done: list[FaultStep] = []
        #: When each step of ``done`` was done (monotonic seconds).
        self.done_at: list[float] = []
        self._threads = [threading.Thread(target=self._do, args=(step,), daemon=True)
                         for step in steps]
        for thread in self._threads:
            thread.start()

    def started(self, process: str, pid: int) -> None:
        """``process`` started (again) as ``pid``: the one its next fault goes to."""
        with self._cond:
            self._pids[process] = pid
            self._cond.notify_all()

    def decided(self) -> None:
        with self._cond:
            self._decisions += 1
            if self._first is None:
                self._first = time.monotonic()
            self._cond.notify_all()

    def end(self) -> None:
        """No more steps: those not yet due are not done."""
        with self._cond:
            self._ended = True
            self._cond.notify_all()
        for thread in self._threads:
            thread.join(_MISSION_LIMIT_S)

    def _due(self, step: FaultStep) -> float | None:
        """Seconds until ``step`` is due (0: now); None while its decision has not come or
        its process has not started."""
        if self._first is None or self._decisions < step.after or step.target not in self._pids:
            return None
        return max(0.0, self._first + step.at_s - time.monotonic())

    def _do(self, step: FaultStep) -> None:
        with self._cond:
            while not self._ended and (left := self._due(step)) != 0.0:
                self._cond.wait(left)
            if self._ended:
                return
            pid = self._pids[step.target]
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL if step.kind == "kill" else signal.SIGSTOP)
                self.done.append(step)
                self.done_at.append(time.monotonic())
        if step.kind == "stop" and step.hold_s > 0:
            with self._cond:
                self._cond.wait_for(lambda: self._ended, step.hold_s)
            with contextlib.suppress(ProcessLookupError):  # killed and restarted by now
                os.kill(pid, signal.SIGCONT)


def mission(out: Path, name: str, task: str, params: Mapping[str, int], seed: int,
            steps: Sequence[FaultStep] = (), delay: tuple[str, float] | None = None,
            disturb: Path | None = None) -> MissionFigures:
    """Run one mission and do ``steps`` to it; ``delay``: one service behind a slow link;
    ``disturb``: a disturbance plan file."""
    out.mkdir(parents=True, exist_ok=True)
    report, record = out / f"{name}.json", out / f"{name}.mcap"
    for stale in (report, *out.glob(f"{name}.*mcap")):
        stale.unlink(missing_ok=True)
    argv = [sys.executable, "-m", "eaog.deploy.cli", "run", task,
            *(f"--param={k}={v}" for k, v in params.items()),
            "--seed", str(seed), "--json", str(report), "--record", str(record)]
    if delay is not None:
        argv += ["--delay", f"{delay[0]}={delay[1]:g}"]
    if disturb is not None:
        argv += ["--disturb", str(disturb)]
    log = (out / f"{name}.log").open("w", encoding="utf-8")
    run = Child(name, argv, log)
    schedule = _Schedule(steps)
    decisions = restarts = 0
    detail = ""
    unclean: list[str] = []
    back: list[tuple[float, str]] = []  # when each restarted process was ready again
    try:
        for line in run.until(None, _MISSION_LIMIT_S):
            if (started := _STARTED.search(line)) is not None:
                schedule.started(started.group(1), int(started.group(2)))
            restarts += bool(_RESTART.search(line))
            if (again := _READY_AGAIN.search(line)) is not None:
                back.append((time.monotonic(), again.group(1)))
            if (ended := _ENDED.search(line)) is not None and ended.group(2) != _CLEAN_END:
                unclean.append(f"{ended.group(1)} {ended.group(2) or 'still running'}")
            if _STATUS.search(line):
                decisions += 1
                schedule.decided()
    except RuntimeError as exc:  # not over within the limit
        detail = str(exc).splitlines()[0]
    finally:
        schedule.end()
    code = run.stop()
    log.close()
    left = _left_behind(run.process.pid)
    figures = json.loads(report.read_text(encoding="utf-8")) if report.exists() else {}
    messages = figures.get("messages") or {}
    differing, resent, gaps = _recorded_figures(record) if record.exists() else (0, 0, 0)
    if code != 0:
        last = "".join(run.seen[-3:]).strip()[-300:]
        detail = "; ".join(filter(None, [f"exit code {code}: {last}", detail]))
    if unclean or left:
        detail = "; ".join(filter(None, [
            f"unclean ends: {', '.join(unclean)}" if unclean else "",
            f"left running: {', '.join(left)}" if left else "", detail]))
    if len(schedule.done) < len(steps):
        detail = (f"{len(steps) - len(schedule.done)} of {len(steps)} faults not done (the "
                  f"mission ended first, after {decisions} decisions); {detail}")
    return MissionFigures(
        "+".join(s.kind for s in steps) or "none", "+".join(s.target for s in steps),
        bool(figures.get("success")), bool(figures.get("final_state_ok")),
        float(figures.get("wall_s", 0.0)), float(figures.get("mission_s", 0.0)), restarts,
        differing, resent, int(messages.get("sent", 0)), int(messages.get("recorded", 0)),
        detail.rstrip("; "), delay[1] if delay else 0.0, gaps=gaps,
        faults_done=[step.target for step in schedule.done], depth=int(figures.get("depth", 0)),
        actions=int(figures.get("actions_executed", 0)),
        expansions=len(figures.get("expansions") or ()),
        unclean_ends=len(unclean) + len(left),
        hangs_s=[next((t - at for t, who in back if who == step.target and t > at), -1.0)
                 for step, at in zip(schedule.done, schedule.done_at, strict=True)
                 if step.kind == "stop"])


def _left_behind(session: int) -> list[str]:
    """The processes still alive in the run's session (it was started in one of its own):
    what a stop that left something behind would show; pid and command."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat.rpartition(")")[2].split()
        if len(fields) > 3 and int(fields[3]) == session and fields[0] != "Z":
            found.append(f"{entry.name} {cmdline.strip()[:80]}")
    return found


def faults(task: str, params: Mapping[str, int], seed: int, targets: list[str] | None,
           hung: str | None, after: int, out: Path) -> int:
    """One undisturbed mission, one with each target SIGKILLed (default: every process of
    the task's stack), one with ``hung`` SIGSTOPped; ``faults.{json,md,png}`` in ``out``.
    Exit code 0 when every mission succeeded with nothing executed twice and nothing
    lost."""
    chosen = list(targets_of(task, params)) if targets is None else targets
    plan: list[tuple[Fault, str]] = [("none", ""), *(("kill", t) for t in chosen)]
    if hung:
        plan.append(("stop", hung))
    rows: list[MissionFigures] = []
    for fault, target in plan:
        name = f"faults-{fault}-{target or 'none'}"
        steps = [] if fault == "none" else [FaultStep(fault, target, after)]
        rows.append(mission(out / "faults", name, task, params, seed, steps))
        print(_fault_line(rows[-1], rows[0]), flush=True)
        _write_faults(rows, task, params, seed, after, out)
    return 0 if all(_clean(r) for r in rows) else 1


def _clean(row: MissionFigures) -> bool:
    return (row.success and row.final_state_ok and row.differing_answers == 0
            and row.sent == row.recorded and row.gaps == 0 and row.unclean_ends == 0)


def _fault_line(row: MissionFigures, base: MissionFigures) -> str:
    what = "no fault" if row.fault == "none" else f"{row.fault} {row.target}"
    return (f"{what}: {'success' if row.success else 'FAILED'}, mission {row.mission_s:.1f} s "
            f"({row.mission_s - base.mission_s:+.1f} s), {row.restarts} restart(s), "
            f"{row.differing_answers} differing answers, sent {row.sent} recorded "
            f"{row.recorded}" + (f"; {row.detail}" if row.detail else ""))


def _write_faults(rows: list[MissionFigures], task: str, params: Mapping[str, int],
                  seed: int, after: int, out: Path) -> None:
    base = rows[0]
    given = " ".join(f"--param {k}={v}" for k, v in params.items())
    what = f"{task} {', '.join(f'{k}={v}' for k, v in params.items())}".strip()
    preamble = (
        f"`eaog bench faults --task {task} {given} --seed {seed} --after {after}`: {what} "
        "on the service stack (one process per service, a stack per mission), one mission "
        f"undisturbed, then one per fault done once the run printed decision {after}: "
        "SIGKILL of the process (the supervisor restarts it), or SIGSTOP (frozen: the "
        "supervisor reads the stopped state in /proc after a second, and kills and "
        "restarts it). *Extra* is the mission time beyond the undisturbed one, from the same "
        "run of the bench. *Differing answers*: request ids of the execute and action keys "
        "answered twice with different payloads (a command run twice); *resent*: copies of "
        "requests beyond the first (retries and resends to a restarted callee).")
    table = ["| fault | process | mission | final state | mission [s] | extra [s] | restarts "
             "| differing answers | resent | sent | recorded | lost |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        table.append(
            f"| {r.fault} | {r.target or '-'} | {'success' if r.success else 'FAILED'} | "
            f"{'right' if r.final_state_ok else 'WRONG'} | {r.mission_s:.1f} | "
            f"{r.mission_s - base.mission_s:+.1f} | {r.restarts} | {r.differing_answers} | "
            f"{r.resent_requests} | {r.sent} | {r.recorded} | {r.sent - r.recorded} |")
    notes = [r for r in rows if r.detail]
    table += [""] + [f"- {r.fault} {r.target}: {r.detail}" for r in notes] if notes else []
    write_results(out, "faults", [asdict(r) for r in rows], preamble, table)
    _plot_faults(out / "faults.png", rows, what, seed)


def _plot_faults(path: Path, rows: list[MissionFigures], what: str, seed: int) -> None:
    """Mission time per fault beside the undisturbed one; a failed or wrong mission in
    red, each bar labelled with its restarts."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(8.5, 4.2))
    labels = ["none" if r.fault == "none" else f"{r.fault}\n{r.target}" for r in rows]
    colours = ["tab:grey" if r.fault == "none" else "tab:blue" if _clean(r) else "tab:red"
               for r in rows]
    bars = axes.bar(range(len(rows)), [r.mission_s for r in rows], color=colours)
    for bar, r in zip(bars, rows, strict=True):
        axes.annotate(f"{r.restarts} restart{'s' if r.restarts != 1 else ''}",
                      (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                      ha="center", va="bottom", fontsize="x-small")
    axes.axhline(rows[0].mission_s, color="tab:grey", linestyle="--", linewidth=0.8)
    axes.set_xticks(range(len(rows)), labels, fontsize="x-small", rotation=30, ha="right")
    axes.set_ylabel("mission [s]")
    axes.set_title(f"{what} seed {seed} on the stack, one fault per mission "
                   "(red: failed, wrong or lost messages)")
    axes.grid(axis="y", alpha=0.3)
    pictures.save(plt, figure, path)


def delays(link: str, delays_s: list[float], disks: int, seed: int, out: Path) -> int:
    """The mission with ``link`` behind the delay proxy at each one-way delay;
    ``delay.{json,md,png}`` in ``out``."""
    rows: list[MissionFigures] = []
    for delay in delays_s:
        name = f"delay-{link}-{delay:g}"
        rows.append(mission(out / "delay", name, "hanoi", {"disks": disks}, seed,
                            delay=(link, delay) if delay > 0 else None))
        rows[-1].target = link
        base = rows[0]
        ratio = rows[-1].mission_s / base.mission_s if base.mission_s else 0.0
        print(f"{link} {delay:g} s one way: {'success' if rows[-1].success else 'FAILED'}, "
              f"mission {rows[-1].mission_s:.1f} s ({ratio:.2f}x)", flush=True)
        _write_delays(rows, link, disks, seed, out)
    return 0 if all(_clean(r) for r in rows) else 1


def _write_delays(rows: list[MissionFigures], link: str, disks: int, seed: int,
                  out: Path) -> None:
    base = rows[0]
    delays_text = " ".join(f"{r.delay_s:g}" for r in rows)
    preamble = (
        f"`eaog bench delay --link {link} --delays {delays_text} --disks {disks} --seed "
        f"{seed}`: Hanoi N={disks} on the service stack with `{link}` reaching the router "
        "through the loopback delay proxy (`eaog run --delay`), the given one-way delay in "
        "each direction; ratios to the first row, from the same run of the bench.")
    table = ["| one-way delay [s] | mission | mission [s] | ratio | resent | differing "
             "answers | sent | recorded |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ratio = r.mission_s / base.mission_s if base.mission_s else 0.0
        table.append(f"| {r.delay_s:g} | {'success' if r.success else 'FAILED'} | "
                     f"{r.mission_s:.1f} | {ratio:.2f} | {r.resent_requests} | "
                     f"{r.differing_answers} | {r.sent} | {r.recorded} |")
    write_results(out, "delay", [asdict(r) for r in rows], preamble, table)
    _plot_delays(out / "delay.png", [(r.delay_s, r.mission_s, _clean(r)) for r in rows],
                 f"Hanoi N={disks} seed {seed}, {link} behind the delay proxy (stack)")


def _plot_delays(path: Path, points: list[tuple[float, float, bool]], title: str) -> None:
    """Mission time against the one-way delay, with the ratio to the first row; a mission
    that failed (or lost messages) as a red cross."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(7.5, 4.2))
    axes.plot([d for d, _, _ in points], [m for _, m, _ in points], "o-", color="tab:blue")
    failed = [(d, m) for d, m, ok in points if not ok]
    if failed:
        axes.plot(*zip(*failed, strict=True), "x", color="tab:red", markersize=12,
                  label="failed")
        axes.legend(fontsize="small")
    base = points[0][1]
    for delay, mission_s, _ in points:
        if base:
            axes.annotate(f"{mission_s / base:.2f}x", (delay, mission_s),
                          textcoords="offset points", xytext=(0, 6), ha="center",
                          fontsize="x-small")
    axes.set_xlabel("one-way delay [s] (each direction)")
    axes.set_ylabel("mission [s]")
    axes.set_title(title)
    axes.set_ylim(bottom=0)
    axes.grid(alpha=0.3)
    pictures.save(plt, figure, path)


def two_host_delays(delays_s: list[float], disks: int, seed: int, blackout_s: float,
                    out: Path) -> int:
    """``bench delay --profile two-host``: the mission from the ground station per one-way
    delay of the ground<->robot link; ``delay-two-host.{json,md,png}`` in ``out``."""
    from eaog.deploy import twohost

    why = twohost.unavailable()
    if why is not None:
        print(f"eaog bench delay --profile two-host: {why}", file=sys.stderr)
        return 1
    rows: list[dict[str, object]] = []
    runs = []
    for delay in delays_s:
        run = twohost.mission(disks, seed, delay, out / "two-host" / f"{delay:g}",
                              blackout_s=blackout_s, log=None)
        runs.append(run)
        print(twohost.summary(run), flush=True)
        rows.append({k: v for k, v in asdict(run).items() if k != "report"})
        base = runs[0]
        table = ["| one-way delay [s] | blackout [s] | mission | mission [s] | ratio | "
                 "operator's run [s] | sent | recorded | ground recording | missing on the "
                 "ground |", "|---|---|---|---|---|---|---|---|---|---|"]
        for r in runs:
            ratio = r.mission_s / base.mission_s if base.mission_s else 0.0
            table.append(f"| {r.delay_s:g} | {r.blackout_s:g} | "
                         f"{'success' if r.success and r.final_state_ok else 'FAILED'} | "
                         f"{r.mission_s:.1f} | {ratio:.2f} | {r.wall_s:.1f} | {r.sent} | "
                         f"{r.recorded} | {r.ground_recorded} | {r.ground_missing} |")
        delays_text = " ".join(f"{d:g}" for d in delays_s)
        preamble = (
            f"`eaog bench delay --profile two-host --delays {delays_text} --disks {disks} "
            f"--seed {seed}" + (f" --blackout {blackout_s:g}" if blackout_s else "") + "`: "
            f"Hanoi N={disks} run from a ground station (`eaog twohost`): the robot's stack "
            "and the ground's (router, recorder, the operator's run) each in a network "
            "namespace of its own, only the link between them delayed. *Mission* is the "
            "mission request's time as the planner reports it; the operator's run adds its "
            "checks and accounting over the link; ratios to the first row of the same run. "
            "*Missing on the ground*: messages of the robot's recording the ground's lacks.")
        write_results(out, "delay-two-host", rows, preamble, table)
        _plot_delays(out / "delay-two-host.png",
                     [(r.delay_s, r.mission_s, r.success and r.final_state_ok
                       and not r.ground_missing and r.sent == r.recorded) for r in runs],
                     f"Hanoi N={disks} seed {seed} from a ground station, the link delayed"
                     + (f", down {blackout_s:g} s mid-mission" if blackout_s else ""))
    return 0 if all(r.success and r.final_state_ok and not r.ground_missing
                    and r.sent == r.recorded for r in runs) else 1
