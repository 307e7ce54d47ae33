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
    #: A move of the task's own graph, not a recovery (see ``Reseat``).
    recovers = None

    @property
    def binding(self) -> dict[str, str]:
        return {"disk": str(self.disk), "src": self.src, "dst": self.dst}

    @property
    def key(self) -> tuple[int, str, str]:
        return (self.disk, self.src, self.dst)


@dataclass(frozen=True)
class Reseat:
    """A recovery stage: the top disk of ``rod``, seen off the rod's axis, lifted from where
    it is and lowered back onto the rod, centred (the graph's ``[[recovery]]`` hyper-arcs
    for a disk)."""

    disk: int
    rod: str
    cost_to_go: int
    recovers = "disk"

    @property
    def binding(self) -> dict[str, str]:
        rod = f"rod{self.rod}"
        return {"object": f"disk{self.disk}", "place": rod, "seen_at": rod}

    @property
    def key(self) -> tuple[str, int, str]:
        return ("reseat", self.disk, self.rod)


@dataclass(frozen=True)
class HanoiState:
    """What the task planner knows of the tower: the configuration, and the disks seen off
    their rod's axis (threaded on it, but no tower can stand straight on them)."""

    config: Configuration
    unseated: frozenset[int] = frozenset()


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


def remaining_moves(state: Configuration, target: str = TARGET,
                    unseated: frozenset[int] = frozenset()) -> int:
    """Fewest moves that gather every disk on ``target``, each seated on its rod's axis
    (``unseated``: disks pushed off it, re-seated by a move of their own): walking from the
    largest disk down, a disk off the current target costs 2^(k-1) and sends the smaller
    disks to the third rod; an unseated disk on the target costs the same, the smaller
    disks going to the cheaper of the two other rods while it is re-seated."""
    where = _rod_of(state)
    return _gather(sorted(where, reverse=True), where, target, unseated)


def _gather(disks: list[int], where: dict[int, str], target: str,
            unseated: frozenset[int]) -> int:
    """``remaining_moves`` for ``disks`` (largest first). Once a larger disk moves, the
    smaller ones move on after it as a whole tower, which seats them all: from there,
    seating does not count."""
    total = 0
    for k, disk in enumerate(disks):
        if where[disk] == target and disk not in unseated:
            continue
        if where[disk] != target:
            total += 1 << (disk - 1)
            target = _third(where[disk], target)
            unseated = frozenset()
            continue
        # Unseated on the target: re-seated once nothing smaller is on the target.
        rest = disks[k + 1:]
        if not rest:
            return total + 1
        if where[rest[0]] != target:  # the next disk moves onto it anyway: seat it first
            return total + 1 + _gather(rest, where, target, frozenset())
        # The next disk rests on it: off to another rod (the smaller ones on the third),
        # the re-seat, and back; then the smaller ones follow as a tower.
        return total + 2 + (1 << (rest[0] - 1)) + min(
            _gather(rest[1:], where, _third(other, target), frozenset())
            for other in RODS if other != target)
    return total


def _third(a: str, b: str) -> str:
    return next(r for r in RODS if r not in (a, b))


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


def _stages(state: HanoiState) -> list[Move | Reseat]:
    """The legal moves and the re-seats of unseated top disks, cheapest total first."""
    out: list[Move | Reseat] = []
    for move in candidates(state.config):
        after = advance(state, move)
        out.append(Move(move.disk, move.src, move.dst,
                        1 + remaining_moves(after.config, unseated=after.unseated)))
    for r, rod in enumerate(RODS):
        stack = state.config[r]
        if stack and stack[-1] in state.unseated:
            after = HanoiState(state.config, state.unseated - {stack[-1]})
            out.append(Reseat(stack[-1], rod, 1 + remaining_moves(after.config,
                                                                  unseated=after.unseated)))
    return sorted(out, key=lambda m: (m.cost_to_go, isinstance(m, Reseat), m.disk,
                                      m.src if isinstance(m, Move) else m.rod))


def advance(state: HanoiState, stage: Move | Reseat) -> HanoiState:
    """The state after a stage: a disk moved (or put back) or re-seated rests centred."""
    if isinstance(stage, Reseat):
        return HanoiState(state.config, state.unseated - {stage.disk})
    return HanoiState(apply(state.config, stage.disk, stage.src, stage.dst),
                      state.unseated - {stage.disk})


class HanoiDomain:
    """The hanoi state model in the shape the task planner drives (see ``StagedDomain``)."""

    name = "hanoi"

    def initial(self, params: Mapping[str, int]) -> HanoiState:
        return HanoiState(initial(params))

    def goal_reached(self, state: HanoiState) -> bool:
        return goal_reached(state.config) and not state.unseated

    def candidates(self, state: HanoiState) -> list[Move | Reseat]:
        return _stages(state)

    def observe(self, state: HanoiState, displaced: Mapping[str, str]) -> HanoiState:
        """The state as perception has it: ``displaced`` (object -> the place it is seen off)
        names the unseated disks. Where a disk is stays the configuration's: a ring pushed
        on its rod stays threaded on it."""
        unseated = frozenset(int(oid.removeprefix("disk")) for oid in displaced
                             if oid.startswith("disk") and oid[4:].isdigit())
        return HanoiState(state.config, unseated & set(_rod_of(state.config)))

    def put_back(self, state: HanoiState, binding: Mapping[str, str]) -> Move | None:
        """The stage that lowers a lifted disk back onto its own rod (``dst = src``), for
        a disk that was picked and then could be neither placed nor handed over: the state
        stays as it was, at the cost of one move."""
        if "disk" not in binding or "src" not in binding:
            return None
        disk, src = int(binding["disk"]), binding["src"]
        stack = state.config[RODS.index(src)]
        if not stack or stack[-1] != disk:
            return None
        after = state.unseated - {disk}
        return Move(disk, src, src, 1 + remaining_moves(state.config, unseated=after))

    def advance(self, state: HanoiState, stage: Move | Reseat) -> HanoiState:
        return advance(state, stage)

    def describe(self, state: HanoiState) -> str:
        rods = " ".join(f"{rod}:{list(stack)}" for rod, stack in
                        zip(RODS, state.config, strict=True))
        return rods + (f" unseated:{sorted(state.unseated)}" if state.unseated else "")

    def example_stages(self, params: Mapping[str, int]) -> list[Move]:
        """Stages a checker instantiates to validate the template: the first move."""
        return candidates(initial(params))[:1]

    def optimal_depth(self, params: Mapping[str, int]) -> int:
        """Graphs in a failure-free network: one per move of the optimal plan, 2^N - 1."""
        return remaining_moves(initial(params))

    def summarise(self, binding: Mapping[str, str], agents: list[str]) -> dict[str, object]:
        """One entry of the report's ``moves``: ``{disk, from, to, agents}`` (a re-seat:
        from and to its rod)."""
        if "object" in binding:
            rod = binding["place"].removeprefix("rod")
            return {"disk": int(binding["object"].removeprefix("disk")), "from": rod,
                    "to": rod, "agents": agents, "reseat": True}
        return {"disk": int(binding["disk"]), "from": binding["src"], "to": binding["dst"],
                "agents": agents}
