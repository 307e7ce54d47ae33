"""The stack a mission runs on, as the run's client finds it before the mission starts.

What the run's options tell the profile (its variables), each refused before anything
starts when the stack would not take it; what a stack brought up for the run needs (no
router already at its address, a recording never overwritten, the supervisor watching
its services); and whether the stack is this mission's (its world at the mission's start,
the seed asked). Apart from ``mission`` so that the mission itself, sent and accounted the
same way on every stack, reads on its own.
"""

from __future__ import annotations

import secrets
import socket
import tempfile
import threading
from pathlib import Path
from typing import Final

from eaog.deploy.profile import ProfileSpec
from eaog.deploy.supervisor import ServiceGaveUp, Supervisor
from eaog.graphs.spec import GRAPHS_DIR
from eaog.graphs.task import Task, format_params
from eaog.protocol import keys
from eaog.protocol.messages import KbQuery, StatsRequest
from eaog.services.disturb import DisturbancePlan, encode_plan
from eaog.services.tmp_interface import PlanAhead
from eaog.services.transport import Node, TransportConfig

#: How long the run waits for a router, or an optional service, to answer.
PROBE_S: Final = 1.0


class StackError(RuntimeError):
    """The stack is not there, not complete, or not at the start of this mission."""


def new_recording(record: Path | None) -> Path | None:
    """``record``, its folder made, if it is a new file: a recording is never overwritten."""
    if record is None:
        return None
    if record.exists():
        raise StackError(f"{record} exists; a recording is never overwritten")
    record.parent.mkdir(parents=True, exist_ok=True)
    return record


class Watch:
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


def router_answers(endpoint: str) -> bool:
    """Whether something (a router, whoever's: its credentials are not ours) listens at a
    TCP ``endpoint``, or a Zenoh router accepts a session at another within a second."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto in ("tcp", "tls") and port.isdigit():  # TLS runs over TCP
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_S):
                return True
        except OSError:
            return False
    probe = TransportConfig(connect=(endpoint,), connect_timeout_ms=int(PROBE_S * 1000))
    try:
        with Node(probe, name="eaog-run:probe"):
            return True
    except ConnectionError:
        return False


def profile_variables(task: Task, spec: ProfileSpec, seed: int | None, *,
                      connect: str | None, in_process: bool, plan_ahead: PlanAhead | None,
                      unapproved: bool, view: bool, console: int | None,
                      disturb: DisturbancePlan | None, scene: Path | None,
                      motion_time_scale: float | None = None) -> dict[str, str]:
    """The profile's variables for this mission (see ``run_task``); StackError for an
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
    if motion_time_scale is not None:
        if connect is not None or not any("{motion_time_scale}" in arg for s in spec.services
                                          for arg in s.command):
            raise StackError("--motion-time-scale applies to a stack brought up for the run "
                             "from a profile whose world takes --motion-time-scale "
                             "{motion_time_scale} (a running stack: eaog up --set "
                             "motion_time_scale=S)")
        variables["motion_time_scale"] = f"{motion_time_scale:g}"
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


#: Plan files written for runs of this process (removed when it exits).
_PLANS: list[tempfile.TemporaryDirectory[str]] = []


def _disturbance_file(plan: DisturbancePlan, task: Task, spec: ProfileSpec,
                      connect: str | None) -> str:
    """Check ``plan`` against the task's scene, then write it where the profile's world and
    perception read it (``{disturb}``); ValueError / StackError before anything starts."""
    plan.check(task.scene.objects, task.scene.fixtures)
    takes = {s.name for s in spec.services if any("{disturb}" in a for a in s.command)}
    if connect is not None or keys.WORLD_EXECUTE.owner not in takes:
        raise StackError("--disturb needs a stack brought up for the run (or --in-process) "
                         "from a profile whose world takes --disturb {disturb}")
    if not _PLANS:
        _PLANS.append(tempfile.TemporaryDirectory(prefix="eaog-disturb-"))
    path = Path(_PLANS[0].name) / f"plan-{secrets.token_hex(4)}.json"
    path.write_bytes(encode_plan(plan))
    return str(path)


def check_start(node: Node, task: Task, ids: str) -> None:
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


def check_seed(node: Node, wanted: int | None, ids: str) -> int:
    """The seed the stack's TMP Interface runs with (it says so in its stats)."""
    stats = node.call(keys.STATS, StatsRequest(f"{ids}/seed"), service="tmp_interface")
    seed = stats.parameters.get("seed")
    if seed is None:
        raise StackError(f"the stack's tmp_interface does not say its seed ({stats})")
    if wanted is not None and wanted != seed:
        raise StackError(f"the stack's TMP Interface runs with seed {seed}, not {wanted}: "
                         f"bring up a stack with --set seed={wanted}, or leave --seed out")
    return seed
