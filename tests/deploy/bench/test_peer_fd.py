"""The benchmark peer really solves Hanoi optimally (CI installs it: setup.sh --bench), and its
Habitat PDDL admits eaog's plan and differs from it only as the bench explains."""

from __future__ import annotations

import pytest

from eaog.deploy.bench import habitat_pddl as pddl
from eaog.deploy.bench import peer_fd as fd
from eaog.deploy.bench import task_planning
from eaog.graphs.instance import Instantiator
from eaog.graphs.spec import load, resolve_graph
from tests.services.task_planner.test_planner import assert_legal_hanoi

needs_fd = pytest.mark.skipif(not fd.is_available(),
                              reason="Fast Downward not installed (setup.sh --bench)")


@needs_fd
@pytest.mark.parametrize("disks", [1, 3])
def test_fast_downward_plan_is_optimal_and_legal(disks: int) -> None:
    result = fd.solve_hanoi(disks, timeout_s=120)
    assert result.plan_length == len(result.moves) == 2**disks - 1
    assert "SOLVED_OPTIMALLY" in result.engine
    assert_legal_hanoi(disks, result.moves)
    assert 0 < result.solve_s <= result.total_s


@needs_fd
def test_habitat_optimal_plan_is_valid_and_as_long_as_the_explanation_says() -> None:
    """One sample, one glass. Both plans pick and place each item 5 times in all, sterilise
    twice and incubate once (13 actions); the rest is drives. eaog's graph writes 11 drives,
    3 of them to where the base already is; FD needs 4 (two arms carry sample and glass
    together, and no drive back to see the untouched container); under the graph's rules
    the best order needs 7, eaog's 8 (it sees the container right after sterilising, a
    round trip, instead of on the way from the bench to the side table)."""
    optimal = fd.solve_habitat(1, 1, timeout_s=120)
    assert "SOLVED_OPTIMALLY" in optimal.engine
    assert fd.validate_habitat_plan(pddl.habitat_problem(1, 1), optimal.plan) == ""
    assert (optimal.plan_length, optimal.plan_cost) == (17, 16)  # cost: incubate is free
    assert optimal.counts == {"navigate": 4, "pick": 5, "place": 5, "sterilise": 2,
                              "incubate": 1}
    rules = fd.solve_habitat(1, 1, graph_rules=True, timeout_s=120)
    ours = task_planning._eaog_habitat(1)
    check = task_planning._check_habitat_plans(1, ours, {"fd_opt": optimal, "fd_rules": rules})
    assert (ours["actions"], ours["cost"]) == (24, 23)
    assert check == {"eaog_noop_drives": 3, "eaog_real_actions": 21, "eaog_real_drives": 8,
                     "non_drive_actions": 13, "order_drives": 1, "graph_rules_drives": 3}
    assert rules.plan_length == 20
    assert ours["actions"] - optimal.plan_length == 3 + 1 + 3


@needs_fd
def test_habitat_validator_refuses_a_plan_the_graph_would_not_run() -> None:
    """The check has teeth: eaog's plan is valid, but not without a sterilisation cycle, and
    the two-armed optimum breaks the graph's rules."""
    ours = task_planning._eaog_habitat(2)
    problem = pddl.habitat_problem(2, 2)
    plan, noops = pddl.habitat_plan_from_graph(problem, ours["executed"])
    assert fd.validate_habitat_plan(problem, plan) == "" and noops == 3
    skipped = [(arc, actions) for arc, actions in ours["executed"] if arc != "sterilise_sample/2"]
    broken, _ = pddl.habitat_plan_from_graph(problem, skipped)
    assert fd.validate_habitat_plan(problem, broken) != ""
    optimal = fd.solve_habitat(1, 1, timeout_s=120)
    assert fd.validate_habitat_plan(pddl.habitat_problem(1, 1, graph_rules=True),
                                    optimal.plan) != ""


def test_habitat_action_costs_add_up_to_every_hyper_arcs_cost() -> None:
    """What lets FD's metric stand for the graph's: each hyper-arc of the largest instance
    costs the sum of ACTION_COSTS over its actions; and the PDDL's layout is the graph's: a
    hyper-arc picks and places where its last drive took the base."""
    params = {"samples": 6, "glassware": 6}
    instance = Instantiator(load(resolve_graph("habitat"))).instantiate(params)
    for arc in instance.arcs:
        assert sum(pddl.ACTION_COSTS[a.kind] for a in arc.actions) == arc.cost, arc.name
        base = None
        for action in arc.actions:
            if action.kind == "navigate":
                base = action.params["to"]
            elif "at" in action.params:
                assert pddl.AREA_OF_PLACE[pddl._stem(action.params["at"])] == base, arc.name


@pytest.mark.parametrize(("samples", "glassware", "message"), [
    (0, 1, "samples=0 is outside 1..6"), (7, 1, "samples=7 is outside 1..6"),
    (1, 0, "glassware=0 is outside 1..6"), (1, 7, "glassware=7 is outside 1..6")])
def test_habitat_sizes_outside_the_graphs_range_are_refused(samples: int, glassware: int,
                                                           message: str) -> None:
    with pytest.raises(ValueError, match=message):
        pddl.habitat_problem(samples, glassware)
