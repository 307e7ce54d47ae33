"""Hyper-arcs at the same time: which may run beside the ones running, and how their
requests go out and their answers come back in one order.

Two hyper-arcs run at once only if they move different robots (a robot's *lane*; the
TMP Interface serves each robot's requests one at a time; a device's moves none) and name
no object, place, area or agent in common, nor one within ``SPACE_LOCK_M`` of one the other
names (a lock on the space around each place and object: two arms never reach for points
that close at once).
Their motions are then planned against each other's robot as last measured, and the one
world refuses a contact between robots. A lock per region, not a reservation of each
trajectory in time: the places a hyper-arc names are known before it is planned, so the
planner decides what may run together without geometry, and a conflict is a wait, never a
failed plan.

What runs beside the running ones is a hyper-arc ready *now* (every child holds without
waiting for a running one) to a node the best solution still needs once the running ones
are done, the one least costlier than that node's best: an idle robot takes over a step
another robot's arm was cheapest for, never a step a running one is still to make possible.
One robot: nothing runs beside the running hyper-arc, and search is what it always was.

Of one step two robots may make, the one standing where it starts makes it, or one much
swifter by its answers (:func:`placed`, :class:`RobotLog`): decisions of the answers alone.

An answer out of reach (``no_ik``) that the TMP Interface says holds for robots alike too
(two PR2s reaching from the same area into the same world) strikes their same hyper-arc
out with it (:func:`strike_twins`): asking it would only drive the other robot there to
hear the same, while its work waits.

The planner takes answers up one at a time, in the order they come (:class:`Dispatch`); a
resumed mission (the journal) or a re-decision (a recording) takes them up in the order
they were taken up then, so decisions are a function of the answers and their order.
"""

from __future__ import annotations

import itertools
import math
import queue
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from collections.abc import Set as AbstractSet
from typing import Final, Protocol

import msgspec

from eaog.graphs.model import AndOrGraph, ArcStatus, HyperArc
from eaog.graphs.scene_model import Scene
from eaog.protocol.messages import (
    ActionKind,
    ActionRequest,
    ActionResult,
    Alternative,
    FailureReason,
    Outcome,
)


class Feasibility(Protocol):
    """Grounds, plans and executes the actions of one hyper-arc, or says why not."""

    def attempt(self, request: ActionRequest) -> ActionResult: ...


#: How near two places of the scene may be and still be reached for at the same time by
#: two robots (m): a PR2's hand and wrist are
#: about 0.15 m across, so two hands 0.35 m apart keep a hand's width between them.
SPACE_LOCK_M: Final = 0.35


class Lanes:
    """The robot each arm and base agent of the graph moves. A hyper-arc of devices only
    goes in the first robot's lane (the TMP Interface serves it there, after what that lane
    runs) but keeps no robot busy: it moves none, and the robot that loaded the device
    takes up other work during the cycle (a steriliser's: under a second)."""

    def __init__(self, robot_of: Mapping[str, str], robots: Sequence[str],
                 near: Mapping[str, Sequence[str]] | None = None) -> None:
        """``robots``: the acting robots in the scene's order; ``near``: for each place, the
        others within ``SPACE_LOCK_M`` (:func:`near_names`)."""
        self.robot_of = dict(robot_of)
        self.robots = list(robots)
        self.near = {name: sorted(others) for name, others in (near or {}).items()}

    def space(self, arc: HyperArc) -> frozenset[str]:
        """What ``arc`` claims and the places near those."""
        named = claims(arc)
        return named.union(*(self.near.get(name, ()) for name in named))

    def of(self, arc: HyperArc) -> frozenset[str]:
        return self.moves(arc) or frozenset(self.robots[:1])

    def moves(self, arc: HyperArc) -> frozenset[str]:
        """The robots whose arms and bases ``arc`` moves (none: a hyper-arc of devices)."""
        return frozenset(self.robot_of[a.agent] for a in arc.actions if a.agent in self.robot_of)


def claims(arc: HyperArc) -> frozenset[str]:
    """What a hyper-arc's actions name (agents, objects, places, areas): two hyper-arcs at
    once never share one."""
    return frozenset({a.agent for a in arc.actions}
                     | {v for a in arc.actions for k, v in a.params.items()
                        if k in ("object", "at", "to")})


def near_names(scene: Scene, named: AbstractSet[str], within_m: float = SPACE_LOCK_M
               ) -> dict[str, list[str]]:
    """For each place of ``scene`` among ``named`` (those the graph's actions name), the
    others whose point lies within ``within_m`` of its own; places without a neighbour are
    left out. Places, not objects: an object moves (a sample taken from beside its
    container goes on to the steriliser), and every pick and place names the place it
    reaches for (``at``), so the lock follows the places."""
    points = {name: tuple(at) for name, at in scene.places.items() if name in named}
    near: dict[str, list[str]] = {}
    for a, b in itertools.combinations(sorted(points), 2):
        if math.dist(points[a], points[b]) < within_m:
            near.setdefault(a, []).append(b)
            near.setdefault(b, []).append(a)
    return near


def beside(graph: AndOrGraph, running: Sequence[HyperArc], lanes: Lanes
           ) -> tuple[HyperArc | None, list[HyperArc]]:
    """The hyper-arc to start beside ``running`` (see the module docstring), or None: of
    the nodes the best solution still needs once the running ones are done, a hyper-arc to
    one that is ready now and clashes with none of them, the least costlier than that
    node's best first (then the cheapest, then the first in the file). With it, those an
    idle robot could have started but for the space a running one holds (conflicts)."""
    busy = frozenset().union(*(lanes.moves(arc) for arc in running))
    if len(busy) >= len(lanes.robots):
        return None, []
    claimed = frozenset().union(*(lanes.space(arc) for arc in running))
    needed = {c for arc in running for c in arc.children}
    after = graph.after_done(*running)
    ready = [graph.arcs[a] for node in after.solution_nodes() for a in node.achieved_by
             if graph.is_ready(graph.arcs[a])]
    idle = [a for a in ready if not lanes.moves(a) & busy]
    held = [a for a in idle if claims(a) & claimed]
    options = [a for a in idle if a not in held and not needed.intersection(a.consumes)]
    if not options:
        return None, held
    return min(options, key=lambda a: (after.arc_cost(after.arcs[a.index])
                                       - after.nodes[a.parent].cost, a.cost, a.index)), held


#: Failures after which a robot may have moved (its motions had started): where it stands
#: is unknown until it drives again. Every other failure comes before any motion runs.
MOVED_THEN_FAILED: Final = frozenset({FailureReason.EXECUTION_COLLISION, FailureReason.TIMEOUT,
                                      FailureReason.INJECTED, FailureReason.INTERNAL_ERROR})


def track(stands: dict[str, str], arc: HyperArc, answer: ActionResult,
          lanes: Lanes | None) -> None:
    """Update ``stands`` (the area each robot stands in, as far as the answers say) with
    ``answer`` to ``arc``: a robot that drove stands where its last drive went, and another
    robot believed there has made way (the TMP Interface drove it off); after a failure
    during a motion, a robot whose drives all went to the area it stood in stands there
    still, another anywhere. One robot: none."""
    if lanes is None:
        return
    if answer.outcome is Outcome.SUCCEEDED:
        for action in arc.actions:
            if action.kind is ActionKind.NAVIGATE and action.agent in lanes.robot_of:
                robot, area = lanes.robot_of[action.agent], action.params["to"]
                for other in [o for o, at in stands.items() if at == area and o != robot]:
                    del stands[other]
                stands[robot] = area
    elif answer.reason in MOVED_THEN_FAILED:  # a base moves in drives only, within the area
        for robot in lanes.moves(arc):
            areas = {a.params["to"] for a in arc.actions if a.kind is ActionKind.NAVIGATE
                     and lanes.robot_of.get(a.agent) == robot}
            if areas - {stands.get(robot)}:
                stands.pop(robot, None)


#: A step goes to another robot alike in it and idle whose pace is under this fraction of its
#: own robot's: a robot behind a slow link (``eaog apart``, 0.5 s each way) was given most of
#: the work while the other stood idle. Robots near each other's pace keep the rules below.
SWIFTER: Final = 0.5
#: The answers a robot's pace is known from.
PACE_ANSWERS: Final = 2


class RobotLog:
    """What the answers say of each robot: the area it stands in (:func:`track`) and its
    pace: seconds per action of its hyper-arcs that succeeded (``wall_s``), the time it
    waited for another robot's space left out."""

    def __init__(self) -> None:
        self.stands: dict[str, str] = {}
        self._took: dict[str, tuple[float, int, int]] = {}  # robot: seconds, actions, answers

    def took_up(self, arc: HyperArc, answer: ActionResult, lanes: Lanes | None) -> None:
        track(self.stands, arc, answer, lanes)
        robots = lanes.moves(arc) if lanes is not None else frozenset()
        if answer.outcome is Outcome.SUCCEEDED and len(robots) == 1:
            (robot,) = robots
            s, actions, answers = self._took.get(robot, (0.0, 0, 0))
            self._took[robot] = (s + max(0.0, answer.wall_s - answer.waited_s),
                                 actions + len(arc.actions), answers + 1)

    def paces(self) -> dict[str, float]:
        """Each robot's pace (s an action) known from ``PACE_ANSWERS`` answers or more."""
        return {r: s / actions for r, (s, actions, answers) in self._took.items()
                if answers >= PACE_ANSWERS and actions}


def swifter(graph: AndOrGraph, arc: HyperArc, lanes: Lanes, paces: Mapping[str, float],
            running: Sequence[HyperArc]) -> HyperArc:
    """``arc``, or its same step by the swiftest idle robot whose pace is under ``SWIFTER``
    times that of ``arc``'s robot (both known)."""
    robots = lanes.moves(arc)
    mine = paces.get(next(iter(robots))) if len(robots) == 1 else None
    known = [(paces[r], t) for t in _idle_twins(graph, arc, lanes, running)
             for r in lanes.moves(t) if r in paces]
    if mine is None or not known:
        return arc
    pace, twin = min(known, key=lambda k: (k[0], k[1].index))
    return twin if pace < SWIFTER * mine else arc


def _starts_at(arc: HyperArc) -> str | None:
    """The area ``arc``'s first drive goes to (None: it drives nowhere)."""
    return next((a.params["to"] for a in arc.actions if a.kind is ActionKind.NAVIGATE), None)


def _idle_twins(graph: AndOrGraph, arc: HyperArc, lanes: Lanes, running: Sequence[HyperArc]
                ) -> list[HyperArc]:
    """The same step as ``arc`` (one robot's: ready, of the same parent, children and cost,
    the same actions by its agents) by each other robot that is idle."""
    return _twins(graph, arc, lanes, frozenset().union(*(lanes.moves(r) for r in running)))


def _twins(graph: AndOrGraph, arc: HyperArc, lanes: Lanes, busy: AbstractSet[str]
           ) -> list[HyperArc]:
    """The same step as ``arc`` by each other robot, none of ``busy``."""
    robots = lanes.moves(arc)
    if len(robots) != 1:
        return []
    busy = frozenset(busy) | robots
    steps = [(a.kind, a.params) for a in arc.actions]
    return [t for t in (graph.arcs[a] for a in graph.nodes[arc.parent].achieved_by)
            if len(lanes.moves(t)) == 1 and not lanes.moves(t) & busy and graph.is_ready(t)
            and (t.children, t.consumes, t.cost) == (arc.children, arc.consumes, arc.cost)
            and [(a.kind, a.params) for a in t.actions] == steps]


def standing_twin(graph: AndOrGraph, arc: HyperArc, lanes: Lanes, stands: Mapping[str, str],
                  running: Sequence[HyperArc]) -> HyperArc:
    """``arc``, or the same step (ready, of the same parent, children and cost, the same
    actions by its agents) by an idle robot better placed for it: one standing where
    ``arc``'s first drive goes while ``arc``'s robot does not (a robot sent where another
    stands waits for it to make way, and both drive farther); else, if ``arc``'s robot
    stands where a step the running ones make ready starts, one that does not (the robot
    already there stays for that step)."""
    area, robots = _starts_at(arc), lanes.moves(arc)
    if area is None or len(robots) != 1 or any(stands.get(r) == area for r in robots):
        return arc
    twins = _idle_twins(graph, arc, lanes, running)
    at = {t.index: stands.get(next(iter(lanes.moves(t)))) for t in twins}
    there = [t for t in twins if at[t.index] == area]
    here = stands.get(next(iter(robots)))
    if there or not twins or here is None:
        return there[0] if there else arc
    after = graph.after_done(*running)
    coming = {_starts_at(after.arcs[a]) for node in after.solution_nodes()
              for a in node.achieved_by if after.is_ready(after.arcs[a])
              and not graph.is_ready(graph.arcs[a])}
    if here not in coming:
        return arc
    return next((t for t in twins if at[t.index] not in coming), arc)


def placed(graph: AndOrGraph, arc: HyperArc, lanes: Lanes, stands: Mapping[str, str],
           running: Sequence[HyperArc], paces: Mapping[str, float] | None = None
           ) -> HyperArc | None:
    """What to start for ``arc`` given where the robots stand: with nothing running, a
    ready step of the best solution that a robot standing where it starts can make goes
    first if ``arc``'s robot would have to drive (the solution's ready steps cost the same
    in any order); then the robot best placed for it (:func:`standing_twin`), unless one
    idle is much swifter (``paces``, :func:`swifter`). None: the step is left to a busy
    robot that would make it sooner after its running hyper-arc (:func:`sooner_after`)."""
    chosen = (_ready_in_place(graph, arc, lanes, stands) if not running else None) \
        or standing_twin(graph, arc, lanes, stands, running)
    chosen = swifter(graph, chosen, lanes, paces or {}, running)
    return None if sooner_after(graph, chosen, lanes, paces or {}, running) else chosen


def sooner_after(graph: AndOrGraph, arc: HyperArc, lanes: Lanes, paces: Mapping[str, float],
                 running: Sequence[HyperArc]) -> bool:
    """Whether a robot running a hyper-arc would make ``arc``'s step after it sooner, by its
    pace (its running hyper-arc's actions and the step's), than ``arc``'s robot would
    now by its own: a robot five times slower (behind a slow link) holds what it starts
    five times as long, the steriliser's chain with it."""
    robots = lanes.moves(arc)
    mine = paces.get(next(iter(robots))) if len(robots) == 1 else None
    if mine is None:
        return False
    steps = len(arc.actions)
    for other in running:
        for robot in lanes.moves(other):
            pace = paces.get(robot)
            if (pace is not None and pace * (len(other.actions) + steps) < mine * steps
                    and _twins(graph, arc, lanes, set(lanes.robots) - {robot})):
                return True
    return False


def _ready_in_place(graph: AndOrGraph, arc: HyperArc, lanes: Lanes, stands: Mapping[str, str]
                    ) -> HyperArc | None:
    """With nothing running, if ``arc``'s robot would have to drive: a ready step of the best
    solution that a robot standing where it starts can make (None: none)."""
    if _in_place(arc, lanes, stands):
        return None
    for node in graph.solution_nodes():
        step = graph.arcs[node.best] if node.best is not None else None
        if step is not None and step is not arc and graph.is_ready(step):
            twin = standing_twin(graph, step, lanes, stands, [])
            if _starts_at(twin) is not None and _in_place(twin, lanes, stands):
                return twin
    return None


def _in_place(arc: HyperArc, lanes: Lanes, stands: Mapping[str, str]) -> bool:
    """Whether ``arc``'s robot stands where its first drive goes (or it drives nowhere)."""
    area = _starts_at(arc)
    return area is None or any(stands.get(r) == area for r in lanes.moves(arc))


def place_of(arc: HyperArc, failed_action: int | None) -> str | None:
    """The place a hyper-arc found no room at: its failed action's ``at`` (None: unknown)."""
    if failed_action is None or not 0 <= failed_action < len(arc.actions):
        return None
    return arc.actions[failed_action].params.get("at")


def strike_twins(index: int, graph: AndOrGraph, arc: HyperArc, answer: ActionResult,
                 running: Iterable[HyperArc] = ()) -> list[Alternative]:
    """Strike out of ``graph`` (graph ``index`` of the network) the pending hyper-arcs,
    none of ``running``, that make ``arc``'s step (its parent, from its children) by the
    same actions of a robot alike, for whom the answer's verdict on ``arc`` holds as well
    (``answer.alike``: each such robot with its agents for ``arc``'s): they are never
    asked. The same actions from other children are another step (a sample picked from
    beside its container, or with the container set aside): asked as they come. What was
    struck, as alternatives."""
    taken = {a.index for a in running}
    struck: list[Alternative] = []
    for other in answer.alike:
        same = tuple(msgspec.structs.replace(a, agent=other.agents.get(a.agent, a.agent))
                     for a in arc.actions)
        for twin in (graph.arcs[a] for a in graph.nodes[arc.parent].achieved_by):
            if (twin.actions == same and twin.status is ArcStatus.PENDING
                    and (twin.children, twin.consumes) == (arc.children, arc.consumes)
                    and twin.index not in taken and twin.index != arc.index):
                detail = f"as for {arc.name}, on a robot alike"
                graph.mark_infeasible(twin, f"{answer.reason.value} ({detail})")
                struck.append(Alternative(index, twin.name, answer.reason.value, detail))
    return struck


def in_sent_order(requests: Sequence[tuple[ActionRequest, int]]
                   ) -> list[tuple[ActionRequest, int]]:
    """``requests`` (in publish order) as the planner sent them: each after those it names
    alongside (each went out on its own thread: two sent together publish in any order)."""
    ids = {request.request_id for request, _ in requests}
    placed: list[tuple[ActionRequest, int]] = []
    done: set[str] = set()
    waiting = list(requests)
    while waiting:  # none ready (a forged file's cycle): the first as published
        ready = next((i for i, (r, _) in enumerate(waiting)
                      if all(a not in ids or a in done for a in r.alongside)), 0)
        placed.append(waiting.pop(ready))
        done.add(placed[-1][0].request_id)
    return placed


class Dispatch:
    """Sends the planner's requests and hands back their answers one at a time.

    Live, each request runs on a thread of its own when ``concurrent`` (else at once, on
    the planner's), and answers are taken up as they come. ``replay``: the answers of a
    mission's earlier run, in the order they were taken up then; while they last, a request
    they answer is not sent again, and the next answer is theirs. ``sending`` sees each
    request that goes out, ``taken_up`` each live answer as the planner takes it up (the
    journal), both on the planner's thread."""

    def __init__(self, feasibility: Feasibility, concurrent: bool = False,
                 replay: Sequence[ActionResult] = (),
                 sending: Callable[[ActionRequest], None] | None = None,
                 taken_up: Callable[[ActionResult], None] | None = None) -> None:
        self._live = feasibility
        self._concurrent = concurrent
        self._replay = list(replay)
        self._replayed = 0
        self._sending, self._taken_up = sending, taken_up
        self._running: dict[str, ActionRequest] = {}
        self._answers: queue.Queue[tuple[ActionRequest, ActionResult | BaseException]] = (
            queue.Queue())
        #: Whether the last answer came from the replay (its status went out before).
        self.last_replayed = False

    def start(self, request: ActionRequest) -> None:
        self._running[request.request_id] = request
        if any(r.request_id == request.request_id for r in self._replay[self._replayed:]):
            return
        if self._sending is not None:
            self._sending(request)
        if not self._concurrent:
            self._answers.put((request, self._live.attempt(request)))
            return
        threading.Thread(target=self._attempt, args=(request,), daemon=True,
                         name=f"task_planner:{request.request_id}").start()

    def _attempt(self, request: ActionRequest) -> None:
        try:
            answer: ActionResult | BaseException = self._live.attempt(request)
        except BaseException as error:  # raised again on the planner's thread
            answer = error
        self._answers.put((request, answer))

    def finished(self) -> tuple[ActionRequest, ActionResult]:
        """The next answer to take up, with its request (waits for a live one: each
        ``Feasibility`` answers by its own deadline)."""
        if self._replayed < len(self._replay):
            result = self._replay[self._replayed]
            request = self._running.pop(result.request_id, None)
            if request is None:
                raise ValueError(f"the next answer replayed is to {result.request_id!r}, "
                                 "which this run has not asked (it asked "
                                 f"{', '.join(map(repr, self._running)) or 'nothing'}): "
                                 "the graph changed since?")
            self._replayed += 1
            self.last_replayed = True
            return request, result
        request, answer = self._answers.get()
        self._running.pop(request.request_id, None)
        if isinstance(answer, BaseException):
            raise answer
        self.last_replayed = False
        if self._taken_up is not None:
            self._taken_up(answer)
        return request, answer
