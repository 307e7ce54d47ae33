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
    state = hanoi.apply(hanoi.initial({"disks": 3}), 1, "A", "C")
    back = domain.put_back(state, {"disk": "2", "src": "A", "dst": "B"})
    assert back is not None and (back.disk, back.src, back.dst) == (2, "A", "A")
    assert back.cost_to_go == 1 + hanoi.remaining_moves(state)
    assert domain.advance(state, back) == state
    # Only a top disk can have been lifted, and a binding without the rod names no place.
    assert domain.put_back(state, {"disk": "3", "src": "A"}) is None
    assert domain.put_back(state, {"disk": "2"}) is None
