"""The Task Planner's loop (paper, Algorithm 1): it owns the graph network and decides.

It never touches geometry: each hyper-arc it chooses goes, as an ``ActionRequest``, to a
``Feasibility`` (the TMP Interface, or the symbolic stand-in of ``--task-only``), and the
``ActionResult`` decides what happens next: done -> the state holds and search goes on;
infeasible -> the hyper-arc is struck out and search turns to the alternatives; no
alternative left -> the failure node is reached and the network expands with a new graph.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Protocol

from eaog.graphs.domains import DOMAINS, StagedDomain
from eaog.graphs.model import AndOrGraph, ArcStatus, HyperArc
from eaog.graphs.network import AugmentedGraph, GraphNetwork
from eaog.graphs.spec import Instance, Instantiator, LoadedGraph, placeholders
from eaog.protocol.messages import (
    MAX_NEXT,
    ActionRequest,
    ActionResult,
    Alternative,
    ExecutedAction,
    Expansion,
    MissionReport,
    NextRequest,
    Outcome,
    StageRecord,
)


class Feasibility(Protocol):
    """Grounds, plans and executes the actions of one hyper-arc, or says why not."""

    def attempt(self, request: ActionRequest) -> ActionResult: ...


class _Clock:
    """Accumulates the planner's own time, separate from the time spent in feasibility."""

    def __init__(self) -> None:
        self.expansion_s = 0.0
        self.search_s = 0.0
        self.feasibility_s = 0.0


class TaskPlanner:
    """Runs one mission of a graph file to its goal, or to a bounded failure."""

    def __init__(self, loaded: LoadedGraph, feasibility: Feasibility,
                 parameters: Mapping[str, int] | None = None, max_depth: int | None = None,
                 mission: str = "mission",
                 progress: Callable[[ActionRequest, ActionResult], None] | None = None,
                 graph_sha256: str = "") -> None:
        self.loaded = loaded
        self.instantiator = Instantiator(loaded)
        self.params = self.instantiator.parameters(parameters)
        self.feasibility = feasibility
        self.mission = mission
        self.graph_sha256 = graph_sha256  # named in every request (its approval is known)
        self.progress = progress
        self.network = GraphNetwork()
        self.clock = _Clock()
        self.report = MissionReport(task=loaded.spec.task.name, parameters=self.params,
                                    success=False, depth=0, actions_executed=0, attempts=0,
                                    task_planning_s=0.0, expansion_s=0.0, search_s=0.0,
                                    wall_s=0.0)
        domain_name = loaded.spec.task.domain
        self.domain: StagedDomain | None = None
        if domain_name is not None:
            if domain_name not in DOMAINS:
                raise ValueError(f"unknown domain {domain_name!r}")
            self.domain = DOMAINS[domain_name]
        self.max_depth = max_depth if max_depth is not None else self._default_max_depth()
        #: Request ids issued or named so far: an id names one hyper-arc request only, so a
        #: named request that never comes leaves its id unused, never given to another.
        self._ids = 0
        #: What the last successful request named, still to come in this order.
        self._named: list[NextRequest] = []
        #: The graph that follows the active one when it reaches its goal, and its index
        #: (set by the staged loop; None: nothing follows).
        self._following: Callable[[], tuple[int, AndOrGraph] | None] = lambda: None

    def _default_max_depth(self) -> int:
        """A bound on the network's growth: ten times the failure-free depth, plus slack."""
        if self.domain is None:
            return 10
        return 10 * self.domain.optimal_depth(self.params) + 10

    def run(self) -> MissionReport:
        start = time.perf_counter()
        if self.domain is None:
            self._run_single()
        else:
            self._run_staged(self.domain)
        report = self.report
        report.wall_s = time.perf_counter() - start
        report.depth = self.network.depth
        report.expansion_s = self.clock.expansion_s
        report.search_s = self.clock.search_s
        report.task_planning_s = report.wall_s - self.clock.feasibility_s
        return report

    # --- the two shapes of network ----------------------------------------------------------

    def _run_staged(self, domain: StagedDomain) -> None:
        """One graph per stage; a failed stage is excluded in that state and the network
        expands with the next candidate (all excluded: they are tried again, bounded).

        A stage that failed holding something (a disk picked, then nowhere to put it) is
        continued by a stage with the same bindings; when every such stage has failed, the
        domain's put-back stage returns what is held to where it came from. The hyper-arcs
        that led into that dead end are struck out of the next graphs of the same bindings
        in the same state, so the next try takes another way (the other arm) instead of
        meeting the same dead end again."""
        state = domain.initial(self.params)
        excluded: set[Any] = set()
        reason = ""
        carried: list[str] = []  # intermediate states a failed stage left holding
        same: dict[str, str] = {}  # ...and the binding a stage must share to continue them
        dead: dict[frozenset[tuple[str, str]], dict[str, int]] = {}  # ...: arc -> graph
        while not domain.goal_reached(state):
            if self.network.depth >= self.max_depth:
                self.report.message = f"gave up at network depth {self.network.depth}"
                return
            t0 = time.perf_counter()
            legal = [s for s in domain.candidates(state) if _shares(s.binding, same.items())]
            options = [s for s in legal if s.key not in excluded]
            if not options and carried:
                back = domain.put_back(state, same)
                options = [back] if back is not None and back.key not in excluded else []
            options = options or legal
            if not options:
                self.report.message = f"no legal stage from {domain.describe(state)}" + (
                    f" continuing {', '.join(carried)}" if carried else "")
                return
            stage = options[0]
            self._following = self._next_stage(domain, state, stage, bool(dead))
            instance = self.instantiator.instantiate(self.params, stage.binding)
            augmented = self._add_graph(instance, stage.binding, carried or None, reason)
            if not carried:
                self._strike_dead_ends(augmented, dead)
            self.clock.expansion_s += time.perf_counter() - t0
            if self._solve(augmented):
                after = domain.advance(state, stage)
                if after != state:
                    dead.clear()
                state = after
                excluded.clear()
                reason, carried, same = "", [], {}
            else:
                excluded.add(stage.key)
                reason = self._failure_reason(augmented)
                carried, same = self._partial_state(augmented)
                if carried:
                    done = dead.setdefault(frozenset(same.items()), {})
                    done.update({a.name: augmented.index for a in augmented.graph.arcs
                                 if a.status is ArcStatus.DONE})
        self.report.success = True

    def _next_stage(self, domain: StagedDomain, state: Any, stage: Any, dead_ends: bool
                    ) -> Callable[[], tuple[int, AndOrGraph] | None]:
        """What ``_run_staged`` does once ``stage`` succeeds: the graph of its next stage,
        as it will add it. Not named when dead ends would strike arcs of that graph first
        (a put-back left the state as it was)."""
        def following() -> tuple[int, AndOrGraph] | None:
            after = domain.advance(state, stage)
            if domain.goal_reached(after) or (dead_ends and after == state):
                return None
            options = domain.candidates(after)
            if not options:
                return None
            instance = self.instantiator.instantiate(self.params, options[0].binding)
            graph = AndOrGraph(instance.nodes, instance.root, instance.arcs, instance.leaves)
            return self.network.depth, graph
        return following

    def _strike_dead_ends(self, augmented: AugmentedGraph,
                          dead: Mapping[frozenset[tuple[str, str]], Mapping[str, int]]) -> None:
        """Mark infeasible, before search, the hyper-arcs that led a graph of the same
        bindings into a dead end in this state (recorded as alternatives, with the graph)."""
        binding = augmented.binding
        for shared, arcs in dead.items():
            if not _shares(binding, shared):
                continue
            for name, graph in arcs.items():
                arc = augmented.graph.arc(name)
                if arc.status is ArcStatus.INFEASIBLE:
                    continue
                detail = (f"in graph {graph} it led to holding what no hyper-arc could then "
                          "put down, and what was held was put back")
                augmented.graph.mark_infeasible(arc, f"dead_end ({detail})")
                self.report.alternatives.append(Alternative(augmented.index, name,
                                                            "dead_end", detail))

    def _partial_state(self, augmented: AugmentedGraph) -> tuple[list[str], dict[str, str]]:
        """A stage that failed after some of its actions ran (a disk already picked) cannot
        be abandoned: the next graph continues from the intermediate states that hold, in a
        stage that shares the bindings those states mention (the same disk, from the same
        rod), with a new destination if there is one."""
        graph = augmented.graph
        reached = [n for n in graph.nodes if n.holds and not n.leaf]
        if not reached:
            return [], {}
        templates = {n.id: placeholders(n.id) | placeholders(n.doc)
                     for n in self.loaded.spec.node}
        mentioned = {name: value for name, value in augmented.binding.items()
                     if any(name in templates.get(n.name, set()) for n in reached)}
        return [n.name for n in reached], mentioned

    def _run_single(self) -> None:
        """One template for the whole task; on failure a new instance starts from the
        states that hold, retrying what failed (new initial conditions), bounded."""
        t0 = time.perf_counter()
        instance = self.instantiator.instantiate(self.params)
        holds: list[str] | None = None
        reason = ""
        self.clock.expansion_s += time.perf_counter() - t0
        while self.network.depth < self.max_depth:
            t0 = time.perf_counter()
            augmented = self._add_graph(instance, {}, holds, reason)
            self.clock.expansion_s += time.perf_counter() - t0
            if self._solve(augmented):
                self.report.success = True
                return
            holds = augmented.graph.holding()
            reason = self._failure_reason(augmented)
        self.report.message = f"gave up at network depth {self.network.depth}"

    def _add_graph(self, instance: Instance, binding: Mapping[str, str],
                   holds: list[str] | None, reason: str) -> AugmentedGraph:
        failed = self.network.active
        augmented = self.network.add_graph(instance, binding, holds, reason)
        if failed is not None and failed.failure_reached:
            self.report.expansions.append(Expansion(failed.index, augmented.index, reason,
                                                    dict(binding)))
        return augmented

    @staticmethod
    def _failure_reason(augmented: AugmentedGraph) -> str:
        reasons = sorted({f"{a.name}: {a.reason}" for a in augmented.graph.arcs if a.reason})
        return "; ".join(reasons) or "no alternative left"

    # --- one graph: NextOptimalState, ask, mark -----------------------------------------------

    def _solve(self, augmented: AugmentedGraph) -> bool:
        """Drive one graph to its root (True) or to its failure node (False)."""
        graph = augmented.graph
        agents: list[str] = []
        while True:
            t0 = time.perf_counter()
            arc = graph.next_optimal()
            self.clock.search_s += time.perf_counter() - t0
            if arc is None:
                break
            result = self._ask(augmented, arc)
            t0 = time.perf_counter()
            if result.outcome is Outcome.SUCCEEDED:
                graph.mark_done(arc)
                for action in arc.actions:
                    self.report.actions.append(ExecutedAction(
                        augmented.index, arc.name, action.label(), action.agent))
                agents.extend(a for a in arc.agents if a not in agents)
            else:
                reason = result.reason.value + (f" ({result.detail})" if result.detail else "")
                graph.mark_infeasible(arc, reason)
                self.report.alternatives.append(Alternative(augmented.index, arc.name,
                                                            result.reason.value, result.detail))
            self.clock.search_s += time.perf_counter() - t0
        self.report.actions_executed = len(self.report.actions)
        if graph.goal_reached:
            self.report.stages.append(StageRecord(augmented.index, augmented.binding, agents))
            return True
        return False

    def _ask(self, augmented: AugmentedGraph, arc: HyperArc) -> ActionResult:
        named = self._named[0] if self._named else None
        if named is not None and (named.graph_index, named.hyperarc) == (augmented.index,
                                                                           arc.name):
            request_id = named.request_id
            self._named.pop(0)
        else:
            request_id = self._new_id()
            self._named = []
        request = ActionRequest(request_id=request_id, graph_index=augmented.index,
                                hyperarc=arc.name, actions=list(arc.actions),
                                next=self._next_requests(augmented, arc),
                                graph_sha256=self.graph_sha256)
        t0 = time.perf_counter()
        result = self.feasibility.attempt(request)
        self.clock.feasibility_s += time.perf_counter() - t0
        if result.outcome is Outcome.SUCCEEDED:
            self._named = list(request.next)
        self.report.attempts += 1
        if self.progress is not None:
            self.progress(request, result)
        return result

    def _next_requests(self, augmented: AugmentedGraph, arc: HyperArc) -> list[NextRequest]:
        """The requests that follow if ``arc`` succeeds (the TMP Interface plans them while
        the robot executes this one): the next optimal hyper-arc (of this graph, or of the
        graph that follows when this one reaches its goal), then the one search turns to
        should that one be infeasible."""
        t0 = time.perf_counter()
        index, graph = augmented.index, augmented.graph.after_done(arc)
        if graph.goal_reached:
            index, graph = self._following() or (index, graph)
        named: list[NextRequest] = []
        for _ in range(MAX_NEXT):
            following = graph.next_optimal()
            if following is None:
                break
            named.append(NextRequest(self._new_id(), index, following.name,
                                     list(following.actions)))
            graph.mark_infeasible(following, "named ahead")
        self.clock.search_s += time.perf_counter() - t0
        return named

    def _new_id(self) -> str:
        self._ids += 1
        return f"{self.mission}-{self._ids}"


def _shares(binding: Mapping[str, str], values: Iterable[tuple[str, str]]) -> bool:
    """Whether ``binding`` gives every placeholder of ``values`` the same value."""
    return all(binding.get(name) == value for name, value in values)
