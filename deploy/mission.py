"""A Hanoi mission, as the run's client sees it: on a stack it brings up, on a running stack,
or on the same services composed in this process.

``run_hanoi`` brings up the profile's stack with the supervisor for the duration of the run
(recorder first, so every message is recorded), or connects to a running one, or composes
the profile's services in this process over an in-process network (``in_process``). Then,
the same way every time, it sends the Task Planner one ``MissionRequest`` and builds the
report from the messages it sees (``deploy.metrics``), plus the stack's own account: each
service's process id and messages sent, against what the recorder holds.

The run's client is one more node; what it sends (the mission request, ground-truth queries
for the perception figures, the stats requests) is counted and recorded like the rest.
"""

from __future__ import annotations

import io
import itertools
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Final, TextIO

import msgspec

from eaog.deploy.compose import Composition
from eaog.deploy.metrics import MissionMetrics
from eaog.deploy.profile import DEFAULT_PROFILE, ProfileSpec, load_profile
from eaog.deploy.report import (
    HanoiRun,
    MessageAccount,
    ServiceProcess,
    hanoi_run,
    progress_line,
)
from eaog.deploy.supervisor import ServiceGaveUp, StackFailed, Supervisor
from eaog.protocol import keys
from eaog.protocol.keys import CallPolicy
from eaog.protocol.messages import (
    Detections,
    GroundTruth,
    KbQuery,
    MissionRequest,
    MissionResult,
    Outcome,
    PlannerStatus,
    StatsRequest,
    TruthRequest,
)
from eaog.services.pr2.model import ARM_AGENTS
from eaog.services.transport import DeadlineExceeded, Node, ServicesMissing, TransportConfig

#: The recorder's liveliness name; it is accounted apart from the other services.
RECORDER: Final = "recorder"
#: How long the run waits for a running stack's services, and for a router to answer.
_PROBE_S: Final = 1.0
_SERVICES_S: Final = 180.0
#: How long the recorder may take to receive the mission's last messages.
_FENCE_WAIT_S: Final = 10.0


class StackError(RuntimeError):
    """The stack is not there, not complete, or not at the start of this mission."""


def default_recording(disks: int, seed: int) -> Path:
    return Path("recordings") / f"hanoi{disks}-s{seed}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"


def run_hanoi(disks: int, seed: int | None = None, *, in_process: bool = False,
              connect: str | None = None, profile: Path | ProfileSpec = DEFAULT_PROFILE,
              record: Path | None = None, progress: TextIO | None = sys.stderr,
              gui: bool = False, transport: TransportConfig | None = None) -> HanoiRun:
    """Run one mission and report it. Three ways to have the stack:

    - ``connect``: the running stack whose router is there (``profile``'s services, by
      their liveliness tokens). ``seed`` (IK restarts and
      planners, the TMP Interface's, fixed when the stack starts) is whatever it runs with
      unless ``seed`` says otherwise (then a mismatch is a StackError).
    - ``in_process``: ``profile``'s services composed in this process (no router, no zenoh);
      recorded only to ``record`` if given; ``gui`` shows the robot.
    - otherwise: ``profile``'s stack brought up for the run (recorder included, to
      ``record`` or a new file under ``recordings/``) and taken down after.

    Raises StackError / StackFailed when no usable stack is there."""
    start = time.perf_counter()
    spec = profile if isinstance(profile, ProfileSpec) else load_profile(profile)
    tokens = tuple(s.token for s in spec.services)
    if connect is not None:
        return _on(connect, tokens, disks, seed, progress, start, transport)
    seed = 0 if seed is None else seed
    variables = {"disks": str(disks), "seed": str(seed)}
    if in_process:
        record = _new_recording(record)
        if record is not None:
            variables["record"] = str(record)
        with Composition(spec, variables, leave_out=() if record else (RECORDER,),
                         extra_args={"robot": ["--gui"]} if gui else None) as stack:
            return _on(stack.endpoint, stack.tokens, disks, seed, progress, start, transport,
                       mode="in-process")
    endpoint = spec.router.endpoint
    if _router_answers(endpoint):
        raise StackError(f"a router already answers at {endpoint}: to run on that stack "
                         f"say --connect {endpoint}, or stop it first")
    record = _new_recording(record or default_recording(disks, seed))
    assert record is not None
    supervisor = Supervisor(spec, output=progress if progress is not None else io.StringIO(),
                            variables={**variables, "record": str(record)})
    supervisor.start()
    watching = _Watch(supervisor)
    try:
        return _on(endpoint, tokens, disks, seed, progress, start, transport,
                   watching=watching)
    finally:
        watching.end()
        supervisor.stop()


def _new_recording(record: Path | None) -> Path | None:
    if record is None:
        return None
    if record.exists():
        raise StackError(f"{record} exists; a recording is never overwritten")
    record.parent.mkdir(parents=True, exist_ok=True)
    return record


def _on(endpoint: str, services: Sequence[str], disks: int, seed: int | None,
        progress: TextIO | None, start: float, transport: TransportConfig | None, *,
        mode: str = "stack", watching: _Watch | None = None) -> HanoiRun:
    """The mission on the stack at ``endpoint`` whose services are ``services`` (their
    liveliness names)."""
    config = msgspec.structs.replace(transport or TransportConfig(), connect=(endpoint,))
    with Node(config, name="eaog-run") as node:
        return _mission(node, services, disks, seed, progress, start, mode, watching)


class _Watch:
    """The supervisor keeps restarting crashed services while the mission runs."""

    def __init__(self, supervisor: Supervisor) -> None:
        self.supervisor = supervisor
        self.done = threading.Event()
        self.gave_up: str | None = None
        self._thread = threading.Thread(target=self._run, name="eaog-run:watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self.done.is_set():
            try:
                self.supervisor.watch(until=self.done.is_set)
            except ServiceGaveUp as exc:
                self.gave_up = str(exc)

    def end(self) -> None:
        self.done.set()
        self._thread.join(timeout=5.0)


def _router_answers(endpoint: str) -> bool:
    """Whether a Zenoh router accepts a session at ``endpoint`` within a second. A refused
    TCP connection answers at once (no waiting out zenoh's connect timeout)."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto == "tcp" and port.isdigit():
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=_PROBE_S):
                pass
        except OSError:
            return False
    probe = TransportConfig(connect=(endpoint,), connect_timeout_ms=int(_PROBE_S * 1000))
    try:
        with Node(probe, name="eaog-run:probe"):
            return True
    except ConnectionError:
        return False


def _mission(node: Node, services: Sequence[str], disks: int, seed: int | None,
             progress: TextIO | None, start: float, mode: str,
             watching: _Watch | None) -> HanoiRun:
    try:
        node.wait_for(services, _SERVICES_S)
    except ServicesMissing as exc:
        raise StackError(f"the stack is incomplete: {exc}") from exc
    ids = f"eaog-run-{uuid.uuid4().hex[:8]}"
    _check_start(node, disks, ids)
    seed = _check_seed(node, seed, ids)
    metrics = MissionMetrics()
    truth_calls = _subscribe(node, metrics, progress, ids)
    request = MissionRequest(request_id=f"{ids}/mission", task="hanoi",
                             parameters={"disks": disks}, mission=f"hanoi{disks}-s{seed}-{ids}")
    metrics.add(request)
    try:
        result = node.call(keys.MISSION, request)
    except DeadlineExceeded as exc:
        result = MissionResult(request.request_id, Outcome.FAILED, detail=str(exc))
    metrics.add(result)
    final = node.call(keys.TRUTH, TruthRequest(f"{ids}/final"))
    metrics.add(final)
    truth_calls.drain(_FENCE_WAIT_S)
    account, processes, recording = _account(node, services, ids)
    return _report(metrics, result, final, disks, seed, time.perf_counter() - start, account,
                   processes, recording, watching.gave_up if watching else None, mode)


def _check_start(node: Node, disks: int, ids: str) -> None:
    """The stack's world must be this mission's start: N disks, all on rod A."""
    snapshot = node.call(keys.KB_QUERY, KbQuery(f"{ids}/start"))
    have = sorted(o.object_id for o in snapshot.objects if o.category == "disk")
    if len(have) != disks:
        raise StackError(f"the stack's world has {len(have)} disks, not {disks}: bring up a "
                         f"stack with --set disks={disks}")
    on_a = {f.args[0] for f in snapshot.facts if f.predicate == "on" and f.args[1:] == ["rodA"]}
    if on_a != set(have):
        raise StackError("the stack's world is not at the start of a Hanoi mission (a mission "
                         "already ran on it): restart the stack")


def _check_seed(node: Node, wanted: int | None, ids: str) -> int:
    """The seed the stack's TMP Interface runs with (it says so in its stats)."""
    stats = node.call(keys.STATS, StatsRequest(f"{ids}/seed"), service="tmp_interface")
    seed = stats.parameters.get("seed")
    if seed is None:
        raise StackError(f"the stack's tmp_interface does not say its seed ({stats})")
    if wanted is not None and wanted != seed:
        raise StackError(f"the stack's TMP Interface runs with seed {seed}, not {wanted}: "
                         f"bring up a stack with --set seed={wanted}, or leave --seed out")
    return seed


class _TruthCalls:
    """Asks the simulator where objects really were at each detection frame, off the
    subscriber thread's back (bounded), and knows when all asked have been answered."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._pending = 0

    def begin(self) -> None:
        with self._cond:
            self._pending += 1

    def end(self) -> None:
        with self._cond:
            self._pending -= 1
            self._cond.notify_all()

    def drain(self, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self._pending == 0, timeout=timeout_s)


def _subscribe(node: Node, metrics: MissionMetrics, progress: TextIO | None,
               ids: str) -> _TruthCalls:
    truth = _TruthCalls()
    frames = itertools.count(1)

    def on_frame(detections: Detections) -> None:
        metrics.add(detections)
        truth.begin()
        try:
            metrics.add(node.call(
                keys.TRUTH, TruthRequest(f"{ids}/frame{next(frames)}", detections.stamp)))
        except DeadlineExceeded:
            pass  # the frame stays unmatched and is counted as such
        finally:
            truth.end()

    node.subscribe(keys.KB_DETECT.requests, on_frame)
    node.subscribe(keys.KB_DETECT.replies, metrics.add)
    node.subscribe(keys.ACTION.requests, metrics.add)
    node.subscribe(keys.ACTION.replies, metrics.add)
    for agent in ARM_AGENTS:
        node.subscribe(keys.PLAN.replies, metrics.add, agent=agent)
    if progress is not None:
        node.subscribe(keys.PLANNER_STATUS, _status_printer(progress))
    return truth


def _status_printer(stream: TextIO) -> Callable[[PlannerStatus], None]:
    def say(status: PlannerStatus) -> None:
        print(progress_line(status.graph_index, status.hyperarc or "", status.outcome,
                            status.reason, status.detail, status.motion_planning_s,
                            status.attempts), file=stream, flush=True)
    return say


def _account(node: Node, names: Sequence[str], ids: str
             ) -> tuple[MessageAccount | None, list[ServiceProcess], str | None]:
    """Every service's count of what it sent (its reply included), then the recorder's count
    once it holds at least that many besides its own replies: ``sent == recorded`` unless a
    message was lost, or a process restarted (its earlier count died with it), or the
    recorder started after the others (a stack not brought up by this run). No account
    without a recorder (an in-process run that records nothing)."""
    by_service: dict[str, int] = {}
    services: list[ServiceProcess] = []
    for name in names:
        if name == RECORDER:
            continue
        try:
            stats = node.call(keys.STATS, StatsRequest(f"{ids}/stats-{name}"), service=name)
        except DeadlineExceeded:
            continue  # gone: not in the list, its messages not in ``sent``
        by_service[name] = stats.sent
        services.append(ServiceProcess(name, stats.pid, stats.sent))
    if RECORDER not in names:
        return None, services, None
    by_service["eaog-run"] = sum(node.counters().sent.values()) + 1  # + the fence request
    fence = StatsRequest(f"{ids}/stats-recorder", expect_recorded=sum(by_service.values()),
                         wait_s=_FENCE_WAIT_S)
    try:
        recorder = node.call(keys.STATS, fence, service="recorder",
                             policy=CallPolicy(deadline_s=2 * _FENCE_WAIT_S, retries=0))
    except DeadlineExceeded:
        return MessageAccount(sent=sum(by_service.values()), recorded=0,
                              by_service=by_service), services, None
    by_service["recorder"] = recorder.sent
    services.insert(0, ServiceProcess("recorder", recorder.pid, recorder.sent))
    account = MessageAccount(sent=sum(by_service.values()), recorded=recorder.recorded or 0,
                             by_service=by_service)
    return account, services, recorder.detail or None


def _report(metrics: MissionMetrics, result: MissionResult, final: GroundTruth, disks: int,
            seed: int, wall_s: float, account: MessageAccount | None,
            services: list[ServiceProcess], recording: str | None, gave_up: str | None,
            mode: str) -> HanoiRun:
    report = result.report
    message = result.detail if report is None else report.message
    if gave_up:
        message = f"{message}; {gave_up}" if message else gave_up
    return hanoi_run(report, disks, seed, wall_s, final.stacks, metrics.agents(),
                     metrics.handovers(), metrics.perception(), message, mode=mode,
                     messages=account, services=services, recording=recording)


__all__ = ["StackError", "StackFailed", "default_recording", "run_hanoi"]
