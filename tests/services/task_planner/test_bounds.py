"""Bounded flexibility and controlled autonomy in the Task Planner's loop (symbolic
feasibility, so each case is exact): every budget stops a mission between hyper-arcs with a
report of what ran out and where, and an operator's verdicts steer expansions and
alternatives."""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
import pytest

from eaog.graphs.spec import SpecError, load
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    Budgets,
    DecisionKind,
    DecisionTaken,
    GoalCheck,
    GoalVerification,
    OperatorMode,
    Outcome,
    PendingDecision,
    SafeStopResult,
    Stamp,
    TimeoutPolicy,
    Verdict,
)
from eaog.services.task_planner.planner import TaskPlanner
from eaog.services.task_planner.symbolic import FailRule, SymbolicFeasibility
from tests.conftest import GRAPHS

HANOI = load(GRAPHS / "hanoi.toml")
#: Disk 1 cannot go from A to C the first time: both arms fail, the network expands.
EXPANDS = "place(at=rodC,object=disk1)@*#2"


class Asked:
    """Symbolic feasibility that remembers what it was asked and reports planning time."""

    def __init__(self, rules: list[str] = (), planning_s: float = 0.0) -> None:  # type: ignore[assignment]
        self.inner = SymbolicFeasibility([FailRule.parse(r) for r in rules])
        self.planning_s = planning_s
        self.requests: list[ActionRequest] = []

    def attempt(self, request: ActionRequest) -> ActionResult:
        self.requests.append(request)
        result = self.inner.attempt(request)
        return msgspec.structs.replace(result, motion_planning_s=self.planning_s)


class Stops:
    def __init__(self) -> None:
        self.reasons: list[str] = []

    def __call__(self, reason: str) -> SafeStopResult:
        self.reasons.append(reason)
        return SafeStopResult("stop", Outcome.SUCCEEDED, held={"right_arm": "disk1"},
                              retreated=["right_arm", "left_arm"])


def _run(budgets: Budgets, rules: list[str] = (), planning_s: float = 0.0,  # type: ignore[assignment]
         disks: int = 3) -> tuple[TaskPlanner, Asked, Stops]:
    feasibility, stops = Asked(rules, planning_s), Stops()
    planner = TaskPlanner(HANOI, feasibility, {"disks": disks}, budgets=budgets,
                          stopper=stops)
    planner.run()
    return planner, feasibility, stops


@pytest.mark.parametrize(("budgets", "cause", "sent"), [
    (Budgets(attempts=3), "attempts", 3),
    (Budgets(actions=5), "actions", 5),  # one action a hyper-arc here: a 6th would exceed
    (Budgets(motion_planning_s=1.0), "motion_planning_s", 4),  # 0.3 s a request
    (Budgets(wall_s=0.0), "wall_s", 0),
])
def test_each_budget_stops_the_mission_between_hyperarcs(budgets: Budgets, cause: str,
                                                          sent: int) -> None:
    planner, asked, stops = _run(budgets, planning_s=0.3)
    report = planner.report
    assert not report.success and report.stopped is not None
    assert report.stopped.cause == cause
    assert len(asked.requests) == sent  # nothing was sent past the limit
    assert report.actions_executed == sum(len(r.actions) for r in asked.requests)
    assert report.actions_executed <= (budgets.actions or 99)
    # Stopped before the next request, which the report names, and the robot was brought
    # to rest once, keeping what it held.
    assert report.stopped.hyperarc is not None and report.stopped.graph is not None
    assert stops.reasons == [report.stopped.detail]
    assert report.stopped.held == {"right_arm": "disk1"}
    assert report.stopped.retreated == ["right_arm", "left_arm"]
    assert report.message.startswith(f"stopped safely: the {cause} budget")
    assert "holding disk1 in the right_arm" in report.message
    assert report.budgets == budgets


def test_the_expansion_budget_stops_at_the_failure_node() -> None:
    planner, asked, stops = _run(Budgets(expansions=0), [EXPANDS])
    report = planner.report
    assert report.stopped is not None and report.stopped.cause == "expansions"
    assert len(stops.reasons) == 1 and asked.requests[-1].graph_index == 0
    assert not report.expansions and report.depth == 1
    assert report.stopped.graph == 0 and report.stopped.hyperarc is None
    # The failed graph's states that hold are the world it left (disk 1 passed on).
    assert report.stopped.holds == ["passed_to_left"]
    assert "holding disk1" in report.message
    # With one expansion allowed the same mission succeeds.
    again, _, _ = _run(Budgets(expansions=1), [EXPANDS])
    assert again.report.success and len(again.report.expansions) == 1


def test_attempts_per_action_counts_one_hyperarc_across_the_network() -> None:
    # The right arm's place always fails: with one request of place_right allowed, the
    # second disk's move stops the mission before place_right is asked again.
    planner, asked, _ = _run(Budgets(attempts_per_action=1), ["place(*)@right_arm"])
    report = planner.report
    assert report.stopped is not None and report.stopped.cause == "attempts_per_action"
    assert [r.hyperarc for r in asked.requests].count(report.stopped.hyperarc) == 1


def test_the_graph_gives_budgets_and_the_command_line_overrides_each(tmp_path: Path) -> None:
    text = (GRAPHS / "hanoi.toml").read_text().replace(
        'domain = "hanoi"\n', 'domain = "hanoi"\n\n[task.budgets]\nattempts = 2\nwall_s = 600\n',
        1)
    path = tmp_path / "hanoi.toml"
    path.write_text(text)
    loaded = load(path)
    assert loaded.spec.task.budgets == Budgets(attempts=2, wall_s=600)
    planner = TaskPlanner(loaded, Asked(), {"disks": 2})
    planner.run()
    assert planner.report.stopped is not None and planner.report.stopped.cause == "attempts"
    planner = TaskPlanner(loaded, Asked(), {"disks": 2}, budgets=Budgets(attempts=50))
    planner.run()
    assert planner.report.success
    assert planner.report.budgets == Budgets(attempts=50, wall_s=600)


@pytest.mark.parametrize(("table", "says"), [
    ("attempts = \"three\"", "Expected `int | null`, got `str`"),
    ("attempts = -1", "budget attempts must be >= 0"),
    ("retries = 3", "unknown field `retries`"),
])
def test_a_bad_budget_in_a_graph_is_an_error_naming_its_line(tmp_path: Path, table: str,
                                                             says: str) -> None:
    text = (GRAPHS / "hanoi.toml").read_text().replace(
        'domain = "hanoi"\n', f'domain = "hanoi"\n\n[task.budgets]\n{table}\n', 1)
    path = tmp_path / "hanoi.toml"
    path.write_text(text)
    with pytest.raises(SpecError) as error:
        load(path)
    assert says in str(error.value) and "hanoi.toml:" in str(error.value)


class Operator:
    """Answers pending decisions from a script of verdicts (then approves)."""

    def __init__(self, *verdicts: Verdict) -> None:
        self.verdicts = list(verdicts)
        self.pending: list[PendingDecision] = []

    def __call__(self, pending: PendingDecision) -> DecisionTaken:
        self.pending.append(pending)
        verdict = self.verdicts.pop(0) if self.verdicts else Verdict.APPROVE
        return DecisionTaken(stamp=Stamp.from_ns(time.time_ns()), mission=pending.mission,
                             decision_id=pending.decision_id, kind=pending.kind,
                             proposal=pending.proposal, verdict=verdict, by="operator test")


def _operated(operator: Operator, kinds: list[DecisionKind], rules: list[str]
              ) -> tuple[TaskPlanner, Asked]:
    feasibility = Asked(rules)
    planner = TaskPlanner(HANOI, feasibility, {"disks": 3},
                          operator=OperatorMode(kinds=kinds), decider=operator,
                          stopper=Stops())
    planner.run()
    return planner, feasibility


def test_a_vetoed_alternative_is_struck_out_and_search_turns_to_what_follows() -> None:
    # Every right-arm place fails: after pick_right, the handover is the one alternative
    # left in each move's graph. Vetoing it reaches that graph's failure node, and the
    # network expands with the held disk carried to the other rod instead.
    rules = ["place(*)@right_arm"]
    free, _ = _operated(Operator(), [DecisionKind.ALTERNATIVE], rules)
    vetoing = Operator(Verdict.VETO)
    planner, asked = _operated(vetoing, [DecisionKind.ALTERNATIVE], rules)
    pending = vetoing.pending[0]
    assert pending.kind is DecisionKind.ALTERNATIVE
    assert pending.proposal == free.report.decisions[0].proposal == "handover_right_to_left"
    assert pending.reason.startswith("place_right: injected")
    assert pending.alternatives == []  # nothing else in that graph
    # The vetoed hyper-arc was never asked in that graph; the network expanded instead,
    # and the mission still ends at its goal, by other actions than without the veto.
    in_graph = [r.hyperarc for r in asked.requests if r.graph_index == pending.graph_index]
    assert pending.proposal not in in_graph
    assert planner.report.expansions[0].failed_graph == pending.graph_index
    assert not free.report.expansions
    assert planner.report.success
    assert any(a.reason == "vetoed" and a.hyperarc == pending.proposal
               for a in planner.report.alternatives)
    assert planner.report.actions != free.report.actions


#: Disk 2 cannot be picked the first time (both arms): the second move's graph fails with
#: nothing held, and every other legal move is a candidate for the next graph.
PICK_FAILS = "pick(*,object=disk2)@*#2"


def test_an_expansion_waits_for_the_operator_and_a_veto_takes_the_next_candidate() -> None:
    approving = Operator()
    approved, _ = _operated(approving, [DecisionKind.EXPANSION], [PICK_FAILS])
    assert [p.kind for p in approving.pending] == [DecisionKind.EXPANSION]
    assert approving.pending[0].proposal == "graph 2 for disk=1, src=C, dst=A"
    assert approving.pending[0].alternatives == ["graph 2 for disk=1, src=C, dst=B"]
    assert approved.report.success and len(approved.report.expansions) == 1
    assert approved.report.expansions[0].binding == {"disk": "1", "src": "C", "dst": "A"}
    vetoing = Operator(Verdict.VETO)
    vetoed, _ = _operated(vetoing, [DecisionKind.EXPANSION], [PICK_FAILS])
    assert vetoing.pending[1].proposal == vetoing.pending[0].alternatives[0]
    assert vetoed.report.expansions[0].binding == {"disk": "1", "src": "C", "dst": "B"}
    assert vetoed.report.success
    # Every candidate vetoed: the mission stops, saying so (here: the only candidate for
    # a disk already in hand).
    everything = Operator(*[Verdict.VETO] * 10)
    stopped, asked = _operated(everything, [DecisionKind.EXPANSION], [EXPANDS])
    assert stopped.report.stopped is not None and stopped.report.stopped.cause == "operator"
    assert "vetoed" in stopped.report.stopped.detail and len(asked.requests) > 0
    assert not stopped.report.expansions


def test_a_stop_verdict_stops_the_mission_safely() -> None:
    planner, asked = _operated(Operator(Verdict.STOP), [DecisionKind.EXPANSION], [EXPANDS])
    report = planner.report
    assert report.stopped is not None and report.stopped.cause == "operator"
    assert all(r.graph_index == 0 for r in asked.requests)  # nothing after the stop
    assert len(report.decisions) == 1 and report.decisions[0].verdict is Verdict.STOP
    assert not report.expansions


def test_an_operator_mode_needs_someone_to_ask() -> None:
    with pytest.raises(ValueError, match="needs a decider"):
        TaskPlanner(HANOI, Asked(), operator=OperatorMode())
    with pytest.raises(msgspec.ValidationError, match="timeout_s must be > 0"):
        msgspec.convert({"timeout_s": 0, "on_timeout": "continue"}, OperatorMode)
    assert msgspec.convert({"on_timeout": "continue"}, OperatorMode).on_timeout is (
        TimeoutPolicy.CONTINUE)


# --- the look at the goal -------------------------------------------------------------------


def _verification(ok: bool) -> GoalVerification:
    checks = [GoalCheck("disk1", "at rodC", True, 0.4),
              GoalCheck("disk2", "at rodC", ok, 0.3 if ok else 18.2,
                        detail="" if ok else "seen outside the KB's gate")]
    return GoalVerification("m-verify", Outcome.SUCCEEDED if ok else Outcome.FAILED, checks,
                            ["", "workbench"], kb_revision=42)


@pytest.mark.parametrize("ok", [True, False])
def test_success_at_the_goal_needs_the_verifiers_look_to_agree(ok: bool) -> None:
    """The network reaches its goal symbolically; the verifier is asked once, after the
    last hyper-arc, and a goal it cannot confirm turns the success into a failure that
    names the goal, instead of a success claimed on a world no one looked at."""
    feasibility = Asked()
    asked: list[tuple[str, int]] = []

    def verifier(request_id: str) -> GoalVerification:
        asked.append((request_id, len(feasibility.requests)))
        return _verification(ok)

    report = TaskPlanner(HANOI, feasibility, {"disks": 2}, mission="m",
                         verifier=verifier).run()
    assert asked == [("m-verify", 6)]  # once, after the last of six hyper-arcs
    assert report.actions_executed == 6 and report.verification == _verification(ok)
    assert report.success is ok
    if ok:
        assert report.message == ""
    else:
        assert report.message == ("goal not verified: disk2 at rodC (18.2 mm): seen outside "
                                  "the KB's gate (looked from where it stood, workbench)")


def test_a_mission_that_does_not_reach_its_goal_is_not_verified() -> None:
    asked: list[str] = []
    report = TaskPlanner(HANOI, Asked(), {"disks": 2}, budgets=Budgets(actions=1),
                         stopper=Stops(), verifier=lambda r: asked.append(r) or _verification(
                             True)).run()
    assert report.stopped is not None and not report.success
    assert asked == [] and report.verification is None
