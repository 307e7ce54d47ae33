"""AND/OR graphs (paper, Definition 5) with incremental AO*-style Graph Net Search.

Nodes are world states; a hyper-arc joins a set of child nodes (AND: all must hold) to one
parent and carries an ordered action sequence; several hyper-arcs into one parent are OR
alternatives. The root is the goal and true leaves are the initial state.

Search keeps, for every node, ``cost`` = the cheapest cost of making it hold from what holds
now (0 if it holds; the best hyper-arc's cost plus its children's costs otherwise; infinite
if impossible) and its ``best`` hyper-arc. A change (a state reached, an action found
infeasible) revises costs upwards only as far as they change, visiting nodes in topological
order, so one update costs at most the size of the graph and usually far less. Prior art
enumerates every solution path, which is exponential in the number of OR branches.
"""

from __future__ import annotations

import copy
import enum
import heapq
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from eaog.protocol.messages import Action, ActionKind

INF = math.inf


class ArcStatus(enum.Enum):
    PENDING = "pending"
    DONE = "done"
    INFEASIBLE = "infeasible"


@dataclass
class Node:
    """A world state. ``doc`` is the expert-readable sentence from the graph file."""

    index: int
    name: str
    doc: str = ""
    leaf: bool = False
    holds: bool = False
    cost: float = INF
    best: int | None = None
    rank: int = 0
    feeds: list[int] = field(default_factory=list)  # arcs that need this node as a child
    achieved_by: list[int] = field(default_factory=list)  # arcs whose parent is this node


@dataclass
class HyperArc:
    """Achieves ``parent`` from ``children`` (all of them) by running ``actions`` in order."""

    index: int
    name: str
    parent: int
    children: tuple[int, ...]
    actions: tuple[Action, ...]
    cost: float
    doc: str = ""
    consumes: tuple[int, ...] = ()
    status: ArcStatus = ArcStatus.PENDING
    reason: str = ""

    @property
    def agents(self) -> tuple[str, ...]:
        """The agents of the action sequence, each once, in order of first appearance."""
        return tuple(dict.fromkeys(a.agent for a in self.actions))


@dataclass(frozen=True)
class NodeData:
    """A node as a graph file describes it, before search state is attached."""

    name: str
    doc: str = ""
    leaf: bool = False


@dataclass(frozen=True)
class ArcData:
    """A hyper-arc as a graph file describes it. ``consumes`` are children that stop holding
    once the arc is done (a disk picked from a rod is no longer on it)."""

    name: str
    parent: str
    children: tuple[str, ...]
    actions: tuple[Action, ...]
    cost: float = 1.0
    doc: str = ""
    consumes: tuple[str, ...] = ()


class GraphError(ValueError):
    """The graph's structure is not a valid AND/OR graph."""


class AndOrGraph:
    """One instantiated AND/OR graph with its search state."""

    def __init__(self, nodes: Sequence[NodeData], root: str, arcs: Sequence[ArcData],
                 holds: Iterable[str] = ()) -> None:
        """``holds`` are the names of the states true now: the leaves' initial conditions,
        or the states carried over from an earlier graph of the network."""
        self.nodes: list[Node] = []
        self.by_name: dict[str, int] = {}
        #: Hyper-arcs put off for want of room (:meth:`defer`), each with the place it
        #: waits for (None: any progress); and those put off while the world changed
        #: elsewhere (asked again when nothing else can run: :meth:`retry_stale`).
        self.deferred: dict[int, str | None] = {}
        self.stale: set[int] = set()
        for data in nodes:
            if data.name in self.by_name:
                raise GraphError(f"duplicate node {data.name!r}")
            self.by_name[data.name] = len(self.nodes)
            self.nodes.append(Node(len(self.nodes), data.name, data.doc, data.leaf))
        self.arcs: list[HyperArc] = []
        for spec in arcs:
            if spec.cost < 0:
                raise GraphError(f"hyper-arc {spec.name!r} has negative cost {spec.cost}")
            arc = HyperArc(len(self.arcs), spec.name, self._index(spec.parent),
                           tuple(self._index(c) for c in spec.children), spec.actions,
                           spec.cost, spec.doc, tuple(self._index(c) for c in spec.consumes))
            if not arc.children:
                raise GraphError(f"hyper-arc {spec.name!r} has no children")
            if arc.parent in arc.children:
                raise GraphError(f"hyper-arc {spec.name!r} has its parent among its children")
            if not set(arc.consumes) <= set(arc.children):
                raise GraphError(f"hyper-arc {spec.name!r} consumes a node it does not need")
            self.arcs.append(arc)
            self.nodes[arc.parent].achieved_by.append(arc.index)
            for child in arc.children:
                self.nodes[child].feeds.append(arc.index)
        self.root = self._index(root)
        self._rank_topologically()
        for name in holds:
            self.nodes[self._index(name)].holds = True
        self._recompute_all()

    def _index(self, name: str) -> int:
        try:
            return self.by_name[name]
        except KeyError:
            raise GraphError(f"unknown node {name!r}") from None

    def _rank_topologically(self) -> None:
        """Rank nodes so every child ranks below its parents; reject cycles (Kahn)."""
        pending = [len({c for a in n.achieved_by for c in self.arcs[a].children})
                   for n in self.nodes]
        ready = [n.index for n in self.nodes if pending[n.index] == 0]
        order: list[int] = []
        while ready:
            index = ready.pop()
            order.append(index)
            for parent in {self.arcs[a].parent for a in self.nodes[index].feeds}:
                pending[parent] -= 1
                if pending[parent] == 0:
                    ready.append(parent)
        if len(order) != len(self.nodes):
            cyclic = sorted(self.nodes[i].name for i in range(len(self.nodes)) if pending[i])
            raise GraphError(f"cycle through {', '.join(cyclic)}")
        for rank, index in enumerate(order):
            self.nodes[index].rank = rank

    # --- cost revision ----------------------------------------------------------------------

    def _arc_cost(self, arc: HyperArc) -> float:
        if arc.status is not ArcStatus.PENDING:  # infeasible, or done and not repeatable
            return INF
        return arc.cost + sum(self.nodes[c].cost for c in arc.children)

    def _revise(self, node: Node) -> bool:
        """Recompute one node from its hyper-arcs; return whether its cost or best changed."""
        if node.holds:
            cost, best = 0.0, node.best
        else:
            # The cheapest hyper-arc, one that is not put off before one that is.
            cost, best, waits = INF, None, True
            for a in node.achieved_by:
                c = self._arc_cost(self.arcs[a])
                deferred = a in self.deferred
                if c < INF and (waits, cost) > (deferred, c):
                    cost, best, waits = c, a, deferred
        changed = cost != node.cost or best != node.best
        node.cost, node.best = cost, best
        return changed

    def _recompute_all(self) -> None:
        for node in sorted(self.nodes, key=lambda n: n.rank):
            self._revise(node)

    def _propagate(self, start: Iterable[int]) -> int:
        """Revise ``start`` nodes and, while anything changes, their ancestors, lowest rank
        first so each node is revised after all of its changed descendants. Returns how
        many nodes were revised (the work done, for the linear-cost claim)."""
        heap = [(self.nodes[i].rank, i) for i in set(start)]
        heapq.heapify(heap)
        queued = {i for _, i in heap}
        revised = 0
        while heap:
            _, index = heapq.heappop(heap)
            queued.discard(index)
            revised += 1
            if self._revise(self.nodes[index]):
                for a in self.nodes[index].feeds:
                    parent = self.arcs[a].parent
                    if parent not in queued:
                        queued.add(parent)
                        heapq.heappush(heap, (self.nodes[parent].rank, parent))
        return revised

    # --- the search interface (Algorithm 1) -------------------------------------------------

    @property
    def goal_reached(self) -> bool:
        return self.nodes[self.root].holds

    @property
    def solvable(self) -> bool:
        """Whether some combination of pending hyper-arcs can still reach the root."""
        return self.nodes[self.root].cost < INF

    def is_ready(self, arc: HyperArc) -> bool:
        """A hyper-arc can run now: pending, every child holds, and its parent does not."""
        return (arc.status is ArcStatus.PENDING and arc.index not in self.deferred
                and not self.nodes[arc.parent].holds
                and all(self.nodes[c].holds for c in arc.children))

    def next_feasible(self) -> list[HyperArc]:
        """NextFeasibleStates: every hyper-arc that can run now, in any solution."""
        return [a for a in self.arcs if self.is_ready(a)]

    def next_optimal(self) -> HyperArc | None:
        """NextOptimalState: the cheapest ready hyper-arc of the best solution graph below
        the root, or None when the root holds or cannot be reached any more."""
        if self.goal_reached or not self.solvable:
            return None
        best: HyperArc | None = None
        stack = [self.root]
        seen: set[int] = set()
        while stack:
            index = stack.pop()
            if index in seen:
                continue
            seen.add(index)
            node = self.nodes[index]
            if node.holds or node.best is None:
                continue
            arc = self.arcs[node.best]
            if self.is_ready(arc):
                if best is None or (arc.cost, arc.index) < (best.cost, best.index):
                    best = arc
            else:
                stack.extend(c for c in arc.children if not self.nodes[c].holds)
        return best

    def mark_done(self, arc: HyperArc) -> int:
        """The arc's actions were executed: its parent state now holds."""
        if not self.is_ready(arc):
            raise GraphError(f"hyper-arc {arc.name!r} is not ready to be marked done")
        arc.status = ArcStatus.DONE
        # What waited for room where this arc took something from may run now; asking the
        # others after every success would make a task's planning grow with its square.
        freed = {a.params.get("at") for a in arc.actions if a.kind is ActionKind.PICK}
        released = [a for a, place in self.deferred.items() if place is None or place in freed]
        for a in released:
            del self.deferred[a]
            self.stale.discard(a)
        self.stale.update(self.deferred)
        waiting = [self.arcs[a].parent for a in released]
        parent = self.nodes[arc.parent]
        parent.holds = True
        parent.best = arc.index
        for consumed in arc.consumes:
            self.nodes[consumed].holds = False
        return self._propagate([arc.parent, *arc.consumes, *waiting])

    def after_done(self, *arcs: HyperArc) -> AndOrGraph:
        """A copy of this graph with ``arcs`` done (this one unchanged): where search goes
        if they succeed, so the next request can be named before the answer comes, and a
        hyper-arc chosen to run beside running ones."""
        after = copy.deepcopy(self)
        for arc in arcs:
            after.mark_done(after.arcs[arc.index])
        return after

    def arc_cost(self, arc: HyperArc) -> float:
        """What reaching ``arc``'s parent through it costs from here (INF: not pending)."""
        return self._arc_cost(arc)

    def solution_nodes(self) -> list[Node]:
        """The nodes of the best solution graph below the root that do not hold yet (those
        :meth:`next_optimal` walks), the root first."""
        nodes: list[Node] = []
        stack, seen = [self.root], set()
        while stack:
            index = stack.pop()
            node = self.nodes[index]
            if index in seen or node.holds or node.best is None:
                continue
            seen.add(index)
            nodes.append(node)
            stack.extend(c for c in self.arcs[node.best].children if not self.nodes[c].holds)
        return nodes

    def after_infeasible(self, arc: HyperArc) -> AndOrGraph:
        """A copy of this graph with ``arc`` struck out: where search turns if it is
        vetoed or found infeasible (this one unchanged)."""
        after = copy.deepcopy(self)
        after.mark_infeasible(after.arcs[arc.index], "named ahead")
        return after

    def turns_to(self, arc: HyperArc) -> list[str]:
        """The hyper-arcs search turns to, in order, should ``arc`` be struck out (what an
        operator asked to veto it is told)."""
        ahead = self.after_infeasible(arc)
        names: list[str] = []
        while (following := ahead.next_optimal()) is not None:
            names.append(following.name)
            ahead.mark_infeasible(following, "named ahead")
        return names

    def defer(self, arc: HyperArc, reason: str, place: str | None = None) -> None:
        """``arc`` cannot run in the world as it is now, but may once another hyper-arc has
        changed it (``place`` full until something is taken out of it): it stays in the
        solution (after its alternatives that are not put off), and search turns to the
        other ready hyper-arcs until one that picks something from ``place`` is done (any
        one, without a place). When only deferred ones are left, none is ready:
        :meth:`retry_stale`, then :meth:`fail_deferred`."""
        arc.reason = reason
        self.deferred[arc.index] = place
        self.stale.discard(arc.index)
        self._propagate([arc.parent])  # an alternative that can run now comes first

    def retry_stale(self) -> bool:
        """Make ready again the deferred hyper-arcs put off before the world last changed
        (elsewhere than at their place, but a change all the same); False: there were none,
        nothing has changed for those that wait."""
        if not self.stale:
            return False
        for index in self.stale:
            del self.deferred[index]
        waiting = [self.arcs[a].parent for a in self.stale]
        self.stale.clear()
        self._propagate(waiting)
        return True

    def fail_deferred(self) -> None:
        """Nothing left can change the world for the deferred hyper-arcs: they fail."""
        for index in sorted(self.deferred):
            del self.deferred[index]
            self.mark_infeasible(self.arcs[index], self.arcs[index].reason)
        self.stale.clear()

    def mark_infeasible(self, arc: HyperArc, reason: str) -> int:
        """An action of ``arc`` cannot be carried out: search turns to the alternatives."""
        arc.status = ArcStatus.INFEASIBLE
        arc.reason = reason
        return self._propagate([arc.parent])

    def holding(self) -> list[str]:
        """Names of the states that hold now."""
        return [n.name for n in self.nodes if n.holds]

    def arc(self, name: str) -> HyperArc:
        for arc in self.arcs:
            if arc.name == name:
                return arc
        raise GraphError(f"unknown hyper-arc {name!r}")
