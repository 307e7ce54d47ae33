"""The Task Planner service: Algorithm 1 over the graph network, served over a Node.

- Serves: ``keys.MISSION`` (``MissionRequest`` -> ``MissionResult``): run a shipped task
  graph (``hanoi``, ``habitat``) or a graph file to its goal; one mission at a time, a
  retried request id gets the first mission's result.
- Calls: ``keys.ACTION`` (the TMP Interface) for every hyper-arc it chooses. A silent TMP
  Interface past the action deadline counts as a failed hyper-arc (``timeout``).
- Publishes: ``keys.PLANNER_STATUS`` after every decision (mission progress).
- Liveliness: ``eaog/alive/task_planner``, once the TMP Interface is up.

    eaog service task_planner --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Final

from eaog.graphs.check import check_file
from eaog.graphs.spec import load, resolve_graph, shipped_tasks
from eaog.protocol import keys
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    FailureReason,
    MissionRequest,
    MissionResult,
    Outcome,
    PlannerStatus,
    Stamp,
)
from eaog.services.program import Program
from eaog.services.task_planner.planner import TaskPlanner
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig

SERVICE: Final = "task_planner"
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
    def __init__(self, node: Node) -> None:
        self._node = node
        self._feasibility = TmpInterfaceClient(node)

    def mission(self, request: MissionRequest) -> MissionResult:
        known = shipped_tasks()
        if request.task not in known:  # a name, never a path (replies must not probe files)
            return MissionResult(request.request_id, Outcome.REJECTED,
                                 detail=f"unknown task {request.task[:80]!r} (known: "
                                 f"{', '.join(known)})")
        try:
            path = resolve_graph(request.task)
            problems = check_file(path)
            if problems:
                raise ValueError("; ".join(str(p) for p in problems))
            planner = TaskPlanner(load(path), self._feasibility, request.parameters,
                                  request.max_depth, mission=request.mission)
        except (FileNotFoundError, ValueError) as exc:
            return MissionResult(request.request_id, Outcome.REJECTED, detail=str(exc))
        planner.progress = self._status_publisher(planner)
        report = planner.run()
        return MissionResult(request.request_id,
                             Outcome.SUCCEEDED if report.success else Outcome.FAILED, report,
                             report.message)

    def _status_publisher(self, planner: TaskPlanner
                          ) -> Callable[[ActionRequest, ActionResult], None]:
        def publish(request: ActionRequest, result: ActionResult) -> None:
            self._node.publish(keys.PLANNER_STATUS, PlannerStatus(
                stamp=Stamp.from_ns(time.time_ns()), mission=planner.mission,
                depth=planner.network.depth, graph_index=request.graph_index,
                hyperarc=request.hyperarc, outcome=result.outcome,
                actions_executed=len(planner.report.actions), reason=result.reason,
                detail=result.detail, motion_planning_s=result.motion_planning_s,
                attempts=result.attempts))
        return publish


def run(transport: TransportConfig, stop: threading.Event, start_timeout_s: float = 240.0,
        ready: Callable[[TaskPlannerService], None] | None = None) -> None:
    with Node(transport, name=SERVICE) as node:
        if not node.wait_for(NEEDS, start_timeout_s, stop):
            return
        service = TaskPlannerService(node)
        node.serve(keys.MISSION, service.mission)
        node.declare_alive(SERVICE)
        if ready is not None:
            ready(service)
        stop.wait()


PROGRAM = Program(
    SERVICE, "The Task Planner: missions on the AND/OR graph network.", lambda parser: None,
    lambda args: None, lambda config, transport, stop, ready: run(transport, stop, ready=ready),
    lambda config, service: "serving missions")
