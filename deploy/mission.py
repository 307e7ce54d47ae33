"""A mission, as the run's client sees it: on a stack it brings up, on a running stack, or
on the same services composed in this process.

``run_task`` (``run_hanoi`` for the Tower of Hanoi) brings up the profile's stack with the
supervisor for the duration of the run (recorder first, so every message is recorded), or
connects to a running one, or composes the profile's services in this process over an
in-process network (``in_process``). Then,
the same way every time, it sends the Task Planner one ``MissionRequest`` and builds the
report from the messages it sees (``deploy.metrics``), plus the stack's own account: each
service's process id and messages sent, against what the recorder holds.

The run's client is one more node; what it sends (the mission request, ground-truth queries
for the perception figures, the stats requests) is counted and recorded like the rest.
"""

from __future__ import annotations

import io
import itertools
import os
import secrets
import socket
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, TextIO

import msgspec

from eaog.deploy.compose import Composition
from eaog.deploy.metrics import MissionMetrics
from eaog.deploy.profile import (
    DEFAULT_PROFILE,
    ProfileSpec,
    expanded,
    load_profile,
)
from eaog.deploy.report import (
    MessageAccount,
    ServiceProcess,
    TaskRun,
    failure_kind,
    progress_line,
    task_run,
)
from eaog.deploy.snapshots import Snapshots
from eaog.deploy.supervisor import ServiceGaveUp, StackFailed, Supervisor
from eaog.graphs.domains import DOMAINS
from eaog.graphs.scene import goal_checks
from eaog.graphs.spec import GRAPHS_DIR
from eaog.graphs.task import Task, format_params, load_task
from eaog.protocol import keys
from eaog.protocol.keys import OPERATOR, CallPolicy
from eaog.protocol.messages import (
    ActionKind,
    AgentKind,
    Budgets,
    Detections,
    GroundTruth,
    KbQuery,
    MissionRequest,
    MissionResult,
    OperatorMode,
    Outcome,
    PlannerStatus,
    StatsRequest,
    TruthRequest,
)
from eaog.services.disturb import DisturbancePlan, encode_plan
from eaog.services.persist import read_tally
from eaog.services.tmp_interface import PlanAhead
from eaog.services.transport import (
    INPROC,
    DeadlineExceeded,
    Node,
    NodeClosed,
    ServicesMissing,
    TransportConfig,
)
from eaog.services.transport.access import (
    CREDENTIALS_ENV,
    default_folder,
    joining,
    operator_config,
)

#: The recorder's liveliness name; it is accounted apart from the other services.
RECORDER: Final = "recorder"
VIEWER: Final = "viewer"
#: How long the run waits for a running stack's services, and for a router to answer.
_PROBE_S: Final = 1.0
_SERVICES_S: Final = 180.0
#: How long the recorder may take to receive the mission's last messages.
_FENCE_WAIT_S: Final = 10.0


class StackError(RuntimeError):
    """The stack is not there, not complete, or not at the start of this mission."""


def mission_label(task: Task, seed: int) -> str:
    """``hanoi-disks3-s0``, ``habitat-samples2-glassware1-s0``: what names a mission and its
    recording."""
    return task.name + "".join(f"-{k}{v}" for k, v in task.params.items()) + f"-s{seed}"


def default_recording(task: Task, seed: int) -> Path:
    """``recordings/hanoi-disks3-s0-TIME.mcap`` (``mission_label``)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("recordings") / f"{mission_label(task, seed)}-{stamp}.mcap"


def run_hanoi(disks: int, seed: int | None = None, **how: Any) -> TaskRun:
    """A Hanoi mission with ``disks`` (see :func:`run_task`)."""
    return run_task("hanoi", {"disks": disks}, seed, **how)


def run_task(task_name: str, params: dict[str, int] | None = None, seed: int | None = None, *,
             in_process: bool = False, connect: str | None = None,
             profile: Path | ProfileSpec = DEFAULT_PROFILE, record: Path | None = None,
             progress: TextIO | None = sys.stderr, gui: bool = False,
             transport: TransportConfig | None = None,
             snapshots: Path | None = None, foreign: int = 0,
             delays: Mapping[str, float] | None = None,
             plan_ahead: PlanAhead | None = None,
             unapproved: bool = False, budgets: Budgets | None = None,
             operator: OperatorMode | None = None,
             console: int | None = None,
             disturb: DisturbancePlan | None = None,
             scene: Path | None = None, view: bool = False) -> TaskRun:
    """Run one mission of the task (a graph and its scene: ``scene``, or the one beside the
    graph) and report it. Raises
    FileNotFoundError / ValueError for an unknown task or bad parameters, before anything
    starts. Three ways to have the stack:

    - ``connect``: the running stack whose router is there (``profile``'s services, by
      their liveliness tokens). ``seed`` (IK restarts and
      planners, the TMP Interface's, fixed when the stack starts) is whatever it runs with
      unless ``seed`` says otherwise (then a mismatch is a StackError).
    - ``in_process``: ``profile``'s services composed in this process (no router, no zenoh);
      recorded only to ``record`` if given; ``gui`` shows the robot.
    - otherwise: ``profile``'s stack brought up for the run (recorder included, to
      ``record`` or a new file under ``recordings/``) and taken down after.

    ``delays``: one-way delays by service name for the stack brought up (each such service
    reaches the router through a loopback delay proxy).

    ``plan_ahead``: how far ahead the TMP Interface plans (``TmpConfig.plan_ahead``; the
    profile's ``{plan_ahead}`` variable; not with ``connect``, where the stack runs as it
    was started). By default the profile's on a stack, and ``hyperarc`` in process.

    ``unapproved``: the Task Planner runs the graph though no approval matches it (the
    profile's ``{approval}`` variable; development only: the report says so).

    ``budgets``: the mission's limits over the graph's ``[task.budgets]`` (one that runs
    out stops the mission safely; the report's ``stopped`` says which, where and how).
    ``operator``: expansions (and alternatives, if asked) wait for an operator's decision
    (``eaog approve``, the console) or the timeout policy.

    ``view``: the viewer serves its live Foxglove WebSocket (the profile's ``{view}``
    variable; open to every user of the machine while on).

    ``console``: also bring up the operator console on this loopback port (0: a free one;
    the profile's ``{console}`` variable; not with ``connect``); the run prints its URL.

    ``disturb``: what the world does unplanned (``services/disturb.py``), given to the
    robot and perception through the profile's ``{disturb}`` variable; its objects are
    checked against the task's scene first (ValueError, nothing started). Not with
    ``connect``. The report lists what was applied, and when.

    ``foreign``: messages the running stack recorded that none of its processes sent (a
    fuzzer's): the account waits for them too (``recorded == sent + foreign``).

    ``snapshots``: write a contact sheet of the head camera's view after each executed
    hyper-arc there (PNG). Raises StackError / StackFailed when no usable stack is there."""
    start = time.perf_counter()
    task = load_task(task_name, params or {}, scene)
    ask = _Ask(budgets, operator)
    spec = profile if isinstance(profile, ProfileSpec) else load_profile(profile)
    variables = _variables(task, spec, seed, connect=connect, in_process=in_process,
                           plan_ahead=plan_ahead, unapproved=unapproved, view=view,
                           console=console, disturb=disturb, scene=scene)
    spec = expanded(spec, variables)
    tokens = tuple(s.token for s in spec.services)
    optional = tuple(s.token for s in spec.services if s.optional)
    if connect is not None:
        config = operator_config(connect, transport)
        if config.credentials is None:
            raise StackError(
                f"no operator credentials for the stack at {connect}: none in "
                f"${CREDENTIALS_ENV}, none in {default_folder(connect)} (where `eaog up` "
                "makes them); pass --credentials FILE")
        return _on(config, tokens, task, seed, progress, start, snapshots=snapshots,
                   foreign=foreign, ask=ask, optional=optional)
    seed = 0 if seed is None else seed
    if in_process:
        record = _new_recording(record)
        if record is not None:
            variables["record"] = str(record)
        # In one process the viewer would hold the GIL beside the robot (its forward
        # kinematics and drawings): it is for watching a stack, and is left out here.
        leave_out = (VIEWER,) if record else (RECORDER, VIEWER)
        with Composition(spec, variables, leave_out=leave_out,
                         extra_args={"robot": ["--gui"]} if gui else None) as stack:
            inproc = msgspec.structs.replace(transport or TransportConfig(),
                                             connect=(stack.endpoint,))
            return _on(inproc, stack.tokens, task, seed, progress, start,
                       mode="in-process", snapshots=snapshots, ask=ask,
                       optional=stack.optional)
    return _brought_up(spec, variables, tokens, optional, task, seed, record, progress,
                       start, transport, delays, snapshots, ask)


def _new_recording(record: Path | None) -> Path | None:
    if record is None:
        return None
    if record.exists():
        raise StackError(f"{record} exists; a recording is never overwritten")
    record.parent.mkdir(parents=True, exist_ok=True)
    return record


@dataclass(frozen=True)
class _Ask:
    """What the mission request asks besides the task: its limits and operator mode."""

    budgets: Budgets | None = None
    operator: OperatorMode | None = None


def _on(config: TransportConfig, services: Sequence[str], task: Task, seed: int | None,
        progress: TextIO | None, start: float, *, mode: str = "stack",
        watching: _Watch | None = None, snapshots: Path | None = None,
        foreign: int = 0, ask: _Ask = _Ask(), optional: Sequence[str] = ()
        ) -> TaskRun:
    """The mission on the stack ``config`` connects to (as the operator), whose services are
    ``services`` (their liveliness names; ``optional`` ones, the console, are not waited
    for)."""
    with Node(config, name="eaog-run") as node:
        return _mission(node, services, task, seed, progress, start, mode, watching,
                        snapshots, foreign, keep_operator_count(node, config), ask,
                        optional)


def keep_operator_count(node: Node, config: TransportConfig) -> Callable[[], int]:
    """On a stack of this host, keep this operator tool's count of sends in the stack's
    state folder (``sent.operator.PID``), and return how to read what the other operator
    tools sent (earlier runs, ``eaog approve``): a stack that takes missions one after
    another, and operators' verdicts, still accounts for every message it recorded."""
    endpoints = config.connect_endpoints
    if not endpoints or endpoints[0].startswith(INPROC):
        return lambda: 0
    folder = default_folder(endpoints[0], "state")
    if not folder.is_dir():
        return lambda: 0
    own = folder / f"sent.{OPERATOR}.{os.getpid()}"
    node.keep_sent(own)
    return lambda: sum(read_tally(path) for path in folder.glob(f"sent.{OPERATOR}.*")
                       if path != own)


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
    """Whether something (a router, whoever's: its credentials are not ours) listens at a
    TCP ``endpoint``, or a Zenoh router accepts a session at another within a second."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto in ("tcp", "tls") and port.isdigit():  # TLS runs over TCP
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=_PROBE_S):
                return True
        except OSError:
            return False
    probe = TransportConfig(connect=(endpoint,), connect_timeout_ms=int(_PROBE_S * 1000))
    try:
        with Node(probe, name="eaog-run:probe"):
            return True
    except ConnectionError:
        return False


def _mission(node: Node, services: Sequence[str], task: Task, seed: int | None,
             progress: TextIO | None, start: float, mode: str,
             watching: _Watch | None, snapshots: Path | None = None,
             foreign: int = 0, other_tools: Callable[[], int] = lambda: 0,
             ask: _Ask = _Ask(), optional: Sequence[str] = ()) -> TaskRun:
    try:
        node.wait_for([s for s in services if s not in optional], _SERVICES_S)
    except ServicesMissing as exc:
        raise StackError(f"the stack is incomplete: {exc}") from exc
    ended = threading.Event()
    if keys.CONSOLE in optional and progress is not None:
        threading.Thread(target=_announce_console, args=(node, progress, ended),
                         name="eaog-run:console", daemon=True).start()
    try:
        return _run_mission(node, services, task, seed, progress, start, mode, watching,
                            snapshots, foreign, other_tools, ask, optional)
    finally:
        ended.set()


def _announce_console(node: Node, progress: TextIO, ended: threading.Event) -> None:
    """Say where the operator console's page is once it is up (it may come after the
    mission started: nothing waits for it)."""
    try:
        if not node.wait_for([keys.CONSOLE], _SERVICES_S, ended):
            return
        stats = node.call(keys.STATS, StatsRequest(f"eaog-run-{secrets.token_hex(8)}/console"),
                          service=keys.CONSOLE, policy=CallPolicy(deadline_s=10.0, retries=1))
    except (ServicesMissing, DeadlineExceeded, NodeClosed):
        return
    print(f"eaog run: the operator console is at {stats.detail}", file=progress, flush=True)


def _run_mission(node: Node, services: Sequence[str], task: Task, seed: int | None,
                 progress: TextIO | None, start: float, mode: str,
                 watching: _Watch | None, snapshots: Path | None, foreign: int,
                 other_tools: Callable[[], int], ask: _Ask, optional: Sequence[str]
                 ) -> TaskRun:
    # 64 random bits: every request id of the mission derives from this one, so none can
    # be guessed by a process that has not read one.
    ids = f"eaog-run-{secrets.token_hex(8)}"
    _check_start(node, task, ids)
    seed = _check_seed(node, seed, ids)
    metrics = MissionMetrics()
    truth_calls = _subscribe(node, metrics, progress, ids,
                             task.agents_of(AgentKind.ARM, AgentKind.BASE))
    sheet = Snapshots() if snapshots is not None else None
    if sheet is not None:
        node.subscribe(keys.ACTION.requests, sheet.add_request)
        node.subscribe(keys.ACTION.replies, sheet.add_result)
        node.subscribe(keys.CAMERA_IMAGE, sheet.add_image)
    request = MissionRequest(request_id=f"{ids}/mission", task=task.name,
                             parameters=dict(task.params),
                             mission=f"{mission_label(task, seed)}-{ids}",
                             budgets=ask.budgets, operator=ask.operator)
    if progress is not None and ask.operator is not None:
        kinds = " and ".join(k.value + "s" for k in ask.operator.kinds)
        print(f"eaog run: operator mode: {kinds} wait for `eaog approve` or the console "
              f"(mission {request.mission}; {ask.operator.timeout_s:g} s, then "
              f"{ask.operator.on_timeout.value})", file=progress, flush=True)
    metrics.add(request)
    try:
        result = node.call(keys.MISSION, request)
    except DeadlineExceeded as exc:
        result = MissionResult(request.request_id, Outcome.FAILED, detail=str(exc))
    metrics.add(result)
    final = node.call(keys.TRUTH, TruthRequest(f"{ids}/final"))
    metrics.add(final)
    if progress is not None:
        for applied in final.disturbances:
            print(f"eaog run: disturbance {applied.when}: {applied.kind}: {applied.detail}",
                  file=progress, flush=True)
    believed = node.call(keys.KB_QUERY, KbQuery(f"{ids}/end"))
    truth_calls.drain(_FENCE_WAIT_S)
    truth_calls.close()
    if sheet is not None and snapshots is not None:
        panels = sheet.write(snapshots)
        if progress is not None:
            print(f"eaog run: {panels} camera views -> {snapshots}", file=progress, flush=True)
    account, processes, recording = _account(node, services, ids, foreign, other_tools(),
                                             optional)
    gave_up = watching.gave_up if watching else None
    wall_s = time.perf_counter() - start
    report = result.report
    message = result.detail if report is None else report.message
    if gave_up:
        message = f"{message}; {gave_up}" if message else gave_up
    counts = {"navigations": metrics.executed(ActionKind.NAVIGATE),
              "device_cycles": metrics.executed(ActionKind.STERILISE, ActionKind.INCUBATE),
              "handovers": metrics.handovers()}
    return _disturbed(task_run(
        task.name, dict(task.params), report, seed, wall_s,
        goal_checks(task.scene, final.objects, believed.facts), metrics.agents(), counts,
        metrics.perception(), message, domain=DOMAINS.get(task.domain or ""),
        stacks=final.stacks, mode=mode, messages=account, services=processes,
        recording=recording), final, metrics, result, gave_up)


def _variables(task: Task, spec: ProfileSpec, seed: int | None, *, connect: str | None,
               in_process: bool, plan_ahead: PlanAhead | None, unapproved: bool, view: bool,
               console: int | None, disturb: DisturbancePlan | None, scene: Path | None
               ) -> dict[str, str]:
    """The profile's variables for this mission (see :func:`run_task`); StackError for an
    option the stack cannot take (one brought up for the run only, or a profile without
    the variable)."""
    # A graph file goes to the services as an absolute path: their working folder is the
    # supervisor's, not necessarily the user's.
    served = task.graph.stem if task.graph.parent == GRAPHS_DIR else str(task.graph.resolve())
    variables = {"task": served, "params": format_params(task.params),
                 "scene": "" if scene is None else str(task.scene_file.resolve()),
                 "seed": str(0 if seed is None else seed)}
    takes_plan_ahead = any("{plan_ahead}" in arg for s in spec.services for arg in s.command)
    if plan_ahead is not None:
        if connect is not None or not takes_plan_ahead:
            raise StackError("--plan-ahead needs a stack brought up for the run from a "
                             "profile whose tmp_interface takes --plan-ahead {plan_ahead}")
        variables["plan_ahead"] = plan_ahead
    if unapproved:
        if connect is not None:
            raise StackError("--unapproved applies to a stack brought up for the run; a "
                             "running stack's Task Planner decides for itself")
        variables["approval"] = "unapproved"
    if view:
        if connect is not None:
            raise StackError("--view applies to a stack brought up for the run; a running "
                             "stack has its own (eaog up --set view=on)")
        variables["view"] = "on"
    if console is not None:
        if connect is not None:
            raise StackError("--console applies to a stack brought up for the run; a "
                             "running stack has its own (eaog up --set console=PORT)")
        variables["console"] = str(console)
    if disturb is not None and not disturb.empty:
        variables["disturb"] = _disturbance_file(disturb, task, spec, connect)
    if plan_ahead is None and in_process and takes_plan_ahead:
        # In one process a planner holds the GIL while it plans (OMPL's solve), so planning
        # the next hyper-arcs while the robot executes only competes with the robot (Hanoi
        # N=5 seed 0 in process: 30.3 and 25.5 s planning the next ones too, against 17.1
        # and 16.6 s, runs in turn, for the code before it, which planned each hyper-arc).
        variables["plan_ahead"] = "hyperarc"
    if "disks" in task.params:  # the profiles' shorthand for Hanoi's parameter
        variables["disks"] = str(task.params["disks"])
    return variables


def _brought_up(spec: ProfileSpec, variables: dict[str, str], tokens: tuple[str, ...],
                optional: tuple[str, ...], task: Task, seed: int, record: Path | None,
                progress: TextIO | None, start: float, transport: TransportConfig | None,
                delays: Mapping[str, float] | None, snapshots: Path | None, ask: _Ask
                ) -> TaskRun:
    """The mission on ``spec``'s stack brought up for it (recorded) and taken down after,
    however it ends."""
    endpoint = spec.router.endpoint
    if _router_answers(endpoint):
        raise StackError(f"a router already answers at {endpoint}: to run on that stack "
                         f"say --connect {endpoint}, or stop it first")
    record = _new_recording(record or default_recording(task, seed))
    assert record is not None
    supervisor = Supervisor(spec, output=progress if progress is not None else io.StringIO(),
                            variables={**variables, "record": str(record)}, delays=delays)
    try:  # stopped however it ends: a failure, Ctrl-C, SIGTERM, even while it starts
        supervisor.start()
        watching = _Watch(supervisor)
        try:
            config = joining(msgspec.structs.replace(transport or TransportConfig(),
                                                     connect=(endpoint,)),
                             supervisor.access, OPERATOR)
            return _on(config, tokens, task, seed, progress, start, watching=watching,
                       snapshots=snapshots, ask=ask, optional=optional)
        finally:
            watching.end()
    finally:
        supervisor.stop()


#: Plan files written for runs of this process (removed when it exits).
_PLANS: list[tempfile.TemporaryDirectory[str]] = []


def _disturbance_file(plan: DisturbancePlan, task: Task, spec: ProfileSpec,
                      connect: str | None) -> str:
    """Check ``plan`` against the task's scene, then write it where the profile's robot and
    perception read it (``{disturb}``); ValueError / StackError before anything starts."""
    plan.check(task.scene.objects)
    takes = {s.name for s in spec.services if any("{disturb}" in a for a in s.command)}
    if connect is not None or "robot" not in takes:
        raise StackError("--disturb needs a stack brought up for the run (or --in-process) "
                         "from a profile whose robot takes --disturb {disturb}")
    if not _PLANS:
        _PLANS.append(tempfile.TemporaryDirectory(prefix="eaog-disturb-"))
    path = Path(_PLANS[0].name) / f"plan-{secrets.token_hex(4)}.json"
    path.write_bytes(encode_plan(plan))
    return str(path)


def _disturbed(run: TaskRun, final: GroundTruth, metrics: MissionMetrics,
               result: MissionResult, gave_up: str | None) -> TaskRun:
    """``run`` with what the simulator applied, the KB's relocations and why it failed."""
    seen = metrics.perception()
    failure = None if run.success and run.final_state_ok else \
        failure_kind(result, run.final_state_ok, gave_up) or "final_state"
    return msgspec.structs.replace(run, disturbances=list(final.disturbances),
                                   relocated=seen.relocated, looks=seen.frames,
                                   failure=failure)


def _check_start(node: Node, task: Task, ids: str) -> None:
    """The stack's world must be this mission's start: the scene's objects, and its start
    facts holding (no mission ran on it yet)."""
    snapshot = node.call(keys.KB_QUERY, KbQuery(f"{ids}/start"))
    wanted = {o.object_id for o in task.scene.objects}
    have_ids = {o.object_id for o in snapshot.objects}
    if wanted != have_ids:
        lacks, extra = sorted(wanted - have_ids), sorted(have_ids - wanted)
        differs = "; ".join([*([f"it lacks {', '.join(lacks)}"] if lacks else []),
                             *([f"it has {', '.join(extra)} too"] if extra else [])])
        raise StackError(f"the stack's world is not {task.name} with {dict(task.params)}: "
                         f"{differs}; bring up a stack with --set task={task.name} --set "
                         f"params={format_params(task.params)}")
    facts = {(f.predicate, tuple(f.args)) for f in snapshot.facts}
    if any((f.predicate, tuple(f.args)) not in facts for f in task.scene.facts) or \
            any(f.predicate == "holding" for f in snapshot.facts):
        raise StackError(f"the stack's world is not at the start of a {task.name} mission (a "
                         "mission already ran on it): `eaog reset` puts it back")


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
    """Asks the simulator where objects really were at each detection frame, on threads of
    its own: on the subscriber's thread the frames would queue behind each other's round
    trips (on a 1 s link, 2 s each), and the account would be taken while they still
    wait. Knows when all asked have been answered."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._pending = 0
        self._closed = False
        self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="eaog-run:truth")

    def ask(self, call: Callable[[], None]) -> None:
        with self._cond:
            if self._closed:  # a frame heard after the account was taken stays unmatched
                return
            self._pending += 1
            self._pool.submit(self._run, call)

    def _run(self, call: Callable[[], None]) -> None:
        try:
            call()
        except (DeadlineExceeded, NodeClosed):
            pass  # the frame stays unmatched and is counted as such
        finally:
            with self._cond:
                self._pending -= 1
                self._cond.notify_all()

    def drain(self, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self._pending == 0, timeout=timeout_s)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._pool.shutdown(wait=False, cancel_futures=True)


def _subscribe(node: Node, metrics: MissionMetrics, progress: TextIO | None,
               ids: str, agents: Sequence[str]) -> _TruthCalls:
    truth = _TruthCalls()
    frames = itertools.count(1)

    def on_frame(detections: Detections) -> None:
        metrics.add(detections)
        request = TruthRequest(f"{ids}/frame{next(frames)}", detections.stamp)
        truth.ask(lambda: metrics.add(node.call(keys.TRUTH, request)))

    node.subscribe(keys.KB_DETECT.requests, on_frame)
    node.subscribe(keys.KB_DETECT.replies, metrics.add)
    node.subscribe(keys.ACTION.requests, metrics.add)
    node.subscribe(keys.ACTION.replies, metrics.add)
    for agent in agents:
        node.subscribe(keys.PLAN.replies, metrics.add, agent=agent)
        node.subscribe(keys.EXECUTE.requests, metrics.add, agent=agent)
        node.subscribe(keys.EXECUTE.replies, metrics.add, agent=agent)
    if progress is not None:
        node.subscribe(keys.PLANNER_STATUS, _status_printer(progress))
    return truth


def _status_printer(stream: TextIO) -> Callable[[PlannerStatus], None]:
    def say(status: PlannerStatus) -> None:
        print(progress_line(status.graph_index, status.hyperarc or "", status.outcome,
                            status.reason, status.detail, status.motion_planning_s,
                            status.attempts), file=stream, flush=True)
    return say


def _account(node: Node, names: Sequence[str], ids: str, foreign: int = 0,
             other_tools: int = 0, optional: Sequence[str] = ()
             ) -> tuple[MessageAccount | None, list[ServiceProcess], str | None]:
    """Every service's count of what it sent (its reply included; across its restarts), what
    the other operator tools on the stack sent (``other_tools``: earlier runs, ``eaog
    approve``), then the recorder's count once it
    holds at least that many besides its own replies: ``sent == recorded`` unless a message
    was lost, or the recorder started after the others (a stack not brought up by this
    run), or earlier runs were on another host. No account without a recorder (an
    in-process run that records nothing)."""
    by_service: dict[str, int] = {}
    by_key: Counter[str] = Counter()
    services: list[ServiceProcess] = []
    for name in names:
        if name == RECORDER or (name in optional and not _alive(node, name)):
            continue
        try:
            stats = node.call(keys.STATS, StatsRequest(f"{ids}/stats-{name}"), service=name)
        except DeadlineExceeded:
            continue  # gone: not in the list, its messages not in ``sent``
        by_service[name] = stats.sent
        by_key.update(stats.sent_by_key)
        services.append(ServiceProcess(name, stats.pid, stats.sent))
    if RECORDER not in names:
        return None, services, None
    by_service["eaog-run"] = sum(node.counters().sent.values()) + 1  # + the fence request
    by_key.update(node.counters().sent)
    by_key[keys.STATS.requests.key(service="recorder")] += 1
    if other_tools:
        by_service["other operator tools"] = other_tools
    fence = StatsRequest(f"{ids}/stats-recorder",
                         expect_recorded=sum(by_service.values()) + foreign,
                         wait_s=_FENCE_WAIT_S)
    try:
        recorder = node.call(keys.STATS, fence, service="recorder",
                             policy=CallPolicy(deadline_s=2 * _FENCE_WAIT_S, retries=0))
    except DeadlineExceeded:
        return MessageAccount(sent=sum(by_service.values()), recorded=0,
                              by_service=by_service), services, None
    by_service["recorder"] = recorder.sent
    by_key.update(recorder.sent_by_key)
    services.insert(0, ServiceProcess("recorder", recorder.pid, recorder.sent))
    account = MessageAccount(sent=sum(by_service.values()), recorded=recorder.recorded or 0,
                             by_service=by_service)
    if account.sent != account.recorded:
        recorded = recorder.recorded_by_key
        account.differing = {key: [by_key[key], recorded.get(key, 0)]
                             for key in sorted(set(by_key) | set(recorded))
                             if by_key[key] != recorded.get(key, 0)}
    return account, services, recorder.detail or None


def _alive(node: Node, name: str) -> bool:
    """Whether an optional service is up now (one that is not was never asked)."""
    try:
        return node.wait_for([name], _PROBE_S)
    except ServicesMissing:
        return False


__all__ = ["StackError", "StackFailed", "default_recording", "mission_label", "run_hanoi",
           "run_task"]
