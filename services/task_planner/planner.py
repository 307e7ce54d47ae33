"""The Task Planner's loop (paper, Algorithm 1): it owns the graph network and decides.

It never touches geometry: each hyper-arc it chooses goes, as an ``ActionRequest``, to a
``Feasibility`` (the TMP Interface, or the symbolic stand-in of ``--task-only``), and the
``ActionResult`` decides what happens next: done -> the state holds and search goes on;
infeasible -> the hyper-arc is struck out and search turns to the alternatives; no
alternative left -> the failure node is reached and the network expands with a new graph.
With several robots, a hyper-arc of another robot may run beside the one running, answers
taken up one at a time (:mod:`eaog.services.task_planner.dispatch`).

When the world moves: every answer says what the TMP Interface's looks saw off its place
(``displaced``). A staged domain folds it into its state and offers the graph file's
``[[recovery]]`` hyper-arcs as a stage where that is the cheapest way on; any task's look at
the goal re-plans, attaching a recovery graph for what it saw and looking again (at most
``GOAL_LOOKS`` looks). Nothing is recovered that the file does not approve: an object of a
category without a recovery ends the mission at the goal look, saying so.

Bounded flexibility (:mod:`eaog.services.task_planner.bounds`): ``Budgets`` checked before
each request and expansion (a mission stops *between* hyper-arcs, the robot at rest), and
with an ``OperatorMode`` a ``Decider`` who approves each expansion (and, if asked, each
alternative) first. What a staged network keeps between stages is
:mod:`eaog.services.task_planner.stages`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from collections.abc import Set as AbstractSet
from pathlib import Path
from typing import Any

from eaog.graphs.domains import DOMAINS, StagedDomain
from eaog.graphs.instance import Instance, Instantiator
from eaog.graphs.model import AndOrGraph, ArcStatus, HyperArc
from eaog.graphs.network import AugmentedGraph, GraphNetwork
from eaog.graphs.spec import LoadedGraph
from eaog.protocol.messages import (
    MAX_NEXT,
    ActionRequest,
    ActionResult,
    Alternative,
    Budgets,
    DecisionKind,
    Displaced,
    ExecutedAction,
    Expansion,
    FailureReason,
    GoalVerification,
    MissionReport,
    NextRequest,
    OperatorMode,
    Outcome,
    Recovery,
    StageRecord,
    Verdict,
)
from eaog.services.task_planner.bounds import Bounds, Clock, Decider, Stopped, Stopper
from eaog.services.task_planner.dispatch import (
    Dispatch,
    Feasibility,
    Lanes,
    RobotLog,
    beside,
    place_of,
    placed,
    strike_twins,
)
from eaog.services.task_planner.stages import (
    describe_binding,
    partial_state,
    shares,
    strike_dead_ends,
)

#: Looks at the goal a mission takes at most: the first, and one after each round of
#: recoveries of what a look saw off its place.
GOAL_LOOKS = 3


#: Looks at the goal once the network reached it symbolically (the TMP Interface's
#: ``VERIFY``), given the request id; None when there is no robot (``--task-only``).
Verifier = Callable[[str], GoalVerification]

class TaskPlanner:
    """Runs one mission of a graph file to its goal, or to a bounded failure."""

    def __init__(self, loaded: LoadedGraph, feasibility: Feasibility,
                 parameters: Mapping[str, int] | None = None, max_depth: int | None = None,
                 mission: str = "mission",
                 progress: Callable[[ActionRequest, ActionResult], None] | None = None,
                 graph_sha256: str = "", budgets: Budgets | None = None,
                 operator: OperatorMode | None = None, decider: Decider | None = None,
                 stopper: Stopper | None = None, verifier: Verifier | None = None,
                 elapsed: Callable[[], float] | None = None,
                 absent: AbstractSet[str] = frozenset(), lanes: Lanes | None = None,
                 dispatch: Dispatch | None = None) -> None:
        """``absent``: the graph's agents the scene gives no body (its binding leaves them
        out): the hyper-arcs that need them are none of the mission's. ``lanes``: the
        robots of a scene with several, whose hyper-arcs may run at the same time
        (:mod:`eaog.services.task_planner.dispatch`); ``dispatch``: how requests go out
        (default: ``feasibility``, at once, or on threads of their own with lanes)."""
        if operator is not None and decider is None:
            raise ValueError("an operator mode needs a decider (who asks the operator)")
        self.loaded = loaded
        self.instantiator = Instantiator(loaded, absent)
        self.params = self.instantiator.parameters(parameters)
        self.lanes = lanes if lanes is not None and len(lanes.robots) > 1 else None
        self.dispatch = dispatch or Dispatch(feasibility, concurrent=self.lanes is not None)
        self.mission = mission
        self.graph_sha256 = graph_sha256  # named in every request (its approval is known)
        self.progress = progress
        self.network = GraphNetwork()
        self.clock = Clock()
        # The graph's own limits, overridden field by field by the request's.
        limits = (budgets or Budgets()).over(loaded.spec.task.budgets)
        self.verifier = verifier
        started = time.perf_counter()
        self.report = MissionReport(task=loaded.spec.task.name, parameters=self.params,
                                    success=False, depth=0, actions_executed=0, attempts=0,
                                    task_planning_s=0.0, expansion_s=0.0, search_s=0.0,
                                    wall_s=0.0, budgets=limits)
        #: The budgets, the operator's decisions and the safe stop around search.
        self.bounds = Bounds(limits, self.report, self.network, self.clock, mission, operator,
                             decider, stopper, elapsed or (lambda: time.perf_counter() - started))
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
        #: What follows the active graph at its goal, and its index (None: nothing follows).
        self._following: Callable[[], tuple[int, AndOrGraph] | None] = lambda: None
        #: What the last answer (a hyper-arc's, or the goal look's) saw off its place.
        self._displaced: list[Displaced] = []
        self._looks = 0  # looks at the goal so far
        #: The hyper-arcs sent and not answered yet, by request id in the order sent, and
        #: by request id those that ran beside each (a status names them).
        self._running: dict[str, HyperArc] = {}
        self._beside: dict[str, list[str]] = {}
        self._failed = ""  # the hyper-arc last struck out of the graph being solved, and why
        self._heard = RobotLog()  # where each robot stands, its pace: as the answers say

    def _default_max_depth(self) -> int:
        """A bound on the network's growth: ten times the failure-free depth, plus slack."""
        if self.domain is None:
            return 10
        return 10 * self.domain.optimal_depth(self.params) + 10

    def run(self) -> MissionReport:
        start = time.perf_counter()
        try:
            if self.domain is None:
                self._run_single()
            else:
                self._run_staged(self.domain)
        except Stopped as stopped:
            self.bounds.stop(stopped.stop)
        report = self.report
        report.wall_s = time.perf_counter() - start
        report.depth = self.network.depth
        report.expansion_s, report.search_s = self.clock.expansion_s, self.clock.search_s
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
        looks = 0
        while True:
            state = self._observed(domain, state)
            if domain.goal_reached(state):
                looks += 1
                if self._reached_goal() or not self._goal_look_again(looks):
                    return
                state = self._observed(domain, state)
                if domain.goal_reached(state):  # nothing it can mend was seen
                    self.report.success = False
                    return
            if self.network.depth >= self.max_depth:
                self.report.message = f"gave up at network depth {self.network.depth}"
                return
            t0 = time.perf_counter()
            legal = [s for s in domain.candidates(state) if shares(s.binding, same.items())
                     and (s.recovers is None or self.instantiator.recovers(s.recovers))]
            options = [s for s in legal if s.key not in excluded]
            if not options and carried:
                back = domain.put_back(state, same)
                options = [back] if back is not None and back.key not in excluded else []
            options = options or legal
            if not options:
                self.report.message = f"no legal stage from {domain.describe(state)}" + (
                    f" continuing {', '.join(carried)}" if carried else "")
                return
            if self.bounds.expanding():
                self.bounds.within_expansions()
                stage = self.bounds.approved_expansion(
                    options, reason, lambda o: describe_binding(o.binding))
            else:
                stage = options[0]
            self._following = self._next_stage(domain, state, stage, bool(dead))
            seen = self._seen(stage)
            augmented = self._add_graph(self._instance(stage), stage.binding, carried or None,
                                        seen.describe() if seen is not None else reason,
                                        recovery=seen is not None)
            if not carried:
                strike_dead_ends(augmented, dead, self.report.alternatives)
            self.clock.expansion_s += time.perf_counter() - t0
            solved = self._solve(augmented)
            if seen is not None:
                self.report.recoveries.append(Recovery(augmented.index, seen, solved,
                                                       "goal" if looks else "mission"))
            if solved:
                after = domain.advance(state, stage)
                if after != state:
                    dead.clear()
                state = after
                excluded.clear()
                reason, carried, same = "", [], {}
            else:
                excluded.add(stage.key)
                reason = self._failure_reason(augmented)
                carried, same = partial_state(augmented, self.loaded)
                if carried:
                    done = dead.setdefault(frozenset(same.items()), {})
                    done.update({a.name: augmented.index for a in augmented.graph.arcs
                                 if a.status is ArcStatus.DONE})

    # --- what perception saw: recoveries ----------------------------------------------------

    def _observed(self, domain: StagedDomain, state: Any) -> Any:
        """The domain's state as the last answer saw the world: the objects seen off their
        places that the file approves a recovery for (the others are left to the goal look,
        which says why it cannot mend them)."""
        return domain.observe(state, {d.object: d.place for d in self._displaced
                                      if self.instantiator.recovers(d.category)})

    def _seen(self, stage: Any) -> Displaced | None:
        """What a recovery stage mends, as it was seen (None: a stage of the task's own)."""
        if stage.recovers is None:
            return None
        obj = stage.binding["object"]
        return next((d for d in self._displaced if d.object == obj),
                    Displaced(obj, stage.recovers, stage.binding["place"], 0.0))

    def _instance(self, stage: Any) -> Instance:
        """The graph of a stage: the task's template, or for a recovery stage the file's
        recovery hyper-arcs for what it mends."""
        if stage.recovers is None:
            return self.instantiator.instantiate(self.params, stage.binding)
        instance = self.instantiator.recovery(self.params, stage.binding["object"],
                                              stage.recovers, stage.binding["place"],
                                              stage.binding.get("seen_at", ""))
        assert instance is not None  # candidates without an approved recovery are dropped
        return instance

    def _goal_look_again(self, looks: int) -> bool:
        """After a goal look that failed: whether to mend what it saw off its place and look
        again (at most ``GOAL_LOOKS`` looks, within the budgets). The objects no recovery of
        the file applies to end the mission, and the message says so."""
        verification = self.report.verification
        seen = list(verification.displaced) if verification is not None else []
        self._displaced = seen
        unmended = sorted({d.category for d in seen if not self.instantiator.recovers(d.category)})
        if unmended:
            self.report.message += (f"; {Path(self.loaded.path).name} approves no "
                                    f"recovery for a {' or a '.join(unmended)} ([[recovery]]): "
                                    "the mission ends here")
            return False
        if not seen or looks >= GOAL_LOOKS:
            if seen:
                self.report.message += f"; still off their places after {looks} looks"
            return False
        return True

    def _recover_at_goal(self) -> bool:
        """A single-graph task's goal look saw objects off their places: attach the file's
        recovery graph for each and solve it. Whether every one succeeded."""
        for seen in list(self._displaced):
            instance = self.instantiator.recovery(self.params, seen.object, seen.category,
                                                  seen.place, seen.seen_at, seen.area)
            assert instance is not None  # ``_goal_look_again`` let only these through
            augmented = self._add_graph(instance, {"object": seen.object, "place": seen.place,
                                                   "seen_at": seen.seen_at or seen.place,
                                                   "area": seen.area},
                                        None, seen.describe(), recovery=True)
            solved = self._solve(augmented)
            self.report.recoveries.append(Recovery(augmented.index, seen, solved, "goal"))
            if not solved:
                self.report.message = (f"the recovery of {seen.describe()} failed: "
                                       f"{self._failure_reason(augmented)}")
                return False
        return True

    def _reached_goal(self) -> bool:
        """The network reached the task's goal, symbolically: every hyper-arc succeeded on
        the world as it was seen after it. Success only when the verifier's fresh look at
        the scene's goals agrees (a push after the last look at an object is seen there);
        without a verifier (no robot) the symbolic goal is the success. Whether it
        succeeded."""
        if self.verifier is None:
            self.report.success = True
            return True
        t0 = time.perf_counter()
        self._looks += 1  # each look its own request id: a reply cache answers ids
        verification = self.verifier(f"{self.mission}-verify"
                                     + (f"{self._looks}" if self._looks > 1 else ""))
        self.clock.feasibility_s += time.perf_counter() - t0  # waiting, not planning
        self.report.verification = verification
        self.report.success = verification.outcome is Outcome.SUCCEEDED
        # A look after recoveries replaces what the one before said.
        self.report.message = "" if self.report.success else verification.describe()
        return self.report.success

    def _next_stage(self, domain: StagedDomain, state: Any, stage: Any, dead_ends: bool
                    ) -> Callable[[], tuple[int, AndOrGraph] | None]:
        """What ``_run_staged`` does once ``stage`` succeeds: the graph of its next stage,
        as it will add it. Not named when dead ends would strike arcs of that graph first
        (a put-back left the state as it was)."""
        def following() -> tuple[int, AndOrGraph] | None:
            after = domain.advance(state, stage)
            if domain.goal_reached(after) or (dead_ends and after == state):
                return None
            options = [o for o in domain.candidates(after)
                       if o.recovers is None or self.instantiator.recovers(o.recovers)]
            if not options:
                return None
            instance = self._instance(options[0])
            graph = AndOrGraph(instance.nodes, instance.root, instance.arcs, instance.leaves)
            return self.network.depth, graph
        return following

    def _run_single(self) -> None:
        """One template for the whole task; on failure a new instance starts from the
        states that hold, retrying what failed (new initial conditions), bounded."""
        t0 = time.perf_counter()
        instance = self.instantiator.instantiate(self.params)
        holds: list[str] | None = None
        reason = ""
        self.clock.expansion_s += time.perf_counter() - t0
        while self.network.depth < self.max_depth:
            if self.bounds.expanding():
                self.bounds.within_expansions()
                again = f"the task's graph again, from {', '.join(holds or []) or 'its leaves'}"
                self.bounds.approved_expansion([again], reason, str)
            t0 = time.perf_counter()
            augmented = self._add_graph(instance, {}, holds, reason)
            self.clock.expansion_s += time.perf_counter() - t0
            if self._solve(augmented):
                for looks in range(1, GOAL_LOOKS + 1):
                    if (self._reached_goal() or not self._goal_look_again(looks)
                            or not self._recover_at_goal()):
                        return
                return
            holds = augmented.graph.holding()
            reason = self._failure_reason(augmented)
        self.report.message = f"gave up at network depth {self.network.depth}"

    def _add_graph(self, instance: Instance, binding: Mapping[str, str],
                   holds: list[str] | None, reason: str, recovery: bool = False
                   ) -> AugmentedGraph:
        failed = self.network.active
        augmented = self.network.add_graph(instance, binding, holds, reason, recovery)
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
        """Drive one graph to its root (True) or to its failure node (False): start what
        may run (the next optimal hyper-arc, and beside it what other robots may do), take
        up the next answer, and again until nothing runs and nothing can start."""
        graph = augmented.graph
        agents: list[str] = []
        self._failed = ""  # the last hyper-arc struck out, and why: what follows is an alternative
        try:
            while True:
                while (arc := self._choose(augmented)) is not None:
                    self._start(augmented, arc)
                if not self._running:
                    break
                self._take_up(augmented, agents)
        except Stopped:  # a budget ran out between hyper-arcs: let the running ones end
            while self._running:
                self._take_up(augmented, agents)
            raise
        self.report.actions_executed = len(self.report.actions)
        if graph.goal_reached:
            self.report.stages.append(StageRecord(augmented.index, augmented.binding, agents))
        return graph.goal_reached

    def _choose(self, augmented: AugmentedGraph) -> HyperArc | None:
        """The hyper-arc to start now: with nothing running, the next optimal one (the
        operator asked first if it is an alternative to one struck out); beside running ones,
        what another robot may do at once; of one step two robots may make, the standing
        one's or a much swifter one's (``placed``). After a failure an operator deciding
        alternatives sees it before anything starts beside; else an idle robot takes up what
        it may (a put-off, or one robot's infeasible hyper-arc, says nothing of the other's)."""
        graph, running = augmented.graph, list(self._running.values())
        while True:
            t0 = time.perf_counter()
            asking = bool(self._failed) and self.bounds.asks(DecisionKind.ALTERNATIVE)
            if running:
                arc = None
                if self.lanes is not None and not asking:
                    arc, held = beside(graph, running, self.lanes)
                    waited = self.report.waited  # an idle robot with nothing else to do
                    waited.extend(a.name for a in held if arc is None and a.name not in waited)
            else:
                arc = graph.next_optimal()
                if arc is None and graph.deferred:  # only what waits for room is left
                    if not graph.retry_stale():
                        graph.fail_deferred()
                    arc = graph.next_optimal()
            if arc is not None and self.lanes is not None:  # the robot already there
                arc = placed(graph, arc, self.lanes, self._heard.stands, running,
                             self._heard.paces())
            self.clock.search_s += time.perf_counter() - t0
            if arc is None or not asking:
                return arc
            taken = self.bounds.decide(DecisionKind.ALTERNATIVE, augmented.index, arc.name,
                                       self._failed, graph.turns_to(arc))
            if taken.verdict is not Verdict.VETO:
                return arc
            graph.mark_infeasible(arc, f"vetoed by {taken.by}")
            self.report.alternatives.append(Alternative(augmented.index, arc.name, "vetoed",
                                                        taken.by))
            self._failed = f"{arc.name}: vetoed by {taken.by}"

    def _start(self, augmented: AugmentedGraph, arc: HyperArc) -> None:
        """Send the request of ``arc`` (its id named ahead, if the last answer named it)."""
        named = self._named[0] if self._named else None
        if named is not None and (named.graph_index, named.hyperarc) == (augmented.index,
                                                                           arc.name):
            request_id = named.request_id
            self._named.pop(0)
        else:
            request_id = self._new_id()
            self._named = []
        self.bounds.within_budgets(augmented, arc, list(self._running.values()))
        request = ActionRequest(request_id=request_id, graph_index=augmented.index,
                                hyperarc=arc.name, actions=list(arc.actions),
                                next=self._next_requests(augmented,
                                                         [*self._running.values(), arc]),
                                graph_sha256=self.graph_sha256, alongside=list(self._running))
        t0 = time.perf_counter()
        self.dispatch.start(request)
        self.clock.feasibility_s += time.perf_counter() - t0
        for other, running in self._running.items():
            self._beside.setdefault(other, []).append(arc.name)
            self._beside.setdefault(request_id, []).append(running.name)
        self._running[request_id] = arc

    def ran_beside(self, request_id: str) -> list[str]:
        """The hyper-arcs that ran at the same time as request ``request_id``'s, so far."""
        return list(self._beside.get(request_id, []))

    def _take_up(self, augmented: AugmentedGraph, agents: list[str]) -> None:
        """Wait for the next answer and let it decide."""
        t0 = time.perf_counter()
        request, result = self.dispatch.finished()
        self.clock.feasibility_s += time.perf_counter() - t0
        self._answered(augmented, self._running.pop(request.request_id), request, result,
                       agents)

    def _answered(self, augmented: AugmentedGraph, arc: HyperArc, request: ActionRequest,
                  result: ActionResult, agents: list[str]) -> None:
        """What an answer does to the graph: done, struck out, or put off for room."""
        if result.outcome is Outcome.SUCCEEDED:
            self._named = list(request.next)
        self._displaced = list(result.displaced)
        self.report.attempts += 1
        self.bounds.count(arc, result.motion_planning_s)
        self._heard.took_up(arc, result, self.lanes)
        if self.progress is not None:
            self.progress(request, result)
        t0 = time.perf_counter()
        graph = augmented.graph
        if result.outcome is Outcome.SUCCEEDED:
            graph.mark_done(arc)
            for action in arc.actions:
                self.report.actions.append(ExecutedAction(
                    augmented.index, arc.name, action.label(), action.agent))
            agents.extend(a for a in arc.agents if a not in agents)
            self._failed = ""
        else:
            reason = result.reason.value + (f" ({result.detail})" if result.detail else "")
            if result.reason is FailureReason.NO_ROOM:  # full now; may not be later
                graph.defer(arc, reason, place_of(arc, result.failed_action))
            else:
                graph.mark_infeasible(arc, reason)
            self._failed = f"{arc.name}: {reason}"
            self.report.alternatives.append(Alternative(augmented.index, arc.name,
                                                        result.reason.value, result.detail))
            self.report.alternatives.extend(strike_twins(
                augmented.index, graph, arc, result, self._running.values()))
        self.clock.search_s += time.perf_counter() - t0

    def _next_requests(self, augmented: AugmentedGraph, arcs: list[HyperArc]
                       ) -> list[NextRequest]:
        """The requests that follow if ``arcs`` (the one sent and those running) succeed
        (the TMP Interface plans them while the robot executes): the next optimal hyper-arc
        (of this graph, or of the graph that follows when this one reaches its goal), then
        the one search turns to should that one be infeasible."""
        t0 = time.perf_counter()
        index, graph = augmented.index, augmented.graph.after_done(*arcs)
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
