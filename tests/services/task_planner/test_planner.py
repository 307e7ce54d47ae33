"""The Task Planner's loop on the shipped graphs with symbolic feasibility: optimal when
all is feasible, and alternatives then expansions when it is not."""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence

import pytest

from eaog.graphs.spec import LoadedGraph, load
from eaog.protocol.messages import (
    MAX_NEXT,
    ActionRequest,
    ActionResult,
    MissionReport,
    Outcome,
)
from eaog.services.task_planner.planner import TaskPlanner
from eaog.services.task_planner.symbolic import FailRule, SymbolicFeasibility
from tests.conftest import GRAPHS

HANOI = load(GRAPHS / "hanoi.toml")
HABITAT = load(GRAPHS / "habitat.toml")


def assert_legal_hanoi(disks: int, moves: Sequence[tuple[int, str, str]]) -> None:
    """Replay the moves on three stacks: only top disks move, never onto a smaller one, and
    the tower ends on C. A put-back (``src == dst``) lifts a top disk and leaves it there."""
    rods = {"A": list(range(disks, 0, -1)), "B": [], "C": []}
    for disk, src, dst in moves:
        assert rods[src] and rods[src][-1] == disk, f"disk {disk} is not on top of {src}"
        if src == dst:
            continue
        assert not rods[dst] or rods[dst][-1] > disk, f"disk {disk} onto a smaller one"
        rods[dst].append(rods[src].pop())
    assert rods == {"A": [], "B": [], "C": list(range(disks, 0, -1))}


def _moves(report: MissionReport) -> list[tuple[int, str, str]]:
    return [(int(s.binding["disk"]), s.binding["src"], s.binding["dst"]) for s in report.stages]


@pytest.mark.parametrize("disks", [*range(1, 11), *(pytest.param(n, marks=pytest.mark.slow)
                                                   for n in (11, 12))])
def test_hanoi_is_legal_and_optimal_when_everything_is_feasible(disks: int) -> None:
    report = TaskPlanner(HANOI, SymbolicFeasibility(), {"disks": disks}).run()
    assert report.success
    assert len(report.stages) == 2**disks - 1
    assert report.depth == 2**disks - 1
    assert not report.expansions and not report.alternatives
    assert_legal_hanoi(disks, _moves(report))


def test_a_failing_arm_makes_the_planner_hand_over_to_the_other() -> None:
    rules = [FailRule.parse("place(*)@right_arm")]
    report = TaskPlanner(HANOI, SymbolicFeasibility(rules), {"disks": 3}).run()
    assert report.success and report.depth == 7 and not report.expansions
    assert_legal_hanoi(3, _moves(report))
    # The right arm picked each disk, could not place it, and passed it to the left arm.
    assert {a.hyperarc for a in report.alternatives} == {"place_right"}
    assert all(s.agents == ["right_arm", "left_arm"] for s in report.stages)
    placed = [a.action for a in report.actions if a.action.startswith("place")]
    assert placed and all(p.endswith("@left_arm") for p in placed)


def test_an_arm_that_cannot_pick_leaves_the_work_to_the_other_arm() -> None:
    rules = [FailRule.parse("pick(*)@right_arm")]
    report = TaskPlanner(HANOI, SymbolicFeasibility(rules), {"disks": 2}).run()
    assert report.success and all(s.agents == ["left_arm"] for s in report.stages)


def test_an_impossible_move_expands_the_network_with_another_move() -> None:
    # Disk 1 cannot leave rod A towards C the first time: both arms fail on the first move.
    rules = [FailRule.parse("place(at=rodC,object=disk1)@*#2")]
    report = TaskPlanner(HANOI, SymbolicFeasibility(rules), {"disks": 3}).run()
    assert report.success
    assert len(report.expansions) == 1
    expansion = report.expansions[0]
    assert expansion.failed_graph == 0 and expansion.new_graph == 1
    assert report.depth == len(report.stages) + 1  # every graph is a move, or the failure
    assert_legal_hanoi(3, _moves(report))
    # The disk was already in the left hand when the move failed: the next graph continues
    # from that state (same disk, same rod, another destination) instead of picking again.
    assert expansion.binding == {"disk": "1", "src": "A", "dst": "B"}
    second = [a.hyperarc for a in report.actions if a.graph == 1]
    assert second == ["place_left_after_handover"]


def test_a_disk_picked_into_a_dead_end_is_put_back_and_moved_by_the_other_arm() -> None:
    # The right arm can pick anywhere, but it can put a disk down only where it lifted it
    # from, and never hand it over: each disk it picks can go nowhere else.
    rules = [FailRule.parse("place(at=rod[BC],*)@right_arm"),
             FailRule.parse("place(at=rodA,*)@right_arm#0"),
             FailRule.parse("give(*)@right_arm")]
    report = TaskPlanner(HANOI, SymbolicFeasibility(rules), {"disks": 2}).run()
    assert report.success, report.message
    stages = _moves(report)
    put_back = [m for m in stages if m[1] == m[2]]
    assert_legal_hanoi(2, stages)
    # Disk 1 first: lifted from A by the right arm, stuck (B and C refuse it, no handover),
    # lowered back onto A; the next graph of that move strikes pick_right and the left arm
    # makes it.
    assert put_back[0] == (1, "A", "A")
    first = next(s for s in report.stages if s.binding["dst"] != s.binding["src"])
    assert first.agents == ["left_arm"]
    dead = [a for a in report.alternatives if a.reason == "dead_end"]
    assert dead and all(a.hyperarc == "pick_right" for a in dead)
    assert dead[0].graph == first.graph
    assert report.depth == len(report.stages) + len(report.expansions)


def test_a_disk_no_arm_can_put_anywhere_but_back_ends_in_a_bounded_failure() -> None:
    rules = [FailRule.parse("place(at=rod[BC],*)@*"), FailRule.parse("give(*)@*")]
    report = TaskPlanner(HANOI, SymbolicFeasibility(rules), {"disks": 2}, max_depth=30).run()
    assert not report.success and "gave up" in report.message
    # Both picks are struck after their put-backs: the move fails at once, without actions.
    assert {a.hyperarc for a in report.alternatives if a.reason == "dead_end"} == \
        {"pick_right", "pick_left"}
    assert all(a.action.startswith(("pick", "place(at=rodA")) for a in report.actions)


@pytest.mark.parametrize("seed", range(8))
def test_random_infeasibility_stays_legal_and_grows_the_network(seed: int) -> None:
    feasibility = SymbolicFeasibility(infeasible_prob=0.3, seed=seed)
    report = TaskPlanner(HANOI, feasibility, {"disks": 4}).run()
    assert report.success, report.message
    assert_legal_hanoi(4, _moves(report))
    assert report.alternatives  # p = 0.3 over ~30 requests: some must have failed
    assert report.depth == len(report.stages) + len(report.expansions)
    assert report.depth >= 2**4 - 1


def test_the_network_gives_up_at_its_depth_bound() -> None:
    rules = [FailRule.parse("pick(*)@*")]
    report = TaskPlanner(HANOI, SymbolicFeasibility(rules), {"disks": 2}, max_depth=5).run()
    assert not report.success and report.depth == 5
    assert "gave up" in report.message


class _Asked:
    """Symbolic feasibility that keeps every request and its answer."""

    def __init__(self, inner: SymbolicFeasibility) -> None:
        self.inner = inner
        self.log: list[tuple[ActionRequest, ActionResult]] = []

    def attempt(self, request: ActionRequest) -> ActionResult:
        result = self.inner.attempt(request)
        self.log.append((request, result))
        return result


@pytest.mark.parametrize(("graph", "parameters", "feasibility"), [
    (HANOI, {"disks": 4}, lambda: SymbolicFeasibility()),
    (HANOI, {"disks": 4}, lambda: SymbolicFeasibility(infeasible_prob=0.3, seed=3)),
    (HANOI, {"disks": 3}, lambda: SymbolicFeasibility([FailRule.parse("place(*)@right_arm")])),
    (HANOI, {"disks": 2}, lambda: SymbolicFeasibility([
        FailRule.parse("place(at=rod[BC],*)@right_arm"),
        FailRule.parse("place(at=rodA,*)@right_arm#0"), FailRule.parse("give(*)@right_arm")])),
    (HABITAT, {"samples": 2, "glassware": 2}, lambda: SymbolicFeasibility()),
    (HABITAT, {"samples": 2, "glassware": 2},
     lambda: SymbolicFeasibility(infeasible_prob=0.2, seed=1)),
], ids=["hanoi", "hanoi-random-failures", "hanoi-handovers", "hanoi-put-back", "habitat",
        "habitat-failures"])
def test_each_request_names_the_ones_that_follow_if_it_succeeds(
        graph: LoadedGraph, parameters: dict[str, int],
        feasibility: Callable[[], SymbolicFeasibility]) -> None:
    """The TMP Interface plans the named requests while the robot executes: after a success
    the planner must ask exactly the first (id, graph, hyper-arc, actions), and, should that
    one fail, the second; or have named none."""
    asked = _Asked(feasibility())
    report = TaskPlanner(graph, asked, parameters).run()
    assert report.success, report.message
    log = asked.log
    named = seconds = 0
    for k, (request, result) in enumerate(log[:-1]):
        if result.outcome is not Outcome.SUCCEEDED or not request.next:
            continue
        named += 1
        assert len(request.next) <= MAX_NEXT
        for hint, (following, answer) in zip(request.next, log[k + 1:], strict=False):
            assert (hint.request_id, hint.graph_index, hint.hyperarc, hint.actions) == (
                following.request_id, following.graph_index, following.hyperarc,
                following.actions)
            if answer.outcome is Outcome.SUCCEEDED:
                break
            seconds += hint is not request.next[-1]
    succeeded = sum(r.outcome is Outcome.SUCCEEDED for _, r in log)
    if not report.alternatives:
        assert named == succeeded - 1
    else:  # unnamed: a stage whose graph strikes dead ends first (after a put-back)
        assert named >= 0.6 * (succeeded - 1)
        if graph is HANOI:
            assert seconds  # an infeasible named request, and the one after it named too
    assert not log[-1][0].next  # the goal follows the last one


# --- habitat: an independent simulator decides what is legal --------------------------------

AREA = {"workbench": "workbench", "side_table": "side_table", "steriliser": "lab",
        "heater": "lab", "experiment_bench": "experiment_bench"}


def _area(place: str) -> str:
    return "workbench" if place.startswith(("workbench", "container_home")) else AREA[place]


def simulate_habitat(samples: int, glassware: int, labels: Sequence[str]) -> None:
    """Replay action labels on a small world model and assert every precondition and the
    goal. Written independently of the graph file on purpose."""
    at = {f"container{s}": f"container_home{s}" for s in range(1, samples + 1)}
    at |= {f"sample{s}": f"workbench_slot{s}" for s in range(1, samples + 1)}
    at |= {f"glass{g}": "side_table" for g in range(1, glassware + 1)}
    home = {f"container{s}": f"container_home{s}" for s in range(1, samples + 1)}
    held: dict[str, str | None] = {"right_arm": None, "left_arm": None}
    base = "start"
    done: set[tuple[str, str]] = set()
    for label in labels:
        verb, rest = label.split("(", 1)
        args_text, agent = rest.rsplit(")@", 1)
        args = dict(kv.split("=") for kv in args_text.split(",") if kv)
        if verb == "navigate":
            base = args["to"]
        elif verb == "pick":
            obj, place = args["object"], args["at"]
            assert held[agent] is None, f"{label}: {agent} already holds {held[agent]}"
            assert at.get(obj) == place, f"{label}: {obj} is at {at.get(obj)}"
            assert base == _area(place), f"{label}: base is at {base}"
            # Whether a sample can be taken past its container is geometry's to say (the
            # graph offers both ways); symbolically both are legal.
            held[agent], at[obj] = obj, agent
        elif verb == "place":
            obj, place = args["object"], args["at"]
            assert held[agent] == obj, f"{label}: {agent} does not hold {obj}"
            assert base == _area(place), f"{label}: base is at {base}"
            held[agent], at[obj] = None, place
        elif verb == "sterilise":
            assert at[args["object"]] == "steriliser", label
            occupants = [o for o, p in at.items() if p == "steriliser"]
            kinds = {o.rstrip("0123456789") for o in occupants}
            assert len(kinds) == 1, f"{label}: samples and glassware together: {occupants}"
            done.add(("sterile", args["object"]))
        elif verb == "incubate":
            assert at[args["object"]] == "heater", label
            assert ("sterile", args["object"]) in done, f"{label}: not sterilised first"
            done.add(("incubated", args["object"]))
        else:
            raise AssertionError(f"unknown action {label}")
    for s in range(1, samples + 1):
        assert at[f"sample{s}"] == "experiment_bench"
        assert ("incubated", f"sample{s}") in done
    for g in range(1, glassware + 1):
        assert at[f"glass{g}"] == "experiment_bench"
        assert ("sterile", f"glass{g}") in done
    assert all(at[c] == place for c, place in home.items()), "containers not restored"
    assert held == {"right_arm": None, "left_arm": None}


@pytest.mark.parametrize(("samples", "glassware"), [(1, 1), (2, 1), (3, 2)])
def test_habitat_plan_is_a_legal_action_sequence(samples: int, glassware: int) -> None:
    params = {"samples": samples, "glassware": glassware}
    report = TaskPlanner(HABITAT, SymbolicFeasibility(), params).run()
    assert report.success and report.depth == 1
    simulate_habitat(samples, glassware, [a.action for a in report.actions])


def test_habitat_uses_the_other_arm_when_one_cannot_reach() -> None:
    # Sample 1 cannot be taken past its container by either arm (as geometry finds on the
    # PR2), and the right arm cannot lift container 1.
    rules = [FailRule.parse("pick(at=workbench_slot1,object=sample1)@*#2"),
             FailRule.parse("pick(*container1*)@right_arm")]
    report = TaskPlanner(HABITAT, SymbolicFeasibility(rules)).run()
    assert report.success and report.depth == 1
    assert [a.hyperarc for a in report.alternatives][:3] == [
        "take_sample/1/right_arm", "take_sample/1/left_arm", "move_aside/1/right_arm"]
    assert any(a.hyperarc == "move_aside/1/left_arm" for a in report.actions)
    assert any(a.hyperarc.startswith("restore_container/1/") for a in report.actions)
    simulate_habitat(2, 1, [a.action for a in report.actions])


def test_habitat_expands_when_a_step_has_no_alternative_left() -> None:
    # The steriliser fails once on sample 1: it is the only agent that can, so the failure
    # node is reached and a new graph starts from what already holds.
    rules = [FailRule.parse("sterilise(object=sample1)@steriliser#1")]
    report = TaskPlanner(HABITAT, SymbolicFeasibility(rules)).run()
    assert report.success and report.depth == 2 and len(report.expansions) == 1
    labels = [a.action for a in report.actions]
    simulate_habitat(2, 1, labels)
    first_graph = [a for a in report.actions if a.graph == 0]
    assert first_graph and not any(a.hyperarc.startswith("move_aside/1") for a in report.actions
                                   if a.graph == 1), "work done before the failure was redone"


def test_results_are_reproducible_for_a_seed() -> None:
    def run(seed: int) -> list[str]:
        fz = SymbolicFeasibility(infeasible_prob=0.25, seed=seed)
        return [a.action for a in TaskPlanner(HABITAT, fz).run().actions]

    seed = random.randrange(1000)
    assert run(seed) == run(seed)


def test_bad_parameters_are_refused_with_the_range() -> None:
    with pytest.raises(ValueError, match=r"outside 1\.\.12"):
        TaskPlanner(HANOI, SymbolicFeasibility(), {"disks": 13})
    with pytest.raises(ValueError, match="unknown parameter 'rods'"):
        TaskPlanner(HANOI, SymbolicFeasibility(), {"rods": 4})


def test_fail_rules_parse_and_count() -> None:
    rule = FailRule.parse("pick(*)@left_arm#2")
    assert rule.glob == "pick(*)@left_arm" and rule.times == 2
    assert [rule.fires("pick(at=rodA,object=disk1)@left_arm") for _ in range(3)] == \
        [True, True, False]
    assert not FailRule.parse("pick(*)@left_arm").fires("pick(x)@right_arm")
    with pytest.raises(ValueError, match="bad failure rule"):
        FailRule.parse("#3")
