"""The Task Planner service: Algorithm 1 over the graph network, served over a Node.

- Serves: ``keys.MISSION`` (``MissionRequest`` -> ``MissionResult``): run a shipped task
  graph (``hanoi``, ``habitat``) or a graph file to its goal; one mission at a time, a
  retried request id gets the first mission's result.
- Calls: ``keys.ACTION`` (the TMP Interface) for every hyper-arc it chooses. A silent TMP
  Interface past the action deadline counts as a failed hyper-arc (``timeout``).
- Publishes: ``keys.PLANNER_STATUS`` after every decision (mission progress).
- Liveliness: ``eaog/alive/task_planner``, once the TMP Interface is up.
- State: with ``--journal FILE`` (default ``$EAOG_STATE_DIR/mission.jsonl``) every mission
  is journaled (``journal.py``), and a restarted planner resumes the unfinished one at once,
  without waiting to be asked: the robot goes on even when no operator is connected. The
  run client's request, sent again when it sees the planner come back, gets that
  mission's result.

    eaog service task_planner --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import hashlib
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Final, Literal, get_args

import msgspec

from eaog.graphs.approval import NotApproved, scene_of, verify
from eaog.graphs.check import check_file
from eaog.graphs.spec import load, resolve_graph, shipped_tasks
from eaog.protocol import keys
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    FailureReason,
    MissionGraph,
    MissionRequest,
    MissionResult,
    Outcome,
    PlannerStatus,
    Stamp,
)
from eaog.services.persist import STATE_DIR_ENV, state_file
from eaog.services.program import Program
from eaog.services.task_planner.journal import Journaled, MissionJournal
from eaog.services.task_planner.planner import Feasibility, TaskPlanner
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig

SERVICE: Final = "task_planner"
#: Whether missions need their graph approved (``required``) or only report that it is not
#: (``unapproved``: development).
Approval = Literal["required", "unapproved"]
#: Whom it calls, from the key table: the TMP Interface.
NEEDS: Final = (keys.ACTION.owner_of(),)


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


class TaskPlannerService:
    """Missions one at a time, each journaled when a journal is given, so that a restarted
    planner resumes the mission the killed one was running (:meth:`resume`) and answers a
    retried request id with that mission's result."""

    def __init__(self, node: Node, journal: MissionJournal | None = None,
                 approval: Approval = "required", approvals: Path | None = None) -> None:
        self._node = node
        self._approval = approval
        self._approvals = approvals  # None: the graph folder's own
        self._client = TmpInterfaceClient(node)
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
                                                      began.started_ns),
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
                  done: list[ActionResult], started_ns: int) -> None:
        with self._one_at_a_time:
            try:
                result = self._run(request, done, started_ns)
            except Exception as exc:  # a journal that does not fit the graph any more
                result = MissionResult(request.request_id, Outcome.FAILED,
                                       detail=f"cannot resume the mission: {exc}")
            if self._journal is not None:
                self._journal.ended(result)
            future.set_result(result)

    def _run(self, request: MissionRequest, done: list[ActionResult],
             started_ns: int) -> MissionResult:
        if self._journal is not None and not done:
            self._journal.begin(request, started_ns)
        known = shipped_tasks()
        if request.task not in known:  # a name, never a path (replies must not probe files)
            return MissionResult(request.request_id, Outcome.REJECTED,
                                 detail=f"unknown task {request.task[:80]!r} (known: "
                                 f"{', '.join(known)})")
        feasibility: Feasibility = self._client
        if self._journal is not None:
            feasibility = Journaled(self._client, self._journal, done)
        try:
            path = resolve_graph(request.task)
            problems = check_file(path)
            if problems:
                raise ValueError("; ".join(str(p) for p in problems))
            approved = self._approved(path)
            rules = self._rules(request, path, approved)
            planner = TaskPlanner(load(path), feasibility, request.parameters,
                                  request.max_depth, mission=request.mission,
                                  graph_sha256=rules.graph_sha256)
        except (FileNotFoundError, ValueError, NotApproved) as exc:
            return MissionResult(request.request_id, Outcome.REJECTED, detail=str(exc))
        self._node.publish(keys.MISSION_GRAPH, rules)
        planner.progress = self._status_publisher(planner, feasibility)
        report = planner.run()
        report.wall_s = (time.time_ns() - started_ns) / 1e9  # across restarts
        report.graph_sha256, report.approval = rules.graph_sha256, approved
        return MissionResult(request.request_id,
                             Outcome.SUCCEEDED if report.success else Outcome.FAILED, report,
                             report.message)

    @staticmethod
    def _rules(request: MissionRequest, path: Path, approval: str) -> MissionGraph:
        """The graph and scene the mission runs by, as they are now (for the recording)."""
        scene = scene_of(path)
        graph_bytes = path.read_bytes()
        scene_bytes = scene.read_bytes() if scene is not None else None
        return MissionGraph(
            stamp=Stamp.from_ns(time.time_ns()), mission=request.mission, task=request.task,
            graph_file=path.name, graph_sha256=hashlib.sha256(graph_bytes).hexdigest(),
            graph_text=graph_bytes.decode("utf-8"), approval=approval,
            approved=not approval.startswith("UNAPPROVED"),
            scene_file=scene.name if scene is not None else None,
            scene_sha256=hashlib.sha256(scene_bytes).hexdigest() if scene_bytes else None,
            scene_text=scene_bytes.decode("utf-8") if scene_bytes is not None else None)

    def _approved(self, path: Path) -> str:
        """Who approved the graph and its scene as they are; raises NotApproved, unless
        this planner runs unapproved graphs (development), which every report says."""
        try:
            return verify(path, scene_of(path), self._approvals).describe()
        except NotApproved as error:
            if self._approval == "required":
                raise
            return f"UNAPPROVED (the Task Planner runs with --approval unapproved): {error}"

    def _status_publisher(self, planner: TaskPlanner, feasibility: Feasibility
                          ) -> Callable[[ActionRequest, ActionResult], None]:
        def publish(request: ActionRequest, result: ActionResult) -> None:
            if isinstance(feasibility, Journaled) and feasibility.last_replayed:
                return  # published by the planner that ran it
            self._node.publish(keys.PLANNER_STATUS, PlannerStatus(
                stamp=Stamp.from_ns(time.time_ns()), mission=planner.mission,
                depth=planner.network.depth, graph_index=request.graph_index,
                hyperarc=request.hyperarc, outcome=result.outcome,
                actions_executed=len(planner.report.actions), reason=result.reason,
                detail=result.detail, motion_planning_s=result.motion_planning_s,
                attempts=result.attempts))
        return publish


class TaskPlannerConfig(msgspec.Struct, frozen=True):
    journal: str | None = None
    approval: Approval = "required"


def run(config: TaskPlannerConfig, transport: TransportConfig, stop: threading.Event,
        start_timeout_s: float = 240.0,
        ready: Callable[[TaskPlannerService], None] | None = None) -> None:
    with Node(transport, name=SERVICE) as node:
        if not node.wait_for(NEEDS, start_timeout_s, stop):
            return
        journal = config.journal
        service = TaskPlannerService(node, None if journal is None else MissionJournal(journal),
                                     config.approval)
        node.serve(keys.MISSION, service.mission)
        node.declare_alive(SERVICE)
        resumed = service.resume()
        if resumed is not None:
            print(f"eaog task_planner: resuming mission {resumed}", flush=True)
        if ready is not None:
            ready(service)
        stop.wait()


def _arguments(parser: argparse.ArgumentParser) -> None:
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
    lambda args: TaskPlannerConfig(state_file(args.journal, "mission.jsonl"), args.approval),
    lambda config, transport, stop, ready: run(config, transport, stop, ready=ready),
    lambda config, service: "serving missions" + (f", journal {config.journal}"
                                                  if config.journal else "")
    + ("" if config.approval == "required" else ", UNAPPROVED graphs allowed"))
