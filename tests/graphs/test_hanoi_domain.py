"""The symbolic Hanoi model, checked against breadth-first search on the whole state space."""

from __future__ import annotations

from collections import deque

import pytest

from eaog.graphs.domains import hanoi


def _bfs_distances(disks: int) -> dict[hanoi.Configuration, int]:
    """Exact distance of every configuration to the goal tower (the reference)."""
    goal: hanoi.Configuration = ((), (), tuple(range(disks, 0, -1)))
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        state = queue.popleft()
        for move in hanoi.candidates(state):
            nxt = hanoi.apply(state, move.disk, move.src, move.dst)
            if nxt not in dist:
                dist[nxt] = dist[state] + 1
                queue.append(nxt)
    assert len(dist) == 3**disks
    return dist


@pytest.mark.parametrize("disks", [1, 2, 3, 4, 5])
def test_remaining_moves_is_the_exact_distance_from_every_configuration(disks: int) -> None:
    for state, distance in _bfs_distances(disks).items():
        assert hanoi.remaining_moves(state) == distance, state


def test_candidates_are_legal_and_cheapest_first() -> None:
    state = hanoi.initial({"disks": 4})
    for _ in range(15):
        moves = hanoi.candidates(state)
        assert 1 <= len(moves) <= 3
        assert moves == sorted(moves, key=lambda m: m.cost_to_go)
        for m in moves:
            hanoi.apply(state, m.disk, m.src, m.dst)  # raises if illegal
        state = hanoi.apply(state, moves[0].disk, moves[0].src, moves[0].dst)
    assert hanoi.goal_reached(state)


def test_illegal_moves_are_refused() -> None:
    state = hanoi.initial({"disks": 3})
    with pytest.raises(ValueError, match="not on top"):
        hanoi.apply(state, 3, "A", "B")
    state = hanoi.apply(state, 1, "A", "B")
    with pytest.raises(ValueError, match="smaller disk"):
        hanoi.apply(state, 2, "A", "B")


def test_put_back_lowers_the_top_disk_onto_its_own_rod_and_changes_nothing() -> None:
    domain = hanoi.HanoiDomain()
    config = hanoi.apply(hanoi.initial({"disks": 3}), 1, "A", "C")
    state = hanoi.HanoiState(config)
    back = domain.put_back(state, {"disk": "2", "src": "A", "dst": "B"})
    assert back is not None and (back.disk, back.src, back.dst) == (2, "A", "A")
    assert back.cost_to_go == 1 + hanoi.remaining_moves(config)
    assert domain.advance(state, back) == state
    # Only a top disk can have been lifted, and a binding without the rod names no place.
    assert domain.put_back(state, {"disk": "3", "src": "A"}) is None
    assert domain.put_back(state, {"disk": "2"}) is None


def _with_unseated(disks: int) -> list[hanoi.HanoiState]:
    states = []
    for state in _bfs_distances(disks):
        for mask in range(1 << disks):
            states.append(hanoi.HanoiState(state, frozenset(
                d for d in range(1, disks + 1) if mask >> (d - 1) & 1)))
    return states


@pytest.mark.parametrize("disks", [1, 2, 3, 4, 5])
def test_remaining_moves_with_unseated_disks_is_the_exact_distance(disks: int) -> None:
    """Disks pushed off their rod's axis must each be moved (a move, or a re-seat of a top
    disk) before the tower counts: the closed form agrees with breadth-first search over
    every configuration and every set of unseated disks (3^N * 2^N states)."""
    domain = hanoi.HanoiDomain()
    states = _with_unseated(disks)
    parents: dict[hanoi.HanoiState, list[hanoi.HanoiState]] = {s: [] for s in states}
    for state in states:
        for stage in domain.candidates(state):
            parents[domain.advance(state, stage)].append(state)
    goal = hanoi.HanoiState(((), (), tuple(range(disks, 0, -1))))
    distance = {goal: 0}
    queue = deque([goal])
    while queue:
        state = queue.popleft()
        for parent in parents[state]:
            if parent not in distance:
                distance[parent] = distance[state] + 1
                queue.append(parent)
    assert len(distance) == len(states)  # every state can be mended
    for state, steps in distance.items():
        assert hanoi.remaining_moves(state.config, unseated=state.unseated) == steps, state


def test_a_top_disk_off_its_axis_is_reseated_and_one_under_others_uncovered_first() -> None:
    domain = hanoi.HanoiDomain()
    done = hanoi.HanoiState(((), (), (3, 2, 1)))
    top = domain.observe(done, {"disk1": "rodC"})
    assert not domain.goal_reached(top) and domain.goal_reached(done)
    first = domain.candidates(top)[0]
    assert isinstance(first, hanoi.Reseat)
    assert first.binding == {"object": "disk1", "place": "rodC", "seen_at": "rodC"}
    assert first.recovers == "disk" and domain.advance(top, first) == done
    under = domain.observe(done, {"disk3": "rodC"})
    # 1 and 2 off to A and B, the re-seat, 2 and 1 back: five stages.
    assert domain.candidates(under)[0].cost_to_go == 5
    assert not any(isinstance(s, hanoi.Reseat) for s in domain.candidates(under))
    # A disk that moves on anyway costs nothing more; a name that is no disk is ignored.
    start = domain.initial({"disks": 3})
    assert domain.observe(start, {"disk3": "rodA", "table": "floor"}).unseated == {3}
    assert domain.candidates(domain.observe(start, {"disk3": "rodA"}))[0].cost_to_go == 7
