"""The Task Planner service: Algorithm 1 over the graph network, served over a Node.

- Serves: ``keys.MISSION`` (``MissionRequest`` -> ``MissionResult``): run a task it serves
  to its goal, named by its graph's ``[task].name``: the stack's task (``--task``, a
  shipped graph's name or any graph file, its scene beside it or ``--scene``), or without
  ``--task`` the shipped ones (``hanoi``, ``habitat``, ``tidy``); one mission at a time, a
  retried request id gets the first mission's result.
- Serves: ``keys.DECIDE`` (``OperatorDecision`` -> ``DecisionAck``): an operator's verdict
  on the decision the running mission waits for (operator mode).
- Calls: ``keys.ACTION`` (the TMP Interface) for every hyper-arc it chooses. A silent TMP
  Interface past the action deadline counts as a failed hyper-arc (``timeout``).
  ``keys.SAFE_STOP`` when a budget runs out or an operator says stop, ``keys.VERIFY`` when
  the graph network reaches the task's goal (success needs that look to agree).
- Publishes: ``keys.PLANNER_STATUS`` after every decision (mission progress),
  ``keys.MISSION_GRAPH`` as a mission starts, ``keys.PENDING_DECISION`` while a decision
  waits for an operator (again every ``REPEAT_PENDING_S``) and ``keys.DECISION_TAKEN``.
- Liveliness: ``eaog/alive/task_planner``, once the TMP Interface is up.
- State: with ``--journal FILE`` (default ``$EAOG_STATE_DIR/mission.jsonl``) every mission
  is journaled (``journal.py``), and a restarted planner resumes the unfinished one at once,
  without waiting to be asked: the robot goes on even when no operator is connected. The
  run client's request, sent again when it sees the planner come back, gets that
  mission's result.

    eaog service task_planner
"""

from __future__ import annotations

import argparse
import hashlib
import threading
import time
from collections.abc import Callable, Mapping
from collections.abc import Set as AbstractSet
from concurrent.futures import Future
from pathlib import Path
from typing import Final, Literal, get_args

import msgspec

from eaog.graphs.approval import NotApproved, scene_of, verify
from eaog.graphs.check import check_file
from eaog.graphs.instance import Instantiator
from eaog.graphs.scene_check import graph_actions
from eaog.graphs.spec import SpecError, load, resolve_graph, served_tasks
from eaog.graphs.task import load_task
from eaog.protocol import keys
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    DecisionAck,
    DecisionTaken,
    FailureReason,
    GoalVerification,
    MissionGraph,
    MissionRequest,
    MissionResult,
    OperatorDecision,
    Outcome,
    PendingDecision,
    PlannerStatus,
    SafeStopRequest,
    SafeStopResult,
    Stamp,
    TimeoutPolicy,
    Verdict,
    VerifyRequest,
)
from eaog.services.persist import STATE_DIR_ENV, state_file
from eaog.services.program import Program
from eaog.services.task_planner.dispatch import Dispatch, Lanes, near_names
from eaog.services.task_planner.journal import MissionJournal, journaled
from eaog.services.task_planner.planner import TaskPlanner
from eaog.services.transport import DeadlineExceeded, Node, RequestRejected, TransportConfig

SERVICE: Final = "task_planner"
#: Whether missions need their graph approved (``required``) or only report that it is not
#: (``unapproved``: development).
Approval = Literal["required", "unapproved"]
#: Whom it calls, from the key table: the TMP Interface.
NEEDS: Final = (keys.ACTION.owner_of(),)



def _bodies(path: Path, params: Mapping[str, int], scene: Path | None
            ) -> tuple[frozenset[str], Lanes | None]:
    """The graph's agents its scene's binding leaves out, and the lanes of a scene whose
    robots are several (none without a scene: a graph planned on its own, symbolically)."""
    try:
        task = load_task(str(path), params, scene)
    except FileNotFoundError:
        return frozenset(), None
    robots = [r.id for r in task.robots_acting()]
    named = {v for action in graph_actions(Instantiator(load(path)), task.params)
             for k, v in action.params.items() if k == "at"}
    lanes = Lanes({a: rid for a, (rid, _) in task.binding.bodies.items()}, robots,
                  near_names(task.scene, named))
    return task.binding.absent, lanes if len(robots) > 1 else None

class TmpInterfaceClient:
    """The TMP Interface as the planner's ``Feasibility``, over Zenoh."""

    def __init__(self, node: Node) -> None:
        self._node = node

    def attempt(self, request: ActionRequest) -> ActionResult:
        try:
            return self._node.call(keys.ACTION, request)
        except DeadlineExceeded as exc:
            return ActionResult(request.request_id, Outcome.FAILED, FailureReason.TIMEOUT,
                                detail=str(exc))
        except RequestRejected as exc:  # the TMP Interface failed on it: strike it, go on
            return ActionResult(request.request_id, Outcome.REJECTED, exc.reason,
                                detail=str(exc))


#: How often a pending decision is published again while it waits (a console that
#: connects late, or whose link came back, sees it within this).
REPEAT_PENDING_S: Final = 2.0


class OperatorDesk:
    """The decision the running mission waits for, and the operators' verdicts on it.

    The planner's thread waits in :meth:`decide`; :meth:`take` (``keys.DECIDE``, on the
    node's worker) hands it a verdict. A verdict for a mission that is not running, or for
    a decision that is not the pending one, is refused with what is pending instead."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self._cond = threading.Condition()
        self._running: str | None = None
        self._ended: list[str] = []  # the latest first
        self._pending: PendingDecision | None = None
        self._verdict: OperatorDecision | None = None

    def mission_started(self, mission: str) -> None:
        with self._cond:
            self._running = mission

    def mission_ended(self, mission: str) -> None:
        with self._cond:
            self._running, self._pending = None, None
            self._ended = [mission, *self._ended[:15]]

    def decide(self, pending: PendingDecision) -> DecisionTaken:
        with self._cond:
            self._pending, self._verdict = pending, None
        deadline = time.monotonic() + pending.timeout_s
        verdict: OperatorDecision | None = None
        while verdict is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._node.publish(keys.PENDING_DECISION, msgspec.structs.replace(
                pending, stamp=Stamp.from_ns(time.time_ns())))
            with self._cond:
                self._cond.wait_for(lambda: self._verdict is not None,
                                    timeout=min(REPEAT_PENDING_S, left))
                verdict = self._verdict
        with self._cond:
            self._pending, self._verdict = None, None
        if verdict is not None:
            outcome, by, note = verdict.verdict, f"operator {verdict.by}", verdict.note
        else:
            outcome = (Verdict.APPROVE if pending.on_timeout is TimeoutPolicy.CONTINUE
                       else Verdict.STOP)
            by, note = f"timeout ({pending.on_timeout.value})", (
                f"no operator answered within {pending.timeout_s:g} s")
        taken = DecisionTaken(stamp=Stamp.from_ns(time.time_ns()), mission=pending.mission,
                              decision_id=pending.decision_id, kind=pending.kind,
                              proposal=pending.proposal, verdict=outcome, by=by, note=note)
        self._node.publish(keys.DECISION_TAKEN, taken)
        return taken

    def take(self, decision: OperatorDecision) -> DecisionAck:
        def refuse(why: str) -> DecisionAck:
            return DecisionAck(decision.request_id, False, why)
        if not decision.by.strip():
            return refuse("a decision must say who takes it (by)")
        with self._cond:
            pending, running = self._pending, self._running
            if decision.mission != running:
                if decision.mission in self._ended:
                    return refuse(f"mission {decision.mission[:80]!r} has ended")
                return refuse(f"no mission {decision.mission[:80]!r} is running" + (
                    f" (running: {running!r})" if running else " (none is)"))
            if pending is None:
                return refuse(f"mission {running!r} waits for no decision now")
            if decision.decision_id != pending.decision_id:
                return refuse(f"decision {decision.decision_id[:80]!r} is not pending "
                              f"(pending: {pending.decision_id!r}, {pending.proposal})")
            if self._verdict is not None:
                return refuse(f"decision {pending.decision_id!r} is already taken "
                              f"({self._verdict.verdict.value} by {self._verdict.by})")
            self._verdict = decision
            self._cond.notify_all()
        return DecisionAck(decision.request_id, True,
                           f"{decision.verdict.value} {pending.proposal}")


class TaskPlannerService:
    """Missions one at a time, each journaled when a journal is given, so that a restarted
    planner resumes the mission the killed one was running (:meth:`resume`) and answers a
    retried request id with that mission's result."""

    def __init__(self, node: Node, journal: MissionJournal | None = None,
                 approval: Approval = "required", approvals: Path | None = None,
                 tasks: Mapping[str, Path] | None = None,
                 scenes: Mapping[str, Path] | None = None) -> None:
        self._node = node
        #: The graph file of each task served, by name: a request names one, never a path
        #: (a request must not make the planner read a file of its choosing).
        self._tasks = dict(served_tasks() if tasks is None else tasks)
        #: A task's scene file when it is not the one beside its graph, by name.
        self._scenes = dict(scenes or {})
        self._approval = approval
        self._approvals = approvals  # None: the graph folder's own
        self._client = TmpInterfaceClient(node)
        self.desk = OperatorDesk(node)
        self._journal = journal
        self._one_at_a_time = threading.Lock()
        self._guard = threading.Lock()
        #: The mission running now: its request id and where its result will be.
        self._running: tuple[str, Future[MissionResult]] | None = None

    def resume(self) -> str | None:
        """Go on, in a thread of its own, with the journaled mission that did not end; its
        mission name, or None when there is none."""
        if self._journal is None:
            return None
        log = self._journal.read()
        if log.began is None or log.ended is not None:
            return None
        began, done = log.began, log.results
        future = self._claim(began.mission.request_id)
        threading.Thread(target=self._run_into, args=(future, began.mission, done,
                                                      began.started_ns, log.decisions),
                         name="task_planner:resumed", daemon=True).start()
        return f"{began.mission.mission} ({len(done)} hyper-arc request(s) answered before)"

    def mission(self, request: MissionRequest) -> MissionResult:
        with self._guard:
            running = self._running
        if running is not None and running[0] == request.request_id:
            return running[1].result()  # the resumed mission, asked for again
        if self._journal is not None:
            log = self._journal.read()
            if (log.ended is not None and log.began is not None
                    and log.began.mission.request_id == request.request_id):
                return log.ended  # ended before a restart: the reply cache died with it
        future = self._claim(request.request_id)
        self._run_into(future, request, [], time.time_ns())
        return future.result()

    def _claim(self, request_id: str) -> Future[MissionResult]:
        future: Future[MissionResult] = Future()
        with self._guard:
            self._running = (request_id, future)
        return future

    def _run_into(self, future: Future[MissionResult], request: MissionRequest,
                  done: list[ActionResult], started_ns: int,
                  decisions: list[DecisionTaken] | None = None) -> None:
        with self._one_at_a_time:
            try:
                result = self._run(request, done, started_ns, decisions or [])
            except Exception as exc:  # a journal that does not fit the graph any more
                result = MissionResult(request.request_id, Outcome.FAILED,
                                       detail=f"cannot resume the mission: {exc}")
            if self._journal is not None:
                self._journal.ended(result)
            future.set_result(result)

    def _run(self, request: MissionRequest, done: list[ActionResult], started_ns: int,
             replayed_decisions: list[DecisionTaken]) -> MissionResult:
        if self._journal is not None and not done:
            self._journal.begin(request, started_ns)
        path = self._tasks.get(request.task)
        if path is None:
            return MissionResult(request.request_id, Outcome.REJECTED,
                                 detail=f"unknown task {request.task[:80]!r} (this planner "
                                 f"serves: {', '.join(self._tasks)})")
        try:
            problems = check_file(path)
            if problems:
                raise ValueError("; ".join(str(p) for p in problems))
            scene = self._scenes.get(request.task) or scene_of(path)
            approved = self._approved(path, scene)
            absent, lanes = _bodies(path, request.parameters, scene)
            rules = self._rules(request, path, scene, approved, absent, lanes)
            dispatch = (journaled(self._client, self._journal, lanes is not None, done)
                        if self._journal is not None
                        else Dispatch(self._client, lanes is not None))
            planner = TaskPlanner(load(path), self._client, request.parameters,
                                  request.max_depth, mission=request.mission,
                                  graph_sha256=rules.graph_sha256, budgets=request.budgets,
                                  operator=request.operator,
                                  decider=self._decider(replayed_decisions),
                                  stopper=self._stopper(request),
                                  verifier=self._verifier(rules.graph_sha256),
                                  elapsed=lambda: (time.time_ns() - started_ns) / 1e9,
                                  absent=absent, lanes=lanes, dispatch=dispatch)
        except (FileNotFoundError, ValueError, NotApproved) as exc:
            return MissionResult(request.request_id, Outcome.REJECTED, detail=str(exc))
        self._node.publish(keys.MISSION_GRAPH, rules)
        planner.progress = self._status_publisher(planner, dispatch)
        self.desk.mission_started(request.mission)
        try:
            report = planner.run()
        finally:
            self.desk.mission_ended(request.mission)
        report.wall_s = (time.time_ns() - started_ns) / 1e9  # across restarts
        report.graph_sha256, report.approval = rules.graph_sha256, approved
        report.scene, report.scene_sha256 = rules.scene_file or "", rules.scene_sha256 or ""
        return MissionResult(request.request_id,
                             Outcome.SUCCEEDED if report.success else Outcome.FAILED, report,
                             report.message)

    def _decider(self, replayed: list[DecisionTaken]
                 ) -> Callable[[PendingDecision], DecisionTaken]:
        """The operator desk, journaled; a resumed mission's first decisions are those the
        journal holds (taken before the restart), in order."""
        left = list(replayed)

        def decide(pending: PendingDecision) -> DecisionTaken:
            if left:
                taken = left.pop(0)
                if taken.decision_id != pending.decision_id:
                    raise ValueError(f"the resumed mission waits for {pending.decision_id!r} "
                                     f"where the journal has {taken.decision_id!r}")
                return taken
            taken = self.desk.decide(pending)
            if self._journal is not None:
                self._journal.decided(taken)
            return taken
        return decide

    def _stopper(self, request: MissionRequest) -> Callable[[str], SafeStopResult]:
        def stop(reason: str) -> SafeStopResult:
            try:
                return self._node.call(keys.SAFE_STOP, SafeStopRequest(
                    f"{request.mission}-stop", reason))
            except (DeadlineExceeded, RequestRejected) as exc:
                return SafeStopResult(f"{request.mission}-stop", Outcome.FAILED,
                                      detail=f"the TMP Interface did not stop: {exc}")
        return stop

    def _verifier(self, graph_sha256: str) -> Callable[[str], GoalVerification]:
        def verify(request_id: str) -> GoalVerification:
            try:
                return self._node.call(keys.VERIFY, VerifyRequest(request_id, graph_sha256))
            except (DeadlineExceeded, RequestRejected) as exc:
                return GoalVerification(request_id, Outcome.FAILED,
                                        detail=f"the TMP Interface did not verify: {exc}")
        return verify

    @staticmethod
    def _rules(request: MissionRequest, path: Path, scene: Path | None, approval: str,
               absent: AbstractSet[str] = frozenset(), lanes: Lanes | None = None
               ) -> MissionGraph:
        """The graph and scene the mission runs by, as they are now (for the recording)."""
        graph_bytes = path.read_bytes()
        scene_bytes = scene.read_bytes() if scene is not None else None
        return MissionGraph(
            stamp=Stamp.from_ns(time.time_ns()), mission=request.mission, task=request.task,
            graph_file=path.name, graph_sha256=hashlib.sha256(graph_bytes).hexdigest(),
            graph_text=graph_bytes.decode("utf-8"), approval=approval,
            approved=not approval.startswith("UNAPPROVED"),
            scene_file=scene.name if scene is not None else None,
            scene_sha256=hashlib.sha256(scene_bytes).hexdigest() if scene_bytes else None,
            scene_text=scene_bytes.decode("utf-8") if scene_bytes is not None else None,
            absent=sorted(absent), robots=lanes.robots if lanes is not None else [],
            lanes=lanes.robot_of if lanes is not None else {},
            near=lanes.near if lanes is not None else {})

    def _approved(self, path: Path, scene: Path | None) -> str:
        """Who approved the graph and its scene as they are; raises NotApproved, unless
        this planner runs unapproved graphs (development), which every report says."""
        try:
            return verify(path, scene, self._approvals).describe()
        except NotApproved as error:
            if self._approval == "required":
                raise
            return f"UNAPPROVED (the Task Planner runs with --approval unapproved): {error}"

    def _status_publisher(self, planner: TaskPlanner, dispatch: Dispatch
                          ) -> Callable[[ActionRequest, ActionResult], None]:
        def publish(request: ActionRequest, result: ActionResult) -> None:
            if dispatch.last_replayed:
                return  # published by the planner that ran it
            self._node.publish(keys.PLANNER_STATUS, PlannerStatus(
                stamp=Stamp.from_ns(time.time_ns()), mission=planner.mission,
                depth=planner.network.depth, graph_index=request.graph_index,
                hyperarc=request.hyperarc, outcome=result.outcome,
                actions_executed=len(planner.report.actions), reason=result.reason,
                detail=result.detail, motion_planning_s=result.motion_planning_s,
                attempts=result.attempts, alongside=planner.ran_beside(request.request_id)))
        return publish


class TaskPlannerConfig(msgspec.Struct, frozen=True):
    journal: str | None = None
    approval: Approval = "required"
    #: The task served (a shipped graph's name or a graph file); None: the shipped ones.
    task: str | None = None
    #: Its scene file; None: the one beside its graph.
    scene: str | None = None

    def __post_init__(self) -> None:
        self.tasks()  # a task that does not load is refused before anything starts
        if self.scene is not None and self.task is None:
            raise ValueError("--scene is the scene of the --task served: give both")

    def tasks(self) -> dict[str, Path]:
        """The graph file of each task served, by name; ValueError for a task that does
        not load."""
        if self.task is None:
            return served_tasks()
        try:
            path = resolve_graph(self.task)
            return {load(path).spec.task.name: path}
        except (FileNotFoundError, SpecError) as error:
            raise ValueError(str(error)) from None

    def scenes(self) -> dict[str, Path]:
        """The scene file of the task served when it is not the one beside its graph."""
        return {} if self.scene is None else {name: Path(self.scene) for name in self.tasks()}


def run(config: TaskPlannerConfig, transport: TransportConfig, stop: threading.Event,
        start_timeout_s: float = 240.0,
        ready: Callable[[TaskPlannerService], None] | None = None) -> None:
    with Node(transport, name=SERVICE) as node:
        if not node.wait_for(NEEDS, start_timeout_s, stop):
            return
        journal = config.journal
        service = TaskPlannerService(node, None if journal is None else MissionJournal(journal),
                                     config.approval, tasks=config.tasks(),
                                     scenes=config.scenes())
        node.serve(keys.MISSION, service.mission)
        node.serve(keys.DECIDE, service.desk.take)
        node.declare_alive(SERVICE)
        resumed = service.resume()
        if resumed is not None:
            print(f"eaog task_planner: resuming mission {resumed}", flush=True)
        if ready is not None:
            ready(service)
        stop.wait()


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", help="the task served: a shipped graph's name or a graph "
                        "file, its scene TASK.scene.toml beside it (default: the shipped "
                        "tasks)")
    parser.add_argument("--scene", default="", metavar="FILE",
                        help="the scene of the --task served (default, or empty: "
                        "TASK.scene.toml beside its graph)")
    parser.add_argument("--journal", metavar="FILE",
                        help="journal each mission here and resume an unfinished one at start "
                        f"(default ${STATE_DIR_ENV}/mission.jsonl when that is set, as the "
                        "supervisor does)")
    parser.add_argument("--approval", choices=get_args(Approval), default="required",
                        help="required (the default): run only graphs whose file and scene "
                        "an approval in the graph folder's approvals.json matches as they "
                        "are (`eaog graph approve`); unapproved: run any, for development, "
                        "saying so in every report")


PROGRAM = Program(
    SERVICE, "The Task Planner: missions on the AND/OR graph network.", _arguments,
    lambda args: TaskPlannerConfig(state_file(args.journal, "mission.jsonl"), args.approval,
                                   args.task, args.scene or None),
    lambda config, transport, stop, ready: run(config, transport, stop, ready=ready),
    lambda config, service: "serving missions" + (f", journal {config.journal}"
                                                  if config.journal else "")
    + ("" if config.approval == "required" else ", UNAPPROVED graphs allowed"))
