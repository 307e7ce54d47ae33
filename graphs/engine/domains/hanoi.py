"""The symbolic Tower of Hanoi: configurations, legal moves, and the distance to the goal.

A configuration lists, for rods A, B and C, their disks bottom to top (1 = smallest). The
task planner asks for the candidate moves of a configuration, cheapest first, and makes one
augmented graph per move; the cost of a move is one plus the number of moves that remain
after it, computed exactly in O(N) (the distance from any legal configuration to a perfect
tower), so taking the first candidate every time gives the optimal 2^N - 1 moves.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

RODS = ("A", "B", "C")
START, TARGET = "A", "C"

Configuration = tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]


@dataclass(frozen=True)
class Move:
    disk: int
    src: str
    dst: str
    cost_to_go: int

    @property
    def binding(self) -> dict[str, str]:
        return {"disk": str(self.disk), "src": self.src, "dst": self.dst}

    @property
    def key(self) -> tuple[int, str, str]:
        return (self.disk, self.src, self.dst)


def tower_on(rod: str, disks: int) -> dict[str, list[int]]:
    """Every rod's disks, bottom to top, with the whole tower on ``rod``: the start
    (``START``) and the goal (``TARGET``) of the task, in one place."""
    return {r: list(range(disks, 0, -1)) if r == rod else [] for r in RODS}


def initial(params: Mapping[str, int]) -> Configuration:
    a, b, c = (tuple(stack) for stack in tower_on(START, params["disks"]).values())
    return (a, b, c)


def goal_reached(state: Configuration) -> bool:
    return not state[0] and not state[1]


def _rod_of(state: Configuration) -> dict[int, str]:
    return {disk: RODS[r] for r, stack in enumerate(state) for disk in stack}


def remaining_moves(state: Configuration, target: str = TARGET) -> int:
    """Fewest moves that gather every disk on ``target``: walking from the largest disk
    down, a disk off the current target costs 2^(k-1) and sends the smaller disks to the
    third rod."""
    where = _rod_of(state)
    total = 0
    for disk in sorted(where, reverse=True):
        if where[disk] != target:
            total += 1 << (disk - 1)
            target = next(r for r in RODS if r not in (where[disk], target))
    return total


def apply(state: Configuration, disk: int, src: str, dst: str) -> Configuration:
    """The configuration after a legal move (``dst == src``: a disk put back where it was
    lifted from); raises ValueError on an illegal one."""
    stacks = [list(s) for s in state]
    s, d = RODS.index(src), RODS.index(dst)
    if not stacks[s] or stacks[s][-1] != disk:
        raise ValueError(f"disk {disk} is not on top of rod {src}")
    if s == d:
        return state
    if stacks[d] and stacks[d][-1] < disk:
        raise ValueError(f"disk {disk} cannot go on the smaller disk {stacks[d][-1]}")
    stacks[d].append(stacks[s].pop())
    return (tuple(stacks[0]), tuple(stacks[1]), tuple(stacks[2]))


def candidates(state: Configuration) -> list[Move]:
    """Every legal move, cheapest total first (ties: smaller disk, then rod order)."""
    moves = []
    for s, src in enumerate(RODS):
        if not state[s]:
            continue
        disk = state[s][-1]
        for d, dst in enumerate(RODS):
            if d != s and (not state[d] or state[d][-1] > disk):
                after = apply(state, disk, src, dst)
                moves.append(Move(disk, src, dst, 1 + remaining_moves(after)))
    return sorted(moves, key=lambda m: (m.cost_to_go, m.disk, m.src, m.dst))


class HanoiDomain:
    """The hanoi state model in the shape the task planner drives (see ``StagedDomain``)."""

    name = "hanoi"

    def initial(self, params: Mapping[str, int]) -> Configuration:
        return initial(params)

    def goal_reached(self, state: Configuration) -> bool:
        return goal_reached(state)

    def candidates(self, state: Configuration) -> list[Move]:
        return candidates(state)

    def put_back(self, state: Configuration, binding: Mapping[str, str]) -> Move | None:
        """The stage that lowers a lifted disk back onto its own rod (``dst = src``), for
        a disk that was picked and then could be neither placed nor handed over: the state
        stays as it was, at the cost of one move."""
        if "disk" not in binding or "src" not in binding:
            return None
        disk, src = int(binding["disk"]), binding["src"]
        stack = state[RODS.index(src)]
        if not stack or stack[-1] != disk:
            return None
        return Move(disk, src, src, 1 + remaining_moves(state))

    def advance(self, state: Configuration, stage: Move) -> Configuration:
        return apply(state, stage.disk, stage.src, stage.dst)

    def describe(self, state: Configuration) -> str:
        return " ".join(f"{rod}:{list(stack)}" for rod, stack in zip(RODS, state, strict=True))

    def example_stages(self, params: Mapping[str, int]) -> list[Move]:
        """Stages a checker instantiates to validate the template: the first move."""
        return candidates(initial(params))[:1]

    def optimal_depth(self, params: Mapping[str, int]) -> int:
        """Graphs in a failure-free network: one per move of the optimal plan, 2^N - 1."""
        return remaining_moves(initial(params))

    def summarise(self, binding: Mapping[str, str], agents: list[str]) -> dict[str, object]:
        """One entry of the report's ``moves``: ``{disk, from, to, agents}``."""
        return {"disk": int(binding["disk"]), "from": binding["src"], "to": binding["dst"],
                "agents": agents}
