"""AO*-style Graph Net Search on hand-made graphs, and incremental revision checked against
a full recomputation on random graphs."""

from __future__ import annotations

import math
import random

import pytest

from eaog.graphs.model import INF, AndOrGraph, ArcData, ArcStatus, GraphError, NodeData
from eaog.protocol.messages import Action, ActionKind


def _act(agent: str = "right_arm") -> tuple[Action, ...]:
    return (Action(ActionKind.PICK, agent, {"object": "o", "at": "p"}),)


def _graph(arcs: list[tuple[str, str, tuple[str, ...], float]], leaves: tuple[str, ...],
           root: str = "goal", consumes: dict[str, tuple[str, ...]] | None = None) -> AndOrGraph:
    names = dict.fromkeys([*leaves, *(a[1] for a in arcs), *(c for a in arcs for c in a[2])])
    nodes = [NodeData(n, leaf=n in leaves) for n in names]
    data = [ArcData(name, parent, children, _act(), cost,
                    consumes=(consumes or {}).get(name, ()))
            for name, parent, children, cost in arcs]
    return AndOrGraph(nodes, root, data, holds=leaves)


def test_or_picks_the_cheapest_alternative_and_and_needs_all_children() -> None:
    g = _graph([("cheap", "goal", ("a", "b"), 1), ("dear", "goal", ("c",), 5),
                ("make_a", "a", ("x",), 1), ("make_b", "b", ("x",), 1), ("make_c", "c", ("x",), 1)],
               leaves=("x",))
    assert g.nodes[g.root].cost == 3  # 1 + (1 + 1): both children of the AND are paid for
    first = g.next_optimal()
    assert first is not None and first.name in {"make_a", "make_b"}
    g.mark_done(first)
    second = g.next_optimal()
    assert second is not None and second.name in {"make_a", "make_b"} - {first.name}
    g.mark_done(second)
    last = g.next_optimal()
    assert last is not None and last.name == "cheap"
    g.mark_done(last)
    assert g.goal_reached and g.next_optimal() is None


def test_infeasible_arc_turns_search_to_the_alternative_then_to_failure() -> None:
    g = _graph([("right", "goal", ("x",), 1), ("left", "goal", ("x",), 2)], leaves=("x",))
    arc = g.next_optimal()
    assert arc is not None and arc.name == "right"
    g.mark_infeasible(arc, "no_path")
    arc = g.next_optimal()
    assert arc is not None and arc.name == "left"
    assert g.nodes[g.root].cost == 2
    g.mark_infeasible(arc, "no_ik")
    assert g.next_optimal() is None and not g.solvable and not g.goal_reached


def test_a_deferred_arc_waits_for_progress_and_stays_in_the_solution() -> None:
    """A receptacle full now (``no_room``): the hyper-arc is put off, search turns to the
    other ready ones, and it is ready again once one of them is done; with only deferred
    ones left nothing is ready, and the graph reaches its failure."""
    g = _graph([("in1", "a", ("x",), 1), ("in2", "b", ("x",), 2), ("out1", "c", ("a",), 3),
                ("done", "goal", ("b", "c"), 0)], leaves=("x",))
    first = g.next_optimal()
    assert first is not None and first.name == "in1"
    g.mark_done(first)
    full = g.next_optimal()
    assert full is not None and full.name == "in2"
    g.defer(full, "no_room (full)")
    assert g.solvable and g.nodes[g.root].cost < INF  # still the way to the goal
    freeing = g.next_optimal()
    assert freeing is not None and freeing.name == "out1"
    g.mark_done(freeing)
    again = g.next_optimal()
    assert again is not None and again.name == "in2"
    g.defer(again, "no_room (full)")
    assert g.next_optimal() is None and g.solvable and not g.goal_reached
    g.fail_deferred()
    assert not g.solvable and again.status is ArcStatus.INFEASIBLE


def test_a_deferred_arc_waits_for_something_taken_from_its_place() -> None:
    """Put off for room at a place, a hyper-arc is asked again when one that picks from
    that place is done, not after every success (that would make planning grow with the
    square of a task's size); when nothing else can run, once more if the world changed
    elsewhere since; then it fails."""
    def arc(name: str, parent: str, children: tuple[str, ...], kind: ActionKind, at: str,
            cost: float) -> ArcData:
        return ArcData(name, parent, children,
                       (Action(kind, "right_arm", {"object": name, "at": at}),), cost)

    names = ["x", "in", "elsewhere", "out", "goal"]
    nodes = [NodeData(n, leaf=n == "x") for n in names]
    g = AndOrGraph(nodes, "goal", [
        arc("put", "in", ("x",), ActionKind.PLACE, "box", 1),
        arc("shelf", "elsewhere", ("x",), ActionKind.PICK, "shelf", 2),
        arc("take", "out", ("elsewhere",), ActionKind.PICK, "box", 3),
        ArcData("done", "goal", ("in", "out"), (), 0)], holds=("x",))
    put = g.next_optimal()
    assert put is not None and put.name == "put"
    g.defer(put, "no_room (box is full)", "box")
    shelf = g.next_optimal()
    assert shelf is not None and shelf.name == "shelf"
    g.mark_done(shelf)  # took nothing from the box
    take = g.next_optimal()
    assert take is not None and take.name == "take" and not g.is_ready(put)
    g.mark_done(take)  # took something from the box
    assert g.next_optimal() is put and g.is_ready(put)

    g = AndOrGraph(nodes, "goal", [
        arc("put", "in", ("x",), ActionKind.PLACE, "box", 1),
        arc("shelf", "out", ("x",), ActionKind.PICK, "shelf", 2),
        ArcData("done", "goal", ("in", "out"), (), 0)], holds=("x",))
    put = g.next_optimal()
    assert put is not None
    g.defer(put, "no_room (box is full)", "box")
    shelf = g.next_optimal()
    assert shelf is not None and shelf.name == "shelf"
    g.mark_done(shelf)
    assert g.next_optimal() is None and g.retry_stale() and g.next_optimal() is put
    g.defer(put, "no_room (box is full)", "box")
    assert g.next_optimal() is None and not g.retry_stale()
    g.fail_deferred()
    assert not g.solvable and put.status is ArcStatus.INFEASIBLE


def test_an_alternative_that_can_run_comes_before_a_deferred_arc() -> None:
    g = _graph([("right", "goal", ("x",), 1), ("left", "goal", ("x",), 2)], leaves=("x",))
    right = g.next_optimal()
    assert right is not None and right.name == "right"
    g.defer(right, "no_room (nothing within the right arm's reach)")
    left = g.next_optimal()
    assert left is not None and left.name == "left"


def test_feasible_states_are_the_ready_arcs_of_any_solution() -> None:
    g = _graph([("via_a", "goal", ("a",), 1), ("via_b", "goal", ("b",), 1),
                ("make_a", "a", ("x",), 1), ("make_b", "b", ("y",), 1)], leaves=("x",))
    assert [a.name for a in g.next_feasible()] == ["make_a"]  # y does not hold: b not ready


def test_consumed_child_stops_holding_and_closes_its_other_uses() -> None:
    # A disk picked by the right arm cannot also be picked by the left one.
    g = _graph([("pick_r", "held_r", ("free",), 1), ("pick_l", "held_l", ("free",), 1),
                ("place_r", "goal", ("held_r",), 5), ("place_l", "goal", ("held_l",), 1),
                ("pass", "held_l2", ("held_r",), 1), ("place_l2", "goal", ("held_l2",), 1)],
               leaves=("free",), consumes={"pick_r": ("free",), "pick_l": ("free",),
                                           "pass": ("held_r",)})
    g.mark_done(g.arc("pick_r"))
    assert not g.nodes[g.by_name["free"]].holds
    assert math.isinf(g.nodes[g.by_name["held_l"]].cost)
    arc = g.next_optimal()
    assert arc is not None and arc.name == "pass"  # 1 + 1 beats place_r's 5


def test_cycles_and_bad_references_are_rejected() -> None:
    with pytest.raises(GraphError, match="cycle"):
        _graph([("ab", "a", ("b",), 1), ("ba", "b", ("a",), 1), ("g", "goal", ("a",), 1)],
               leaves=())
    with pytest.raises(GraphError, match="unknown node"):
        AndOrGraph([NodeData("goal")], "goal", [ArcData("x", "goal", ("ghost",), _act())])
    with pytest.raises(GraphError, match="negative cost"):
        _graph([("x", "goal", ("a",), -1)], leaves=("a",))


def test_marking_an_arc_that_is_not_ready_is_an_error() -> None:
    g = _graph([("g", "goal", ("a",), 1), ("make_a", "a", ("x",), 1)], leaves=("x",))
    with pytest.raises(GraphError, match="not ready"):
        g.mark_done(g.arc("g"))


def _random_dag(rng: random.Random, size: int) -> AndOrGraph:
    """Nodes 0..size-1; node i is achieved only from nodes below it, so it is acyclic."""
    leaves = tuple(f"n{i}" for i in range(max(2, size // 5)))
    arcs = []
    for i in range(len(leaves), size):
        for k in range(rng.randint(1, 3)):
            children = tuple(f"n{c}" for c in rng.sample(range(i), rng.randint(1, min(3, i))))
            arcs.append((f"a{i}_{k}", f"n{i}", children, float(rng.randint(0, 9))))
    return _graph(arcs, leaves, root=f"n{size - 1}")


def _full_costs(g: AndOrGraph) -> list[float]:
    """The reference: every node recomputed bottom-up from scratch."""
    cost: dict[int, float] = {}
    for node in sorted(g.nodes, key=lambda n: n.rank):
        if node.holds:
            cost[node.index] = 0.0
            continue
        best = INF
        for a in node.achieved_by:
            arc = g.arcs[a]
            if arc.status is ArcStatus.PENDING:
                best = min(best, arc.cost + sum(cost[c] for c in arc.children))
        cost[node.index] = best
    return [cost[n.index] for n in g.nodes]


def test_incremental_revision_matches_full_recomputation(rng: random.Random) -> None:
    for _ in range(30):
        g = _random_dag(rng, rng.randint(5, 60))
        for _step in range(40):
            arc = g.next_optimal()
            if arc is None:
                break
            revised = (g.mark_done(arc) if rng.random() < 0.6
                       else g.mark_infeasible(arc, "injected"))
            assert revised <= len(g.nodes)
            assert [n.cost for n in g.nodes] == _full_costs(g)
        # The search either finished or proved the root unreachable.
        assert g.goal_reached or g.solvable == (g.nodes[g.root].cost < INF)
