"""What the operator console shows, built from the messages it hears (no zenoh here).

The console hears samples in any order and some twice (a late or restarted console fetches
the publishers' histories), so every update is idempotent and keyed: a mission by its name,
a hyper-arc attempt by its request id, a decision by its id. A decision once taken is never
shown pending again, whatever order its samples come in.
"""

from __future__ import annotations

import threading
import time
import tomllib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import msgspec

from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    Budgets,
    DecisionAck,
    DecisionTaken,
    KbSnapshot,
    MissionGraph,
    MissionRequest,
    MissionResult,
    OperatorDecision,
    Outcome,
    PendingDecision,
    PlannerStatus,
)

#: Operator actions kept per mission (what the page lists under "your decisions").
_ACKS_KEPT: Final = 50
#: Missions kept (the newest shown; older ones are summaries in the list).
_MISSIONS_KEPT: Final = 20


def _s(ns: int | None) -> float | None:
    return None if ns is None else ns / 1e9


@dataclass
class _Attempt:
    """One hyper-arc request of the mission and, once it came, its result."""

    request_id: str
    graph: int
    hyperarc: str
    actions: list[str]
    sent_s: float | None
    outcome: str | None = None
    reason: str = ""
    detail: str = ""
    motion_planning_s: float = 0.0


@dataclass
class _Mission:
    name: str
    started_s: float | None = None
    request: MissionRequest | None = None
    graph: MissionGraph | None = None
    status: PlannerStatus | None = None
    result: MissionResult | None = None
    attempts: dict[str, _Attempt] = field(default_factory=dict)
    pending: dict[str, PendingDecision] = field(default_factory=dict)
    #: When each pending decision was first published (its timeout counts from there).
    pending_since: dict[str, float] = field(default_factory=dict)
    taken: dict[str, DecisionTaken] = field(default_factory=dict)
    #: The graph's own limits (its ``[task.budgets]``), once its text came.
    graph_budgets: Budgets | None = None
    #: The graph each decision concerned (from its pending samples).
    decision_graph: dict[str, int] = field(default_factory=dict)
    acks: list[dict[str, Any]] = field(default_factory=list)


class ConsoleState:
    """The console's model of the stack's missions; thread-safe (samples arrive on the
    bus's threads, the page's requests on the web server's)."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._missions: dict[str, _Mission] = {}
        #: Results whose request has not come yet, and requests whose mission has not
        #: (samples of different keys, and histories fetched late, come in any order).
        self._results: dict[str, ActionResult] = {}
        self._orphans: dict[str, tuple[ActionRequest, float | None]] = {}
        self._kb: KbSnapshot | None = None
        self._alive: set[str] = set()

    # --- what it hears ---------------------------------------------------------------------

    def add(self, message: msgspec.Struct, stamp_ns: int | None = None) -> None:
        """Take in one message (``stamp_ns``: when it was published, if known)."""
        with self._lock:
            self._add(message, stamp_ns)

    def alive(self, service: str, present: bool) -> None:
        with self._lock:
            (self._alive.add if present else self._alive.discard)(service)

    def acked(self, decision: OperatorDecision, ack: DecisionAck | None, error: str = "") -> None:
        """What the planner said to a verdict sent from this console (None: no answer)."""
        with self._lock:
            mission = self._mission(decision.mission)
            mission.acks.append({
                "at_s": self._clock(), "decision_id": decision.decision_id,
                "verdict": decision.verdict.value, "by": decision.by,
                "accepted": ack is not None and ack.accepted,
                "detail": error or (ack.detail if ack is not None else "")})
            del mission.acks[:-_ACKS_KEPT]

    def _mission(self, name: str, stamp_s: float | None = None) -> _Mission:
        mission = self._missions.get(name)
        if mission is None:
            mission = self._missions[name] = _Mission(name)
            while len(self._missions) > _MISSIONS_KEPT:
                oldest = min(self._missions.values(), key=lambda m: m.started_s or 0.0)
                del self._missions[oldest.name]
            for request_id, (request, sent_s) in list(self._orphans.items()):
                if self._owner(request_id) is mission:
                    del self._orphans[request_id]
                    self._attempt(mission, request, sent_s)
        if stamp_s is not None and (mission.started_s is None or stamp_s < mission.started_s):
            mission.started_s = stamp_s
        return mission

    def _add(self, message: msgspec.Struct, stamp_ns: int | None) -> None:
        stamp_s = _s(stamp_ns)
        match message:
            case MissionRequest():
                self._mission(message.mission, stamp_s).request = message
            case MissionGraph():
                mission = self._mission(message.mission, _s(message.stamp.to_ns()))
                mission.graph = message
                mission.graph_budgets = _graph_budgets(message.graph_text)
            case PlannerStatus():
                mission = self._mission(message.mission, _s(message.stamp.to_ns()))
                if mission.status is None or \
                        message.stamp.to_ns() >= mission.status.stamp.to_ns():
                    mission.status = message
            case PendingDecision():
                mission = self._mission(message.mission, _s(message.stamp.to_ns()))
                mission.decision_graph[message.decision_id] = message.graph_index
                if message.decision_id not in mission.taken:
                    mission.pending[message.decision_id] = message
                    since = message.stamp.to_ns() / 1e9
                    first = mission.pending_since.get(message.decision_id, since)
                    mission.pending_since[message.decision_id] = min(first, since)
            case DecisionTaken():
                mission = self._mission(message.mission, _s(message.stamp.to_ns()))
                mission.taken[message.decision_id] = message
                mission.pending.pop(message.decision_id, None)
            case ActionRequest():
                owner = self._owner(message.request_id)
                if owner is None:
                    self._orphans[message.request_id] = (message, stamp_s)
                    if len(self._orphans) > 256:
                        self._orphans.pop(next(iter(self._orphans)))
                    return
                self._attempt(owner, message, stamp_s)
            case ActionResult():
                owner = self._owner(message.request_id)
                found = None if owner is None else owner.attempts.get(message.request_id)
                if found is None:
                    self._results[message.request_id] = message
                    if len(self._results) > 256:
                        self._results.pop(next(iter(self._results)))
                else:
                    _finish(found, message)
            case MissionResult():
                for mission in self._missions.values():
                    if mission.request is not None and \
                            mission.request.request_id == message.request_id:
                        mission.result = message
                        mission.pending.clear()
            case KbSnapshot():
                if self._kb is None or message.revision >= self._kb.revision:
                    self._kb = message
            case _:
                pass

    def _attempt(self, mission: _Mission, request: ActionRequest,
                 sent_s: float | None) -> None:
        attempt = mission.attempts.setdefault(request.request_id, _Attempt(
            request.request_id, request.graph_index, request.hyperarc,
            [a.label() for a in request.actions], sent_s))
        result = self._results.pop(request.request_id, None)
        if result is not None:
            _finish(attempt, result)

    def _owner(self, request_id: str) -> _Mission | None:
        """The mission a hyper-arc request belongs to: the planner names them
        ``MISSION-N``."""
        best = None
        for name, mission in self._missions.items():
            if request_id.startswith(f"{name}-") and (best is None or len(name) > len(best.name)):
                best = mission
        return best

    # --- what it shows ---------------------------------------------------------------------

    def current(self) -> str | None:
        """The newest mission's name."""
        with self._lock:
            return self._newest()

    def _newest(self) -> str | None:
        if not self._missions:
            return None
        return max(self._missions.values(), key=lambda m: m.started_s or 0.0).name

    def graph_of(self, mission: str) -> MissionGraph | None:
        with self._lock:
            found = self._missions.get(mission)
            return None if found is None else found.graph

    def pending(self, mission: str, decision_id: str) -> PendingDecision | None:
        with self._lock:
            found = self._missions.get(mission)
            return None if found is None else found.pending.get(decision_id)

    def view(self, mission: str | None = None) -> dict[str, Any]:
        """Everything the page shows, as JSON-ready data: the newest mission (or the one
        named), the list of missions, the stack's live services and the world model."""
        with self._lock:
            now = self._clock()
            name = mission if mission in self._missions else self._newest()
            missions = sorted(self._missions.values(), key=lambda m: m.started_s or 0.0,
                              reverse=True)
            kb = self._kb
            return {
                "now_s": now,
                "alive": sorted(self._alive),
                "missions": [{"name": m.name, "task": m.request.task if m.request else None,
                              "state": _state(m)} for m in missions],
                "mission": None if name is None else _mission_view(self._missions[name], now),
                "world": None if kb is None else {
                    "revision": kb.revision,
                    "facts": sorted(f"{f.predicate}({', '.join(f.args)})" for f in kb.facts)},
            }


def _finish(attempt: _Attempt, result: ActionResult) -> None:
    attempt.outcome = result.outcome.value
    attempt.reason = result.reason.value
    attempt.detail = result.detail
    attempt.motion_planning_s = result.motion_planning_s


def _state(mission: _Mission) -> str:
    if mission.result is not None:
        report = mission.result.report
        if report is not None and report.stopped is not None:
            return "stopped"
        if report is not None and report.success:
            return "succeeded"
        return mission.result.outcome.value
    if mission.pending:
        return "waiting for the operator"
    return "running"


def _graph_budgets(text: str) -> Budgets | None:
    """A graph file's ``[task.budgets]`` (None: none, or a file that does not say them
    plainly: the planner's report gives the limits at the end anyway)."""
    try:
        table = tomllib.loads(text).get("task", {}).get("budgets")
        return None if table is None else msgspec.convert(table, Budgets)
    except (tomllib.TOMLDecodeError, msgspec.ValidationError, AttributeError, ValueError):
        return None


def _limits(mission: _Mission) -> Budgets | None:
    """The mission's limits as the planner takes them: the planner's own once it reported;
    until then the request's over the graph's ``[task.budgets]``, field by field."""
    result = mission.result
    if result is not None and result.report is not None and result.report.budgets is not None:
        return result.report.budgets
    asked = None if mission.request is None else mission.request.budgets
    if asked is None:
        return mission.graph_budgets
    return asked.over(mission.graph_budgets)


def _budgets(mission: _Mission, attempts: list[_Attempt], graphs: list[dict[str, Any]],
             now: float) -> list[dict[str, Any]]:
    """Each budget's limit (None: no limit) beside what the mission used of it so far (an
    expansion: a graph that reached its failure node, a new one attached for it)."""
    limits = _limits(mission) or Budgets()
    status, result = mission.status, mission.result
    report = result.report if result is not None else None
    per_action = Counter(a.hyperarc for a in attempts)
    used: dict[str, float] = {
        "expansions": len(report.expansions) if report is not None else
        sum(1 for g in graphs if g["outcome"] == "failure"),
        "attempts_per_action": max(per_action.values(), default=0),
        "attempts": report.attempts if report is not None else len(attempts),
        "actions": report.actions_executed if report is not None else
        (status.actions_executed if status is not None else 0),
        "motion_planning_s": sum(a.motion_planning_s for a in attempts),
        "wall_s": report.wall_s if report is not None else
        (now - mission.started_s if mission.started_s is not None else 0.0),
    }
    return [{"name": name, "limit": getattr(limits, name), "used": used[name]}
            for name in Budgets.__struct_fields__]


def _graphs(mission: _Mission, attempts: list[_Attempt]) -> list[dict[str, Any]]:
    """The graph network: each graph with its hyper-arcs tried, in order, and how it ended
    (reached its root, reached its failure node, or still active)."""
    status, result = mission.status, mission.result
    report = result.report if result is not None else None
    by_graph: dict[int, list[_Attempt]] = {}
    for attempt in attempts:
        by_graph.setdefault(attempt.graph, []).append(attempt)
    # Graphs are numbered from 0 (the network's first graph) up to its depth - 1.
    seen = {*by_graph, *mission.decision_graph.values()}
    if status is not None:
        seen.add(status.graph_index)
    if report is not None and report.depth:
        seen.add(report.depth - 1)
    if not seen:
        return []
    last = max(seen)
    rooted = {s.graph for s in report.stages} if report is not None else set()
    failed = {e.failed_graph for e in report.expansions} if report is not None else set()
    vetoed: dict[int, list[dict[str, Any]]] = {}
    for veto in _vetoes(mission):
        vetoed.setdefault(veto["graph"], []).append(veto)
    active = status.graph_index if status is not None else None
    out = []
    for index in range(min(0, *seen), last + 1):
        tried = by_graph.get(index, [])
        if index in rooted or (report is not None and report.success and index == last):
            outcome = "root"
        elif index in failed:
            outcome = "failure"
        elif result is not None:
            outcome = "stopped" if index == last else (
                "root" if tried and tried[-1].outcome == Outcome.SUCCEEDED.value else "failure")
        elif index == (last if active is None else active):
            outcome = "active"
        elif tried and tried[-1].outcome == Outcome.SUCCEEDED.value:
            outcome = "root"
        else:
            outcome = "failure"
        out.append({"index": index, "outcome": outcome, "vetoed": vetoed.get(index, []),
                    "hyperarcs": [_attempt_view(a) for a in tried]})
    return out


def _vetoes(mission: _Mission) -> list[dict[str, Any]]:
    """The alternative hyper-arcs an operator struck out (never sent to the TMP
    Interface, so they are no attempts)."""
    return [{"hyperarc": t.proposal, "outcome": "vetoed", "reason": "vetoed",
             "detail": t.by + (f": {t.note}" if t.note else ""),
             "graph": mission.decision_graph.get(t.decision_id, 0), "actions": []}
            for t in sorted(mission.taken.values(), key=lambda t: t.stamp.to_ns())
            if t.kind.value == "alternative" and t.verdict.value == "veto"]


def _attempt_view(attempt: _Attempt) -> dict[str, Any]:
    return {"request_id": attempt.request_id, "graph": attempt.graph,
            "hyperarc": attempt.hyperarc,
            "actions": attempt.actions, "outcome": attempt.outcome or "trying",
            "reason": attempt.reason, "detail": attempt.detail,
            "motion_planning_s": attempt.motion_planning_s}


def _mission_view(mission: _Mission, now: float) -> dict[str, Any]:
    request, graph, status, result = (mission.request, mission.graph, mission.status,
                                      mission.result)
    report = result.report if result is not None else None
    attempts = sorted(mission.attempts.values(),
                      key=lambda a: (a.sent_s or 0.0, a.graph, a.request_id))
    trying = next((a for a in reversed(attempts) if a.outcome is None), None)
    graphs = _graphs(mission, attempts)
    pending = []
    for decision in sorted(mission.pending.values(), key=lambda d: d.stamp.to_ns()):
        since = mission.pending_since.get(decision.decision_id, now)
        pending.append({
            **msgspec.to_builtins(decision), "since_s": since,
            "deadline_s": since + decision.timeout_s if decision.timeout_s else None})
    taken = sorted(mission.taken.values(), key=lambda t: t.stamp.to_ns())
    return {
        "name": mission.name,
        "state": _state(mission),
        "started_s": mission.started_s,
        "task": request.task if request else (graph.task if graph else None),
        "parameters": dict(request.parameters) if request else {},
        "operator": msgspec.to_builtins(request.operator) if request and request.operator
        else None,
        "graph": None if graph is None else {
            "file": graph.graph_file, "sha256": graph.graph_sha256, "approval": graph.approval,
            "approved": graph.approved, "scene_file": graph.scene_file},
        "status": None if status is None else {
            "depth": status.depth, "graph_index": status.graph_index,
            "hyperarc": status.hyperarc,
            "outcome": None if status.outcome is None else status.outcome.value,
            "reason": status.reason.value, "detail": status.detail,
            "actions_executed": status.actions_executed, "goal_reached": status.goal_reached},
        "trying": None if trying is None else _attempt_view(trying),
        "graphs": graphs,
        "alternatives": [_attempt_view(a) for a in attempts
                         if a.outcome not in (None, Outcome.SUCCEEDED.value)]
        + _vetoes(mission),
        "expansions": [] if report is None else msgspec.to_builtins(report.expansions),
        "executed": sum(1 for a in attempts if a.outcome == Outcome.SUCCEEDED.value),
        "actions_executed": report.actions_executed if report is not None else
        (status.actions_executed if status is not None else 0),
        "budgets": _budgets(mission, attempts, graphs, now),
        "pending": pending,
        "taken": [msgspec.to_builtins(t) for t in taken],
        "acks": list(reversed(mission.acks)),
        "result": None if result is None else {
            "outcome": result.outcome.value,
            "success": report is not None and report.success,
            "message": report.message if report is not None else result.detail,
            "stopped": None if report is None or report.stopped is None
            else msgspec.to_builtins(report.stopped),
            "depth": report.depth if report is not None else None},
    }
