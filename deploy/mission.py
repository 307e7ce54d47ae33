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

What the options tell the profile, and the checks of a stack before the mission, are in
``mission_stack``; what the client listens to and the account it takes, in ``mission_account``.
"""

from __future__ import annotations

import io
import secrets
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, TextIO

import msgspec

from eaog.deploy.compose import Composition
from eaog.deploy.metrics import MissionMetrics
from eaog.deploy.mission_account import (
    FENCE_WAIT_S,
    RECORDER,
    keep_operator_count,
    listen,
    message_account,
)
from eaog.deploy.mission_stack import (
    StackError,
    Watch,
    check_seed,
    check_start,
    new_recording,
    profile_variables,
    router_answers,
)
from eaog.deploy.profile import (
    DEFAULT_PROFILE,
    ProfileSpec,
    expanded,
    load_profile,
)
from eaog.deploy.report import TaskRun, failure_kind, task_run
from eaog.deploy.snapshots import Snapshots
from eaog.deploy.supervisor import StackFailed, Supervisor
from eaog.graphs.domains import DOMAINS
from eaog.graphs.scene import goal_checks
from eaog.graphs.task import Task, load_task
from eaog.protocol import keys
from eaog.protocol.keys import OPERATOR, CallPolicy
from eaog.protocol.messages import (
    ActionKind,
    AgentKind,
    Budgets,
    GroundTruth,
    KbQuery,
    MissionRequest,
    MissionResult,
    OperatorMode,
    Outcome,
    StatsRequest,
    TruthRequest,
)
from eaog.services.disturb import DisturbancePlan
from eaog.services.tmp_interface import PlanAhead
from eaog.services.transport import (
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

#: The viewer's liveliness name: left out of a run in one process.
VIEWER: Final = "viewer"
#: How long the run waits for a running stack's services, and after how long it says which
#: it still waits for (a stack's services are up in seconds; one that is not may never be).
_SERVICES_S: Final = 180.0
_NOTICE_S: Final = 15.0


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
             scene: Path | None = None, view: bool = False,
             motion_time_scale: float | None = None) -> TaskRun:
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
    variable; open to every user of the machine while on). ``motion_time_scale``: each
    motion takes this multiple of its time at the robot's speed limits (``{motion_time_scale}``).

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
    variables = profile_variables(task, spec, seed, connect=connect, in_process=in_process,
                                  plan_ahead=plan_ahead, unapproved=unapproved, view=view,
                                  console=console, disturb=disturb, scene=scene,
                                  motion_time_scale=motion_time_scale)
    spec = expanded(spec, variables)
    tokens = tuple(s.token for s in spec.services)
    optional = tuple(s.token for s in spec.services if s.optional)
    if connect is not None:
        return _on(_operator_config(connect, transport), tokens, task, seed, progress, start,
                   snapshots=snapshots, foreign=foreign, ask=ask, optional=optional)
    seed = 0 if seed is None else seed
    if in_process:
        return _in_process(spec, variables, task, seed, record, progress, start, transport,
                           gui, snapshots, ask)
    return _brought_up(spec, variables, tokens, optional, task, seed, record, progress,
                       start, transport, delays, snapshots, ask)


def _operator_config(connect: str, transport: TransportConfig | None) -> TransportConfig:
    """How the run joins the running stack at ``connect``, as the operator; StackError when
    there are no operator credentials for it (before anything is asked of it)."""
    config = operator_config(connect, transport)
    if config.credentials is None:
        raise StackError(
            f"no operator credentials for the stack at {connect}: none in "
            f"${CREDENTIALS_ENV}, none in {default_folder(connect)} (where `eaog up` "
            "makes them); pass --credentials FILE")
    return config


def _in_process(spec: ProfileSpec, variables: dict[str, str], task: Task, seed: int,
                record: Path | None, progress: TextIO | None, start: float,
                transport: TransportConfig | None, gui: bool, snapshots: Path | None,
                ask: _Ask) -> TaskRun:
    """The mission on ``spec``'s services composed in this process over the in-process
    network (no router, no zenoh), recorded only to ``record`` if given."""
    record = new_recording(record)
    if record is not None:
        variables["record"] = str(record)
    # In one process the viewer would hold the GIL beside the robot (its forward
    # kinematics and drawings): it is for watching a stack, and is left out here.
    leave_out = (VIEWER,) if record else (RECORDER, VIEWER)
    with Composition(spec, variables, leave_out=leave_out,
                     extra_args={keys.WORLD_EXECUTE.owner: ["--gui"]}
                     if gui else None) as stack:
        inproc = msgspec.structs.replace(transport or TransportConfig(),
                                         connect=(stack.endpoint,))
        return _on(inproc, stack.tokens, task, seed, progress, start,
                   mode="in-process", snapshots=snapshots, ask=ask,
                   optional=stack.optional)


def _brought_up(spec: ProfileSpec, variables: dict[str, str], tokens: tuple[str, ...],
                optional: tuple[str, ...], task: Task, seed: int, record: Path | None,
                progress: TextIO | None, start: float, transport: TransportConfig | None,
                delays: Mapping[str, float] | None, snapshots: Path | None, ask: _Ask
                ) -> TaskRun:
    """The mission on ``spec``'s stack brought up for it (recorded) and taken down after,
    however it ends."""
    endpoint = spec.router.endpoint
    if router_answers(endpoint):
        raise StackError(f"a router already answers at {endpoint}: to run on that stack "
                         f"say --connect {endpoint}, or stop it first")
    record = new_recording(record or default_recording(task, seed))
    assert record is not None
    supervisor = Supervisor(spec, output=progress if progress is not None else io.StringIO(),
                            variables={**variables, "record": str(record)}, delays=delays)
    try:  # stopped however it ends: a failure, Ctrl-C, SIGTERM, even while it starts
        supervisor.start()
        watching = Watch(supervisor)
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


@dataclass(frozen=True)
class _Ask:
    """What the mission request asks besides the task: its limits and operator mode."""

    budgets: Budgets | None = None
    operator: OperatorMode | None = None


def _on(config: TransportConfig, services: Sequence[str], task: Task, seed: int | None,
        progress: TextIO | None, start: float, *, mode: str = "stack",
        watching: Watch | None = None, snapshots: Path | None = None,
        foreign: int = 0, ask: _Ask = _Ask(), optional: Sequence[str] = ()
        ) -> TaskRun:
    """The mission on the stack ``config`` connects to (as the operator), whose services are
    ``services`` (their liveliness names; ``optional`` ones, the console, are not waited
    for)."""
    with Node(config, name="eaog-run") as node:
        return _mission(node, services, task, seed, progress, start, mode, watching,
                        snapshots, foreign, keep_operator_count(node, config), ask,
                        optional)


def wait_for_stack(node: Node, services: Sequence[str], progress: TextIO | None,
                   notice_s: float = _NOTICE_S, timeout_s: float = _SERVICES_S) -> None:
    """Wait for every service of ``services`` to be alive; after ``notice_s`` say on
    ``progress`` which ones are still missing (a robot's driver that is not running names
    itself, ``robot_ID``); StackError naming them at ``timeout_s``."""
    try:
        node.wait_for(services, min(notice_s, timeout_s))
        return
    except ServicesMissing as first:
        if progress is not None:
            print(f"eaog run: waiting for {', '.join(first.missing)} (up to "
                  f"{timeout_s:g} s in all)", file=progress, flush=True)
    try:
        node.wait_for(services, max(0.0, timeout_s - notice_s))
    except ServicesMissing as exc:
        raise StackError(f"the stack is incomplete: services not alive after {timeout_s:g} s: "
                         f"{', '.join(exc.missing)}") from exc


def _mission(node: Node, services: Sequence[str], task: Task, seed: int | None,
             progress: TextIO | None, start: float, mode: str,
             watching: Watch | None, snapshots: Path | None = None,
             foreign: int = 0, other_tools: Callable[[], int] = lambda: 0,
             ask: _Ask = _Ask(), optional: Sequence[str] = ()) -> TaskRun:
    wait_for_stack(node, [s for s in services if s not in optional], progress)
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
                 watching: Watch | None, snapshots: Path | None, foreign: int,
                 other_tools: Callable[[], int], ask: _Ask, optional: Sequence[str]
                 ) -> TaskRun:
    # 64 random bits: every request id of the mission derives from this one, so none can
    # be guessed by a process that has not read one.
    ids = f"eaog-run-{secrets.token_hex(8)}"
    check_start(node, task, ids)
    seed = check_seed(node, seed, ids)
    metrics = MissionMetrics()
    acting = task.robots_acting()
    if len(acting) > 1:  # each robot's time split too
        metrics.time.robot_of = {a: task.robot_of(a).id
                                 for a in task.agents_of(AgentKind.ARM, AgentKind.BASE)}
    truth_calls = listen(node, metrics, progress, ids, task.robot.id,
                         [(task.robot_of(a).id, task.robot_agent(a))
                          for a in task.agents_of(AgentKind.ARM, AgentKind.BASE)])
    sheet = Snapshots() if snapshots is not None else None
    if sheet is not None:
        node.subscribe(keys.ACTION.requests, sheet.add_request)
        node.subscribe(keys.ACTION.replies, sheet.add_result)
        node.subscribe(keys.CAMERA_IMAGE, sheet.add_image, robot=task.robot.id)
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
    final = node.call(keys.TRUTH, TruthRequest(f"{ids}/final"), robot=task.robot.id)
    metrics.add(final)
    if progress is not None:
        for applied in final.disturbances:
            print(f"eaog run: disturbance {applied.when}: {applied.kind}: {applied.detail}",
                  file=progress, flush=True)
    believed = node.call(keys.KB_QUERY, KbQuery(f"{ids}/end"))
    truth_calls.drain(FENCE_WAIT_S)
    truth_calls.close()
    if sheet is not None and snapshots is not None:
        panels = sheet.write(snapshots)
        if progress is not None:
            print(f"eaog run: {panels} camera views -> {snapshots}", file=progress, flush=True)
    account, processes, recording = message_account(node, services, ids, foreign, other_tools(),
                                             optional)
    gave_up = watching.gave_up if watching else None
    wall_s = time.perf_counter() - start
    report = result.report
    message = result.detail if report is None else report.message
    if gave_up:
        message = f"{message}; {gave_up}" if message else gave_up
    counts = {"navigations": metrics.executed(ActionKind.NAVIGATE),
              "device_cycles": metrics.executed(None),
              "handovers": metrics.handovers()}
    return _disturbed(task_run(
        task.name, dict(task.params), report, seed, wall_s,
        goal_checks(task.scene, final.objects, believed.facts), metrics.agents(), counts,
        metrics.perception(), message, domain=DOMAINS.get(task.domain or ""),
        stacks=final.stacks, mode=mode, messages=account, services=processes,
        recording=recording), final, metrics, result, gave_up)


def _disturbed(run: TaskRun, final: GroundTruth, metrics: MissionMetrics,
               result: MissionResult, gave_up: str | None) -> TaskRun:
    """``run`` with what the simulator applied, the KB's relocations and why it failed."""
    seen = metrics.perception()
    failure = None if run.success and run.final_state_ok else \
        failure_kind(result, run.final_state_ok, gave_up) or "final_state"
    return msgspec.structs.replace(run, disturbances=list(final.disturbances),
                                   relocated=seen.relocated, looks=seen.frames,
                                   failure=failure, time=metrics.time.split())
__all__ = ["StackError", "StackFailed", "default_recording", "mission_label", "run_hanoi",
           "run_task"]
