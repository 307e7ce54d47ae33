"""A mission's bounds around search: its budgets, its operator's say, and the safe stop.

Apart from the planner's loop (:mod:`eaog.services.task_planner.planner`) because none of
it chooses a hyper-arc: it is asked before each request and each expansion whether the
mission may go on (the budgets, checked *between* hyper-arcs, never inside one), which
candidate the operator approves, and when either says no it raises :class:`Stopped`, which
the planner turns, by :meth:`Bounds.stop`, into a robot at rest and a report saying what
ran out, where, and what held.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import msgspec

from eaog.graphs.model import HyperArc
from eaog.graphs.network import AugmentedGraph, GraphNetwork
from eaog.protocol.messages import (
    Budgets,
    DecisionKind,
    DecisionTaken,
    MissionReport,
    OperatorMode,
    PendingDecision,
    SafeStop,
    SafeStopResult,
    Stamp,
    Verdict,
)

#: Brings the robot to a safe pose between hyper-arcs (the TMP Interface's ``SAFE_STOP``),
#: given why; None when there is no robot (``--task-only``).
Stopper = Callable[[str], SafeStopResult]
#: Waits for an operator's verdict on a pending decision, or its timeout policy's.
Decider = Callable[[PendingDecision], DecisionTaken]


class Stopped(Exception):
    """The mission stops before its goal (a budget ran out, an operator said stop)."""

    def __init__(self, stop: SafeStop) -> None:
        super().__init__(stop.detail)
        self.stop = stop


class Clock:
    """Accumulates the planner's own time, separate from the time spent in feasibility
    (and in waiting for an operator, which :meth:`Bounds.decide` counts there)."""

    def __init__(self) -> None:
        self.expansion_s = 0.0
        self.search_s = 0.0
        self.feasibility_s = 0.0


class Bounds:
    """One mission's limits and decisions, over the planner's network and report."""

    def __init__(self, budgets: Budgets, report: MissionReport, network: GraphNetwork,
                 clock: Clock, mission: str, operator: OperatorMode | None,
                 decider: Decider | None, stopper: Stopper | None,
                 elapsed: Callable[[], float]) -> None:
        #: The graph's own limits, overridden field by field by the request's.
        self.budgets = budgets
        self.report = report
        self.network = network
        self.clock = clock
        self.mission = mission
        self.operator = operator
        self.decider = decider
        self.stopper = stopper
        #: The mission's time so far (the node's spans restarts).
        self.elapsed = elapsed
        self.asked: Counter[str] = Counter()  # requests per hyper-arc name
        self.motion_planning_s = 0.0
        self._decisions = 0

    def count(self, arc: HyperArc, motion_planning_s: float) -> None:
        """Count one request of ``arc`` answered, and the motion planning it took."""
        self.asked[arc.name] += 1
        self.motion_planning_s += motion_planning_s

    def expanding(self) -> bool:
        """Whether the next graph is an expansion (the active one reached its failure)."""
        active = self.network.active
        return active is not None and active.failure_reached

    def within_expansions(self) -> None:
        limit = self.budgets.expansions
        if limit is not None and len(self.report.expansions) >= limit:
            failed = self.network.active
            raise Stopped(SafeStop(
                "expansions", f"the expansion budget ({limit}) ran out: graph "
                f"{failed.index if failed else '?'} reached its failure node again",
                graph=failed.index if failed else None, limit=limit,
                used=len(self.report.expansions)))

    def within_budgets(self, augmented: AugmentedGraph, arc: HyperArc,
                       running: Sequence[HyperArc] = ()) -> None:
        """Before a request: stop if it would go past a limit (it is not sent), counting
        the requests still ``running`` (other robots') as if answered."""
        b, report = self.budgets, self.report
        where = f"before {arc.name} of graph {augmented.index}"
        checks: list[tuple[str, float | None, float, str]] = [
            ("attempts", b.attempts, report.attempts + len(running), "hyper-arc requests"),
            ("attempts_per_action", b.attempts_per_action, self.asked[arc.name],
             f"requests of {arc.name}"),
            ("actions", b.actions, len(report.actions) + len(arc.actions)
             + sum(len(r.actions) for r in running), "actions with this hyper-arc's"),
            ("motion_planning_s", b.motion_planning_s, self.motion_planning_s,
             "s of motion planning"),
            ("wall_s", b.wall_s, self.elapsed(), "s of mission time"),
        ]
        for name, limit, used, what in checks:
            if limit is not None and (used > limit if name == "actions" else used >= limit):
                # The clock's reading is left out of the report: re-deciding the recording
                # reads the recorded clock, a few ms off the live one.
                clock = name == "wall_s"
                raise Stopped(SafeStop(
                    name, f"the {name} budget ({limit:g}) ran out {where}"
                    + ("" if clock else f": {used:g} {what}"),
                    graph=augmented.index, hyperarc=arc.name, limit=limit,
                    used=None if clock else used))

    def approved_expansion(self, options: list[Any], reason: str,
                            describe: Callable[[Any], str]) -> Any:
        """The first candidate of the next graph the operator approves (all of them
        without an operator mode for expansions); every one vetoed: stop."""
        if not self.asks(DecisionKind.EXPANSION):
            return options[0]
        failed = self.network.active
        assert failed is not None
        for k, option in enumerate(options):
            proposal = f"graph {self.network.depth} for {describe(option)}"
            taken = self.decide(DecisionKind.EXPANSION, failed.index, proposal, reason,
                                 [f"graph {self.network.depth} for {describe(o)}"
                                  for o in options[k + 1:]])
            if taken.verdict is Verdict.APPROVE:
                return option
        raise Stopped(SafeStop("operator", "every candidate of the next graph was vetoed",
                                graph=failed.index))

    def asks(self, kind: DecisionKind) -> bool:
        return self.operator is not None and kind in self.operator.kinds

    def decide(self, kind: DecisionKind, graph: int, proposal: str, reason: str,
                alternatives: list[str]) -> DecisionTaken:
        """Ask the operator (through the decider) and record the answer; stop on stop."""
        assert self.operator is not None and self.decider is not None
        self._decisions += 1
        pending = PendingDecision(
            stamp=Stamp.from_ns(time.time_ns()), mission=self.mission,
            decision_id=f"{self.mission}-d{self._decisions}", kind=kind, graph_index=graph,
            proposal=proposal, reason=reason, alternatives=alternatives,
            timeout_s=self.operator.timeout_s, on_timeout=self.operator.on_timeout)
        t0 = time.perf_counter()
        taken = self.decider(pending)
        self.clock.feasibility_s += time.perf_counter() - t0  # waiting, not planning
        self.report.decisions.append(taken)
        if taken.verdict is Verdict.STOP:
            cause = "decision_timeout" if taken.by.startswith("timeout") else "operator"
            raise Stopped(SafeStop(cause, f"{taken.by} said stop at {pending.decision_id} "
                                    f"({proposal})", graph=graph))
        return taken

    def stop(self, stop: SafeStop) -> None:
        """Bring the robot to rest and say how the mission left the world."""
        active = self.network.active
        holds = active.graph.holding() if active is not None else []
        result = self.stopper(stop.detail) if self.stopper is not None else None
        if result is not None:
            stop = msgspec.structs.replace(stop, held=dict(result.held),
                                           retreated=list(result.retreated),
                                           stayed=dict(result.stayed))
        stop = msgspec.structs.replace(stop, holds=list(holds))
        self.report.stopped = stop
        self.report.success = False
        self.report.actions_executed = len(self.report.actions)
        held = ", ".join(f"{o} in the {a}" for a, o in stop.held.items())
        stayed = "; ".join(f"{a} ({why})" for a, why in stop.stayed.items())
        self.report.message = (f"stopped safely: {stop.detail}"
                               + (f"; holding {held}" if held else "")
                               + (f"; stayed: {stayed}" if stayed else ""))
