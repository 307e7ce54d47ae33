"""Fast Downward on symbolic Tower of Hanoi and on the Habitat lab, as a benchmark peer.

`eaog bench task-planning` compares our AND/OR-graph task planner with an established
classical planner on the same symbolic problem. This module is that peer: it builds the
standard typed Hanoi problem, or the Habitat lab of `graphs/habitat.toml` in the graph's own
actions (`habitat_problem`), with `unified-planning` (UP) and solves it with the
`fast-downward-opt` engine of `up-fast-downward` (A* with LM-cut, so plans are optimal) or,
for Habitat, also its `fast-downward` engine (lama-first, satisficing).

Both packages are optional (the `bench` extra), so they are imported lazily and
`is_available()` lets the bench report the peer as unavailable instead of crashing.
Nothing else from the project is imported, so this file also runs on its own:

    python deploy/bench/peer_fd.py 3 4 5       # Hanoi, disks
    python deploy/bench/peer_fd.py habitat 1 2   # Habitat, samples = glassware = K

(It is not named fast_downward.py: that name would shadow the `fast_downward` package that
up-fast-downward imports, when run from this folder.)

Timing notes, so that the numbers are read honestly:

* `solve_s` is the wall time of `OneshotPlanner.solve()` alone. UP writes PDDL files and runs
  FD's driver in a subprocess (`sys.executable .../fast-downward.py`), which itself starts a
  second Python for the translator and then the C++ search binary; so `solve_s` includes two
  interpreter start-ups, PDDL writing, translation, search and plan parsing.
* `total_s` adds building the UP problem, creating the planner and reading the moves back.
* Neither includes importing `unified_planning` / `up_fast_downward` in this process.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import unified_planning.model
    import unified_planning.plans

ENGINE_NAME = "fast-downward-opt"
"""UP factory name of Fast Downward's optimal engine (astar(lmcut())) in up-fast-downward."""

RODS = ("A", "B", "C")
"""Rod names, left to right; the tower starts on the first and must end on the last."""


@dataclass(frozen=True)
class FastDownwardResult:
    """One solved Hanoi instance, in the terms the bench compares planners by."""

    disks: int
    plan_length: int  # number of move actions in the plan found
    solve_s: float  # wall time of OneshotPlanner.solve() alone (FD translate + search subprocess)
    total_s: float  # wall time including building the UP problem and creating the planner
    engine: str  # engine name and optimality guarantee as UP reports it
    moves: list[tuple[int, str, str]]  # (disk, from_rod, to_rod), disk 1 = smallest


def is_available() -> bool:
    """Tell whether the optional peer can run, so the bench can skip it instead of crashing."""
    try:
        import unified_planning.shortcuts as ups
        import up_fast_downward  # noqa: F401  (registers the engine with UP's factory)
    except ImportError:
        return False
    return ENGINE_NAME in ups.get_environment().factory.engines


def _disk_name(size: int) -> str:
    """Name disk objects by size so plans can be mapped back without a lookup table."""
    return f"d{size}"


def hanoi_problem(disks: int) -> unified_planning.model.Problem:
    """Build the standard typed Hanoi problem: all disks on rod A, goal all on rod C.

    Types: `disk` and `peg`, both subtypes of `place` (a disk sits on a place).
    `smaller(p, d)` holds when disk `d` may be put on place `p` (every disk fits on a peg).
    The problem minimises plan length so that UP can report the result as SOLVED_OPTIMALLY
    (without a quality metric the optimal engine reports only SOLVED_SATISFICING).
    """
    if disks < 1:
        raise ValueError(f"need at least one disk, got {disks}")
    from unified_planning.model.metrics import MinimizeSequentialPlanLength
    from unified_planning.shortcuts import (
        And,
        BoolType,
        Fluent,
        InstantaneousAction,
        Object,
        Problem,
        UserType,
    )

    place = UserType("place")
    disk = UserType("disk", place)
    peg = UserType("peg", place)
    on = Fluent("on", BoolType(), d=disk, p=place)
    clear = Fluent("clear", BoolType(), p=place)
    smaller = Fluent("smaller", BoolType(), p=place, d=disk)

    move = InstantaneousAction("move", d=disk, src=place, dst=place)
    d, src, dst = move.parameter("d"), move.parameter("src"), move.parameter("dst")
    move.add_precondition(And(on(d, src), clear(d), clear(dst), smaller(dst, d)))
    move.add_effect(on(d, dst), True)
    move.add_effect(on(d, src), False)
    move.add_effect(clear(src), True)
    move.add_effect(clear(dst), False)

    problem = Problem(f"hanoi-{disks}")
    for fluent in (on, clear, smaller):
        problem.add_fluent(fluent, default_initial_value=False)
    problem.add_action(move)

    pegs = [Object(name, peg) for name in RODS]
    stack = [Object(_disk_name(size), disk) for size in range(1, disks + 1)]
    problem.add_objects(pegs)
    problem.add_objects(stack)

    for i, small in enumerate(stack):
        for p in pegs:
            problem.set_initial_value(smaller(p, small), True)
        for big in stack[i + 1 :]:
            problem.set_initial_value(smaller(big, small), True)
    # stack[i] rests on stack[i + 1]; the largest disk rests on the peg.
    below_start = [*stack[1:], pegs[0]]
    below_goal = [*stack[1:], pegs[-1]]
    for small, below in zip(stack, below_start, strict=True):
        problem.set_initial_value(on(small, below), True)
    problem.set_initial_value(clear(stack[0]), True)
    for p in pegs[1:]:
        problem.set_initial_value(clear(p), True)
    for small, below in zip(stack, below_goal, strict=True):
        problem.add_goal(on(small, below))

    problem.add_quality_metric(MinimizeSequentialPlanLength())
    return problem


def _moves_from_plan(
    plan: unified_planning.plans.SequentialPlan, disks: int
) -> list[tuple[int, str, str]]:
    """Turn `move(d, src, dst)` actions into (disk, from_rod, to_rod).

    In typed Hanoi `src`/`dst` may be disks rather than pegs, so the rods are found by
    replaying the plan from the start state.
    """
    rod_of = {_disk_name(size): RODS[0] for size in range(1, disks + 1)}
    moves: list[tuple[int, str, str]] = []
    for action in plan.actions:
        d, _src, dst = (str(p.object().name) for p in action.actual_parameters)
        to_rod = dst if dst in RODS else rod_of[dst]
        moves.append((int(d[1:]), rod_of[d], to_rod))
        rod_of[d] = to_rod
    return moves


def _reap_dropped_subprocesses(wait_s: float = 2.0) -> None:
    """Reap the FD driver that UP killed on timeout, while ResourceWarning is silenced.

    CPython keeps a dropped, still-running Popen in `subprocess._active` and reaps it (closing
    its pipes, which warns) at the next Popen anywhere in the process; left alone, that
    warning would surface in whatever code starts a subprocess next. Uses CPython internals,
    so it does nothing where they are missing; bounded by `wait_s`.
    """
    cleanup = getattr(subprocess, "_cleanup", None)
    active = getattr(subprocess, "_active", None)
    if cleanup is None or active is None:
        return
    deadline = time.monotonic() + wait_s
    while True:
        cleanup()
        if not active or time.monotonic() >= deadline:
            return
        time.sleep(0.02)


def _solve(
    problem: unified_planning.model.Problem, engine: str, optimal: bool, timeout_s: float, what: str
) -> tuple[unified_planning.plans.SequentialPlan, str, float]:
    """Run one FD engine on `problem` in a private working directory, bounded by `timeout_s`.

    Returns the plan, the engine's name with its status and the wall time of `solve()` alone.
    Raises `TimeoutError` when FD hits `timeout_s` (UP then kills FD's whole process group)
    and `RuntimeError` when no plan comes back, or (`optimal`) one not proven optimal, so the
    bench never records a timing for a plan it cannot vouch for.

    The call runs in a private temporary working directory, removed afterwards, because FD
    uses the current one: its driver writes `output.sas` there (left behind if killed, and
    shared by concurrent runs), and its translator runs `python -m fast_downward.translate`,
    which a `fast_downward.py` in that directory (this file, run from `deploy/`) would shadow.
    `chdir` and `warnings.catch_warnings` are process-wide, so call this from one thread.
    """
    from unified_planning.engines import OptimalityGuarantee, PlanGenerationResultStatus
    from unified_planning.shortcuts import OneshotPlanner, get_environment

    get_environment().credits_stream = None  # UP prints engine credits to stdout otherwise
    guarantee = (
        OptimalityGuarantee.SOLVED_OPTIMALLY if optimal else OptimalityGuarantee.SATISFICING
    )
    with (
        tempfile.TemporaryDirectory(prefix="eaog-fd-") as workdir,
        contextlib.chdir(workdir),
        OneshotPlanner(
            name=engine, problem_kind=problem.kind, optimality_guarantee=guarantee
        ) as planner,
    ):
        # With `name=` UP skips its own capability checks, so make them here.
        if not planner.satisfies(guarantee):
            raise RuntimeError(f"{planner.name} gives no {guarantee.name} guarantee")
        if not planner.supports(problem.kind):
            raise RuntimeError(f"{planner.name} does not support {problem.kind}")
        solve_start = time.perf_counter()
        with warnings.catch_warnings():
            # On timeout UP (1.3) kills FD's process group but drops the Popen unreaped, which
            # warns (ResourceWarning; an error under pytest's filterwarnings = error).
            warnings.simplefilter("ignore", ResourceWarning)
            result = planner.solve(problem, timeout=timeout_s)
            solve_s = time.perf_counter() - solve_start
            if result.status == PlanGenerationResultStatus.TIMEOUT:
                _reap_dropped_subprocesses()

    status = result.status
    if status == PlanGenerationResultStatus.TIMEOUT:
        raise TimeoutError(f"Fast Downward timed out after {timeout_s:g} s on {what}")
    wanted = {PlanGenerationResultStatus.SOLVED_OPTIMALLY}
    if not optimal:
        wanted.add(PlanGenerationResultStatus.SOLVED_SATISFICING)
    if status not in wanted or result.plan is None:
        raise RuntimeError(f"Fast Downward returned {status.name} on {what}")
    return result.plan, f"{result.engine_name} [{status.name}]", solve_s


def solve_hanoi(disks: int, timeout_s: float = 600.0) -> FastDownwardResult:
    """Solve Hanoi with FD's optimal engine and time it; raise if no optimal plan comes back
    (`TimeoutError` on `timeout_s`, `RuntimeError` otherwise: see `_solve`)."""
    start = time.perf_counter()
    problem = hanoi_problem(disks)
    plan, engine, solve_s = _solve(problem, ENGINE_NAME, True, timeout_s, f"{disks} disks")
    moves = _moves_from_plan(plan, disks)
    total_s = time.perf_counter() - start
    return FastDownwardResult(
        disks=disks,
        plan_length=len(moves),
        solve_s=solve_s,
        total_s=total_s,
        engine=engine,
        moves=moves,
    )


# --- Habitat ------------------------------------------------------------------------------

SATISFICING_ENGINE_NAME = "fast-downward"
"""UP factory name of Fast Downward's default engine in up-fast-downward (alias lama-first:
greedy search with the FF and landmark heuristics, no optimality guarantee)."""

HABITAT_SIZES = range(1, 7)
"""Samples and glassware each range over 1-6, as `graphs/habitat.toml` allows."""

ARMS = ("right_arm", "left_arm")

AREA_OF_PLACE = {
    "workbench_slot": "workbench",
    "container_home": "workbench",
    "workbench_aside": "workbench",
    "side_table": "side_table",
    "steriliser": "lab",
    "heater": "lab",
    "experiment_bench": "experiment_bench",
}
"""Where the base stands to reach each place of the graph (a numbered place by its stem):
the area each hyper-arc navigates to before it picks or places there."""

START = "start"
"""The base's first position: the scene starts the PR2 at the origin, in none of the areas."""

ACTION_COSTS = {
    "navigate": 1, "pick": 1, "place": 1, "sterilise": 1, "incubate": 0, "carry": 1, "look": 0,
}
"""Per-action costs under which every hyper-arc of `graphs/habitat.toml` costs exactly the sum
of its actions: every arc's cost is its number of actions, except `incubate_sample` (4 actions,
cost 3), so `incubate` is free; `carry` is a drive and `look` bookkeeping, both of the
graph-rules variant (see `habitat_problem`). Minimising these costs is minimising the graph's
hyper-arc costs."""


def _area_object(area: str) -> str:
    """Areas and places share names in the graph (side_table, experiment_bench); UP objects
    may not, so area objects carry a suffix."""
    return f"{area}_area"


def _stem(place: str) -> str:
    """A numbered place's stem (workbench_slot3 -> workbench_slot), the key of AREA_OF_PLACE."""
    return place.rstrip("0123456789")


def _check_habitat_size(samples: int, glassware: int) -> None:
    for name, value in (("samples", samples), ("glassware", glassware)):
        if value not in HABITAT_SIZES:
            raise ValueError(
                f"{name}={value} is outside {HABITAT_SIZES.start}..{HABITAT_SIZES.stop - 1}"
                " (graphs/habitat.toml's range)"
            )


def habitat_problem(
    samples: int, glassware: int, graph_rules: bool = False
) -> unified_planning.model.Problem:
    """The Habitat lab of `graphs/habitat.toml`, symbolically, with the graph's own actions.

    The actions are those the graph's hyper-arcs are made of, so a plan eaog executes reads
    as a plan of this problem (`habitat_plan_from_graph`):

    * `navigate(from, to)`: the base drives between areas (workbench, side_table, lab,
      experiment_bench; it starts in none). A drive to where the base already is would be a
      no-op; the graph writes such drives (each hyper-arc names its own), PDDL has none.
    * `pick(arm, item, location, area)` / `place(...)`: either arm, with the base in the
      location's area; an arm holds one item. Each item goes only where some hyper-arc puts
      it (`may_place`), and to each location once (`placed`; hyper-arcs run once): samples to
      the steriliser, the heater, the experiment bench; glassware to the steriliser and the
      bench; a container aside and back home. Glass enters the steriliser only when every
      sample is incubated (`load_glass` needs `sample_incubated` for all samples); a container
      goes back home only after its sample reached the steriliser (`restore_container`).
      Symbolically a sample may always be taken past its container (`take_sample`, which
      only geometry can refuse), so moving containers is allowed but never needed.
    * `sterilise(item)`: a steriliser cycle on an item inside it; `incubate(item)`: a heater
      cycle on a sterile item inside the heater. Neither needs the base (the graph's
      `sterilise_sample` / `clean_glass` arcs have no drive).

    Goal: samples incubated and glassware sterile, all on the experiment bench, containers
    home, the base at the experiment bench (`finish`). The metric is `ACTION_COSTS`.

    What PDDL does not say the graph's way: a graph node, once reached, holds for good, and a
    container left in place must be *seen* there (`container_untouched`: a drive to the
    workbench after its sample reached the steriliser), while a PDDL goal is a state (the
    container is home from the start, so nothing needs doing). And a hyper-arc is atomic:
    one arm carries one item from its pick with one drive straight to its place, nothing
    else in between; PDDL, with two arms, may carry two items and detour. `graph_rules=True`
    adds both as rules: a pick, a drive (`navigate`) and a `look` need both arms empty; a
    drive with an item in hand is `carry`, once between a pick and its place; each container
    must be `look`ed at (zero cost, not counted: the graph's cost is the drive to the
    workbench) from there after its sample reached the steriliser, or be put back. Its
    optimum is the best order of the graph's own hyper-arcs, so comparing the variants tells
    what the graph's rules cost from what eaog's order of hyper-arcs costs.

    Every drive is one action: the graph gives each navigate the same cost, whatever the
    distance (the scene's areas are 1.5 m or more apart). Conditions across items are
    written for the problem's own objects (a conjunction over the samples, not `forall`),
    because LM-cut refuses the axioms FD would make of `forall`.
    """
    _check_habitat_size(samples, glassware)
    from unified_planning.shortcuts import (
        And,
        BoolType,
        Equals,
        Exists,
        Fluent,
        Implies,
        InstantaneousAction,
        Int,
        MinimizeActionCosts,
        Not,
        Object,
        Problem,
        UserType,
        Variable,
    )

    position = UserType("position")  # where the base is: an area, or START
    area = UserType("area", position)
    location = UserType("location")  # a place of the graph, where an item stands
    arm_type = UserType("arm")
    item = UserType("item")
    sample = UserType("sample", item)
    glass = UserType("glass", item)
    container = UserType("container", item)

    base_at = Fluent("base_at", BoolType(), p=position)
    free = Fluent("free", BoolType(), arm=arm_type)
    holding = Fluent("holding", BoolType(), arm=arm_type, i=item)
    at = Fluent("at", BoolType(), i=item, l=location)
    placed = Fluent("placed", BoolType(), i=item, l=location)  # has been put there
    sterile = Fluent("sterile", BoolType(), i=item)
    incubated = Fluent("incubated", BoolType(), i=item)
    seen = Fluent("seen", BoolType(), c=container)  # graph rules: seen in place, or restored
    carried = Fluent("carried", BoolType())  # graph rules: the item in hand has been driven
    # Static: the lab's layout and the graph's routes.
    in_area = Fluent("in_area", BoolType(), l=location, a=area)
    may_place = Fluent("may_place", BoolType(), i=item, l=location)
    waits_for_samples = Fluent("waits_for_samples", BoolType(), i=item, l=location)
    home_of = Fluent("home_of", BoolType(), i=item, l=location)  # a container's home
    covers = Fluent("covers", BoolType(), c=item, s=sample)  # the container before a sample

    numbers = range(1, samples + 1)
    arms = [Object(name, arm_type) for name in ARMS]
    areas = {name: Object(_area_object(name), area) for name in AREA_OF_PLACE.values()}
    start = Object(START, position)
    sample_objs = [Object(f"sample{s}", sample) for s in numbers]
    glass_objs = [Object(f"glass{g}", glass) for g in range(1, glassware + 1)]
    container_objs = [Object(f"container{s}", container) for s in numbers]
    locations = {name: Object(name, location) for name in [
        *(f"{stem}{s}" for stem in ("workbench_slot", "container_home", "workbench_aside")
          for s in numbers),
        "side_table", "steriliser", "heater", "experiment_bench"]}
    steriliser, heater, bench = (locations[n] for n in ("steriliser", "heater", "experiment_bench"))

    navigate = InstantaneousAction("navigate", frm=position, to=area)
    frm, to = navigate.parameter("frm"), navigate.parameter("to")
    navigate.add_precondition(And(base_at(frm), Not(Equals(frm, to))))
    navigate.add_effect(base_at(to), True)
    navigate.add_effect(base_at(frm), False)
    hands_free = And(*(free(each) for each in arms))
    if graph_rules:  # a drive with an item in hand is the one inside its hyper-arc: `carry`
        navigate.add_precondition(hands_free)

    pick = InstantaneousAction("pick", arm=arm_type, i=item, l=location, a=area)
    arm, i, loc, a = (pick.parameter(n) for n in ("arm", "i", "l", "a"))
    pick.add_precondition(And(base_at(a), in_area(loc, a), at(i, loc), free(arm)))
    if graph_rules:  # a hyper-arc carries one item from pick to place
        pick.add_precondition(hands_free)
    pick.add_effect(holding(arm, i), True)
    pick.add_effect(free(arm), False)
    pick.add_effect(at(i, loc), False)

    place = InstantaneousAction("place", arm=arm_type, i=item, l=location, a=area)
    arm, i, loc, a = (place.parameter(n) for n in ("arm", "i", "l", "a"))
    s_var = Variable("s", sample)
    place.add_precondition(And(base_at(a), in_area(loc, a), holding(arm, i), may_place(i, loc),
                               Not(placed(i, loc))))
    place.add_precondition(  # load_glass: after sample_incubated/{s} for every s
        Implies(waits_for_samples(i, loc), And(*(incubated(s) for s in sample_objs))))
    place.add_precondition(  # restore_container: after sample_in_steriliser/{s}
        Implies(home_of(i, loc), Exists(And(covers(i, s_var), placed(s_var, steriliser)), s_var)))
    place.add_effect(at(i, loc), True)
    place.add_effect(placed(i, loc), True)
    place.add_effect(holding(arm, i), False)
    place.add_effect(free(arm), True)

    sterilise = InstantaneousAction("sterilise", i=item)
    i = sterilise.parameter("i")
    sterilise.add_precondition(And(at(i, steriliser), Not(sterile(i))))
    sterilise.add_effect(sterile(i), True)

    incubate = InstantaneousAction("incubate", i=item)
    i = incubate.parameter("i")
    incubate.add_precondition(And(at(i, heater), sterile(i), Not(incubated(i))))
    incubate.add_effect(incubated(i), True)

    actions = [navigate, pick, place, sterilise, incubate]
    fluents = [base_at, free, holding, at, placed, sterile, incubated, in_area, may_place,
               waits_for_samples, home_of, covers]
    if graph_rules:
        # A hyper-arc drives once between its pick and its place (and to the place's area).
        carry = InstantaneousAction("carry", arm=arm_type, i=item, frm=position, to=area)
        arm, i, frm, to = (carry.parameter(n) for n in ("arm", "i", "frm", "to"))
        carry.add_precondition(And(holding(arm, i), base_at(frm), Not(Equals(frm, to)),
                                   Not(carried())))
        carry.add_effect(base_at(to), True)
        carry.add_effect(base_at(frm), False)
        carry.add_effect(carried(), True)
        place.add_effect(carried(), False)
        # container_untouched: seen from the workbench once its sample left, between arcs.
        look = InstantaneousAction("look", c=container, s=sample, l=location)
        c, s, loc = look.parameter("c"), look.parameter("s"), look.parameter("l")
        look.add_precondition(And(base_at(areas["workbench"]), covers(c, s), home_of(c, loc),
                                  at(c, loc), placed(s, steriliser), Not(seen(c)), hands_free))
        look.add_effect(seen(c), True)
        actions += [carry, look]
        fluents += [seen, carried]

    problem = Problem(f"habitat-s{samples}-g{glassware}{'-graph-rules' if graph_rules else ''}")
    for fluent in fluents:
        problem.add_fluent(fluent, default_initial_value=False)
    problem.add_actions(actions)
    problem.add_objects([*arms, *areas.values(), start, *sample_objs, *glass_objs,
                         *container_objs, *locations.values()])

    problem.set_initial_value(base_at(start), True)
    for arm_obj in arms:
        problem.set_initial_value(free(arm_obj), True)
    for name, where in locations.items():
        problem.set_initial_value(in_area(where, areas[AREA_OF_PLACE[_stem(name)]]), True)
    for s, smp, box in zip(numbers, sample_objs, container_objs, strict=True):
        home = locations[f"container_home{s}"]
        problem.set_initial_value(at(smp, locations[f"workbench_slot{s}"]), True)
        problem.set_initial_value(at(box, home), True)
        problem.set_initial_value(covers(box, smp), True)
        problem.set_initial_value(home_of(box, home), True)
        for where in (locations[f"workbench_aside{s}"], home):
            problem.set_initial_value(may_place(box, where), True)
        for where in (steriliser, heater, bench):
            problem.set_initial_value(may_place(smp, where), True)
        problem.add_goal(And(incubated(smp), at(smp, bench), at(box, home)))
        if graph_rules:
            problem.add_goal(seen(box))
    for piece in glass_objs:
        problem.set_initial_value(at(piece, locations["side_table"]), True)
        problem.set_initial_value(waits_for_samples(piece, steriliser), True)
        for where in (steriliser, bench):
            problem.set_initial_value(may_place(piece, where), True)
        problem.add_goal(And(sterile(piece), at(piece, bench)))
    problem.add_goal(base_at(areas["experiment_bench"]))

    problem.add_quality_metric(
        MinimizeActionCosts({action: Int(ACTION_COSTS[action.name]) for action in actions})
    )
    return problem


@dataclass(frozen=True)
class HabitatResult:
    """One solved Habitat instance, in the terms the bench compares planners by."""

    samples: int
    glassware: int
    graph_rules: bool  # the variant with the graph's one-item-at-a-time and look rules
    plan_length: int  # actions of the plan, `look` not counted (it stands for a drive)
    plan_cost: int  # under ACTION_COSTS: the graph's hyper-arc cost units
    counts: dict[str, int]  # actions per name (navigate, pick, ...), `look` not counted
    solve_s: float  # wall time of OneshotPlanner.solve() alone (FD translate + search subprocess)
    total_s: float  # wall time including building the UP problem and creating the planner
    engine: str  # engine name and optimality guarantee as UP reports it
    actions: list[str]  # the plan, one action a line as UP prints it
    plan: unified_planning.plans.SequentialPlan  # for validation; not for the results file


def habitat_counts(plan: unified_planning.plans.SequentialPlan) -> dict[str, int]:
    """Actions per kind, a drive (`carry` too) as `navigate`; `look` is not an action of the
    graph's (its drive is), so it is not counted."""
    counts: dict[str, int] = {}
    for action in plan.actions:
        name = {"carry": "navigate"}.get(action.action.name, action.action.name)
        if name != "look":
            counts[name] = counts.get(name, 0) + 1
    return counts


def habitat_plan_cost(plan: unified_planning.plans.SequentialPlan) -> int:
    """The plan's cost under ACTION_COSTS (the graph's hyper-arc cost units)."""
    return sum(ACTION_COSTS[action.action.name] for action in plan.actions)


def solve_habitat(
    samples: int,
    glassware: int,
    optimal: bool = True,
    graph_rules: bool = False,
    timeout_s: float = 600.0,
) -> HabitatResult:
    """Solve symbolic Habitat with FD's optimal (A*, LM-cut) or satisficing (lama-first)
    engine and time it. Raises as `_solve` does (TimeoutError on `timeout_s`)."""
    start = time.perf_counter()
    problem = habitat_problem(samples, glassware, graph_rules)
    engine = ENGINE_NAME if optimal else SATISFICING_ENGINE_NAME
    what = f"Habitat samples={samples} glassware={glassware}" + (
        " (graph rules)" if graph_rules else ""
    )
    plan, engine_status, solve_s = _solve(problem, engine, optimal, timeout_s, what)
    counts = habitat_counts(plan)
    total_s = time.perf_counter() - start
    return HabitatResult(
        samples=samples,
        glassware=glassware,
        graph_rules=graph_rules,
        plan_length=sum(counts.values()),
        plan_cost=habitat_plan_cost(plan),
        counts=counts,
        solve_s=solve_s,
        total_s=total_s,
        engine=engine_status,
        actions=[str(action) for action in plan.actions],
        plan=plan,
    )


def habitat_plan_from_graph(
    problem: unified_planning.model.Problem,
    executed: list[tuple[str, list[tuple[str, str, dict[str, str]]]]],
) -> tuple[unified_planning.plans.SequentialPlan, int]:
    """Read the hyper-arcs a Habitat graph executed as a plan of `problem` (`habitat_problem`).

    `executed` holds, in execution order, each hyper-arc's name with its actions as (kind,
    agent, params), e.g. ("take_sample/1/right_arm", [("navigate", "base", {"to":
    "workbench"}), ("pick", "right_arm", {"object": "sample1", "at": "workbench_slot1"}),
    ...]). A drive to the area the base is already in is dropped (PDDL has no such action)
    and counted: the second value returned. In the graph-rules variant a drive with an item
    in hand is a `carry`, and a `look` follows each hyper-arc into `container_restored/{s}`
    (`container_untouched`, `restore_container`).
    Raises ValueError for an action this reading does not know.
    """
    from unified_planning.plans import ActionInstance, SequentialPlan

    obj = problem.object
    graph_rules = problem.has_action("carry")
    base = START  # an area of the graph, or START
    in_hand: tuple[str, str] | None = None  # (arm, item) between a pick and its place
    noop_drives = 0
    steps: list[ActionInstance] = []
    for arc, actions in executed:
        for kind, agent, params in actions:
            if kind == "navigate":
                if params["to"] == base:
                    noop_drives += 1
                    continue
                drive = (obj(base if base == START else _area_object(base)),
                         obj(_area_object(params["to"])))
                if graph_rules and in_hand is not None:
                    steps.append(ActionInstance(problem.action("carry"), (
                        *(obj(name) for name in in_hand), *drive)))
                else:
                    steps.append(ActionInstance(problem.action("navigate"), drive))
                base = params["to"]
            elif kind in ("pick", "place"):
                where = params["at"]
                area = _area_object(AREA_OF_PLACE[_stem(where)])
                steps.append(ActionInstance(problem.action(kind), (
                    obj(agent), obj(params["object"]), obj(where), obj(area))))
                in_hand = (agent, params["object"]) if kind == "pick" else None
            elif kind in ("sterilise", "incubate"):
                steps.append(ActionInstance(problem.action(kind), (obj(params["object"]),)))
            else:
                raise ValueError(f"{arc}: no PDDL reading of a {kind!r} action")
        stem, _, rest = arc.partition("/")
        if problem.has_action("look") and stem in ("container_untouched", "restore_container"):
            s = rest.split("/")[0]
            steps.append(ActionInstance(problem.action("look"), (
                obj(f"container{s}"), obj(f"sample{s}"), obj(f"container_home{s}"))))
    return SequentialPlan(steps), noop_drives


def validate_habitat_plan(
    problem: unified_planning.model.Problem, plan: unified_planning.plans.SequentialPlan
) -> str:
    """UP's sequential plan validator on `plan`: "" if valid, else why not (its log)."""
    from unified_planning.shortcuts import PlanValidator

    with PlanValidator(name="sequential_plan_validator") as validator:
        result = validator.validate(problem, plan)
    if result.status.name == "VALID":
        return ""
    return "; ".join(m.message for m in result.log_messages or []) or result.status.name


def main(argv: list[str]) -> int:
    """Print one line per disk count given on the command line (default: 3 4 5), or with
    `habitat` first, per K (samples = glassware; default 1 2), optimal and satisficing."""
    if not is_available():
        print("fast-downward: unavailable (pip install unified-planning up-fast-downward)")
        return 1
    if argv[:1] == ["habitat"]:
        for size in [int(arg) for arg in argv[1:]] or [1, 2]:
            for optimal in (True, False):
                hab = solve_habitat(size, size, optimal)
                print(
                    f"K={size} plan_length={hab.plan_length} plan_cost={hab.plan_cost} "
                    f"solve_s={hab.solve_s:.3f} total_s={hab.total_s:.3f} engine={hab.engine}"
                )
        return 0
    for disks in [int(arg) for arg in argv] or [3, 4, 5]:
        res = solve_hanoi(disks)
        print(
            f"N={res.disks} plan_length={res.plan_length} solve_s={res.solve_s:.3f} "
            f"total_s={res.total_s:.3f} engine={res.engine}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
