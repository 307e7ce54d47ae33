"""A Hanoi mission on the distributed stack: every part its own process, talking over Zenoh.

``run_hanoi_on_stack`` connects to a running stack, or brings one up with the supervisor for
the duration of the run (recorder first, so every message is recorded), sends the Task
Planner one ``MissionRequest``, and builds the same report as ``--in-process`` from the
messages it sees (``deploy.metrics``), plus the stack's own account: each service's process
id and messages sent, against what the recorder holds.

The run's client is one more Zenoh node; what it sends (the mission request, ground-truth
queries for the perception figures, the stats requests) is counted and recorded like the rest.
"""

from __future__ import annotations

import io
import itertools
import re
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Final, TextIO

import msgspec

from eaog.deploy.metrics import MissionMetrics
from eaog.deploy.mission import (
    HanoiRun,
    MessageAccount,
    ServiceProcess,
    hanoi_run,
    progress_line,
)
from eaog.deploy.supervisor import (
    DEFAULT_PROFILE,
    ProfileSpec,
    ServiceGaveUp,
    StackFailed,
    Supervisor,
    load_profile,
)
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    Detections,
    GroundTruth,
    KbDetectResult,
    KbQuery,
    KbSnapshot,
    MissionRequest,
    MissionResult,
    NodeStats,
    Outcome,
    PlannerStatus,
    PlanResult,
    StatsRequest,
    TruthRequest,
)
from eaog.services.pr2.model import ARM_AGENTS
from eaog.services.transport import DeadlineExceeded, Node, ServicesMissing, TransportConfig

#: The stack's services by liveliness name; the recorder is accounted separately.
STACK_SERVICES: Final = ("recorder", "knowledge_base", "robot", "motion_planner_right_arm",
                         "motion_planner_left_arm", "perception", "tmp_interface",
                         "task_planner")
#: How long the run waits for a running stack's services, and for a router to answer.
_PROBE_S: Final = 1.0
_SERVICES_S: Final = 180.0
#: How long the recorder may take to receive the mission's last messages.
_FENCE_WAIT_S: Final = 10.0


class StackError(RuntimeError):
    """The stack is not there, not complete, or not at the start of this mission."""


def default_recording(disks: int, seed: int) -> Path:
    return Path("recordings") / f"hanoi{disks}-s{seed}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"


def run_hanoi_on_stack(disks: int, seed: int | None = None, *, connect: str | None = None,
                       profile: Path | ProfileSpec = DEFAULT_PROFILE,
                       record: Path | None = None,
                       progress: TextIO | None = sys.stderr,
                       transport: TransportConfig | None = None) -> HanoiRun:
    """Run one mission on the stack at ``connect``, or on one brought up from ``profile``
    (its router's endpoint) and taken down after. ``seed`` (IK restarts and planners) is
    the TMP Interface's, fixed when the stack starts: 0 by default for a stack brought up
    here; on a running stack, whatever it runs with unless ``seed`` says otherwise (then a
    mismatch is a StackError). Raises StackError / StackFailed when no usable stack is
    there."""
    start = time.perf_counter()
    supervisor: Supervisor | None = None
    if connect is None:
        spec = profile if isinstance(profile, ProfileSpec) else load_profile(profile)
        endpoint = spec.router.endpoint
        if _router_answers(endpoint):
            raise StackError(f"a router already answers at {endpoint}: to run on that stack "
                             f"say --connect {endpoint}, or stop it first")
        seed = 0 if seed is None else seed
        record = record or default_recording(disks, seed)
        if record.exists():
            raise StackError(f"{record} exists; a recording is never overwritten")
        record.parent.mkdir(parents=True, exist_ok=True)
        supervisor = Supervisor(spec, output=progress if progress is not None else io.StringIO(),
                                variables={"disks": str(disks), "seed": str(seed),
                                           "record": str(record)})
        supervisor.start()
    else:
        endpoint = connect
    base = transport or TransportConfig()
    config = msgspec.structs.replace(base, connect=(endpoint,))
    watching = _Watch(supervisor)
    try:
        with Node(config, name="eaog-run") as node:
            return _mission(node, disks, seed, progress, start, watching)
    finally:
        watching.end()
        if supervisor is not None:
            supervisor.stop()


class _Watch:
    """The supervisor keeps restarting crashed services while the mission runs."""

    def __init__(self, supervisor: Supervisor | None) -> None:
        self.supervisor = supervisor
        self.done = threading.Event()
        self.gave_up: str | None = None
        self._thread: threading.Thread | None = None
        if supervisor is not None:
            self._thread = threading.Thread(target=self._run, name="eaog-run:watch",
                                            daemon=True)
            self._thread.start()

    def _run(self) -> None:
        assert self.supervisor is not None
        while not self.done.is_set():
            try:
                self.supervisor.watch(until=self.done.is_set)
            except ServiceGaveUp as exc:
                self.gave_up = str(exc)

    def end(self) -> None:
        self.done.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def pids(self) -> dict[str, int]:
        return self.supervisor.pids() if self.supervisor is not None else {}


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


def _mission(node: Node, disks: int, seed: int | None, progress: TextIO | None,
             start: float, watching: _Watch) -> HanoiRun:
    try:
        node.wait_for(STACK_SERVICES, _SERVICES_S)
    except ServicesMissing as exc:
        raise StackError(f"the stack is incomplete: {exc}") from exc
    ids = f"eaog-run-{uuid.uuid4().hex[:8]}"
    _check_start(node, disks, ids)
    seed = _check_seed(node, seed, ids)
    metrics = MissionMetrics()
    truth_calls = _subscribe(node, metrics, progress, ids)
    request = MissionRequest(request_id=f"{ids}/mission", task="hanoi",
                             parameters={"disks": disks}, mission=f"hanoi{disks}-s{seed}-{ids}")
    metrics.add("mission_req", request)
    try:
        result = node.ask("mission_req", request, MissionResult)
    except DeadlineExceeded as exc:
        result = MissionResult(request.request_id, Outcome.FAILED, detail=str(exc))
    metrics.add("mission_rep", result)
    final = node.ask("truth_req", TruthRequest(f"{ids}/final"), GroundTruth)
    metrics.add("truth_rep", final)
    truth_calls.drain(_FENCE_WAIT_S)
    account, services, recording = _account(node, ids)
    return _report(metrics, result, final, disks, seed, time.perf_counter() - start, account,
                   services, recording, watching.gave_up)


def _check_start(node: Node, disks: int, ids: str) -> None:
    """The stack's world must be this mission's start: N disks, all on rod A."""
    snapshot = node.ask("kb_query_req", KbQuery(f"{ids}/start"), KbSnapshot)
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
    stats = node.ask("stats_req", StatsRequest(f"{ids}/seed"), NodeStats, service="tmp_interface")
    found = re.search(r"\bseed=(-?\d+)", stats.detail)
    if found is None:
        raise StackError(f"the stack's tmp_interface does not say its seed ({stats.detail!r})")
    seed = int(found.group(1))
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
        metrics.add("kb_detect_req", detections)
        truth.begin()
        try:
            metrics.add("truth_rep", node.ask(
                "truth_req", TruthRequest(f"{ids}/frame{next(frames)}", detections.stamp),
                GroundTruth))
        except DeadlineExceeded:
            pass  # the frame stays unmatched and is counted as such
        finally:
            truth.end()

    def keep(name: str) -> Callable[[msgspec.Struct], None]:
        return lambda message: metrics.add(name, message)

    node.subscribe("kb_detect_req", Detections, on_frame)
    node.subscribe("kb_detect_rep", KbDetectResult, keep("kb_detect_rep"))
    node.subscribe("action_req", ActionRequest, keep("action_req"))
    node.subscribe("action_rep", ActionResult, keep("action_rep"))
    for agent in ARM_AGENTS:
        node.subscribe("plan_rep", PlanResult, keep("plan_rep"), agent=agent)
    if progress is not None:
        node.subscribe("planner_status", PlannerStatus, _status_printer(progress))
    return truth


def _status_printer(stream: TextIO) -> Callable[[PlannerStatus], None]:
    def say(status: PlannerStatus) -> None:
        print(progress_line(status.graph_index, status.hyperarc or "", status.outcome,
                            status.reason, status.detail, status.motion_planning_s,
                            status.attempts), file=stream, flush=True)
    return say


def _account(node: Node, ids: str) -> tuple[MessageAccount, list[ServiceProcess], str | None]:
    """Every service's count of what it sent (its reply included), then the recorder's count
    once it holds at least that many besides its own replies: ``sent == recorded`` unless a
    message was lost, or a process restarted (its earlier count died with it), or the
    recorder started after the others (a stack not brought up by this run)."""
    by_service: dict[str, int] = {}
    services: list[ServiceProcess] = []
    for name in STACK_SERVICES:
        if name == "recorder":
            continue
        try:
            stats = node.ask("stats_req", StatsRequest(f"{ids}/stats-{name}"), NodeStats,
                             service=name)
        except DeadlineExceeded:
            continue  # gone: not in the list, its messages not in ``sent``
        by_service[name] = stats.sent
        services.append(ServiceProcess(name, stats.pid, stats.sent))
    by_service["eaog-run"] = sum(node.counters().sent.values()) + 1  # + the fence request
    fence = StatsRequest(f"{ids}/stats-recorder", expect_recorded=sum(by_service.values()),
                         wait_s=_FENCE_WAIT_S)
    try:
        recorder = node.call("stats_req", fence, NodeStats, deadline_s=2 * _FENCE_WAIT_S,
                             retries=0, service="recorder")
    except DeadlineExceeded:
        return MessageAccount(sent=sum(by_service.values()), recorded=0,
                              by_service=by_service), services, None
    by_service["recorder"] = recorder.sent
    services.insert(0, ServiceProcess("recorder", recorder.pid, recorder.sent))
    account = MessageAccount(sent=sum(by_service.values()), recorded=recorder.recorded or 0,
                             by_service=by_service)
    return account, services, recorder.detail or None


def _report(metrics: MissionMetrics, result: MissionResult, final: GroundTruth, disks: int,
            seed: int, wall_s: float, account: MessageAccount, services: list[ServiceProcess],
            recording: str | None, gave_up: str | None) -> HanoiRun:
    report = result.report
    message = result.detail if report is None else report.message
    if gave_up:
        message = f"{message}; {gave_up}" if message else gave_up
    return hanoi_run(report, disks, seed, wall_s, final.stacks, metrics.agents(),
                     metrics.handovers(), metrics.perception(), message, mode="stack",
                     messages=account, services=services, recording=recording)


__all__ = ["STACK_SERVICES", "StackError", "StackFailed", "default_recording",
           "run_hanoi_on_stack"]
