"""Recovery by expansion: objects seen off their places are mended by the graph file's
``[[recovery]]`` hyper-arcs, attached from what was seen, within the graph's approval; the
goal look re-plans; a file that approves no recovery ends the mission and says why."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from eaog.graphs.spec import loads
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    Displaced,
    GoalCheck,
    GoalVerification,
    Outcome,
)
from eaog.services.task_planner.planner import GOAL_LOOKS, TaskPlanner
from eaog.services.task_planner.symbolic import SymbolicFeasibility
from tests.conftest import GRAPHS
from tests.services.task_planner.test_planner import HABITAT, HANOI


class Pushes(SymbolicFeasibility):
    """Symbolic feasibility whose world has ``pushed`` off its place after the
    ``after``-th answer, until a hyper-arc picks it (the recovery's, or the task's own)."""

    def __init__(self, pushed: Displaced, after: int) -> None:
        super().__init__()
        self.pushed, self.after = pushed, after
        self.requests: list[ActionRequest] = []
        self.off = False

    def attempt(self, request: ActionRequest) -> ActionResult:
        self.requests.append(request)
        result = super().attempt(request)
        if any(a.params.get("object") == self.pushed.object and a.kind.value == "pick"
               for a in request.actions):
            self.off = False
        if len(self.requests) == self.after:
            self.off = True
        return msgspec.structs.replace(result, displaced=[self.pushed] if self.off else [])


@pytest.mark.parametrize(("after", "extra"), [(12, 1), (14, 3)])
def test_a_disk_pushed_off_the_tower_is_reseated_uncovered_first_if_need_be(
        after: int, extra: int) -> None:
    """Disk 2 of three pushed off rod C's axis once it is there: after the 12th hyper-arc
    (disk 1 still on A) it is re-seated at once; after the 14th (disk 1 on it) disk 1 goes
    off and back around the re-seat. The re-seat is the file's recovery graph, and the
    mission ends on the tower with nothing off."""
    pushed = Displaced("disk2", "disk", "rodC", 0.03)
    feasibility = Pushes(pushed, after=after)
    report = TaskPlanner(HANOI, feasibility, {"disks": 3}).run()
    assert report.success, report.message
    assert [(r.seen, r.succeeded, r.at) for r in report.recoveries] == [
        (pushed, True, "mission")]
    reseat = report.recoveries[0].graph
    arcs = [r.hyperarc for r in feasibility.requests if r.graph_index == reseat]
    assert arcs == ["reseat/disk2/right_arm"]
    assert report.stages[reseat].binding == {"object": "disk2", "place": "rodC",
                                              "seen_at": "rodC"}
    assert len(report.stages) == 7 + extra
    assert not feasibility.off


def test_a_disk_that_moves_on_anyway_needs_no_recovery() -> None:
    """Disk 3 pushed on rod A at the start: its own move to C picks it from where it is."""
    feasibility = Pushes(Displaced("disk3", "disk", "rodA", 0.03), after=1)
    report = TaskPlanner(HANOI, feasibility, {"disks": 3}).run()
    assert report.success and not report.recoveries and len(report.stages) == 7


def _look(seen: list[Displaced]) -> GoalVerification:
    checks = [GoalCheck(d.object, "at rodC", False, d.off_m * 1000, detail="at no place")
              for d in seen]
    return GoalVerification("v", Outcome.FAILED if seen else Outcome.SUCCEEDED, checks,
                            displaced=seen)


def test_the_goal_look_re_plans_from_what_it_saw() -> None:
    """The look at the goal sees disk 1 off rod C's axis (pushed after the last look at
    it): the mission does not end there but re-seats it and looks again."""
    seen = [Displaced("disk1", "disk", "rodC", 0.025)]
    looks: list[str] = []

    def verifier(request_id: str) -> GoalVerification:
        looks.append(request_id)
        return _look(seen if len(looks) == 1 else [])

    feasibility = SymbolicFeasibility()
    report = TaskPlanner(HANOI, feasibility, {"disks": 2}, mission="m",
                         verifier=verifier).run()
    assert report.success, report.message
    assert looks == ["m-verify", "m-verify2"]  # a request id per look (replies are cached)
    assert [(r.seen, r.at) for r in report.recoveries] == [(seen[0], "goal")]
    assert report.stages[-1].binding == {"object": "disk1", "place": "rodC", "seen_at": "rodC"}


def test_a_look_that_keeps_seeing_it_off_ends_bounded() -> None:
    seen = [Displaced("disk1", "disk", "rodC", 0.025)]
    looks: list[str] = []
    report = TaskPlanner(HANOI, SymbolicFeasibility(), {"disks": 1},
                         verifier=lambda r: looks.append(r) or _look(seen)).run()
    assert not report.success and len(looks) == GOAL_LOOKS
    assert report.message.endswith(f"still off their places after {GOAL_LOOKS} looks")


def test_a_graph_without_recovery_ends_safely_and_says_why() -> None:
    """The same push under a file without ``[[recovery]]``: nothing outside what was
    approved runs; the mission ends at the goal look and names what is missing."""
    text = (GRAPHS / "hanoi.toml").read_text()
    plain = loads(text[:text.index("# --- recovery")], "hanoi.toml")
    assert not plain.spec.recovery
    seen = [Displaced("disk1", "disk", "rodC", 0.025)]
    feasibility = SymbolicFeasibility()
    report = TaskPlanner(plain, feasibility, {"disks": 2},
                         verifier=lambda r: _look(seen)).run()
    assert not report.success and not report.recoveries
    assert report.message == ("goal not verified: disk1 at rodC (25.0 mm): at no place; "
                              "hanoi.toml approves no recovery for a disk ([[recovery]]): "
                              "the mission ends here")


def test_a_single_graph_task_recovers_at_the_goal_look(tmp_path: Path) -> None:
    """Habitat: the goal look sees container 1 pushed off its home; the recovery graph
    puts it back, and the next look holds."""
    seen = [Displaced("container1", "container", "container_home1", 0.02)]
    looks: list[str] = []

    def verifier(request_id: str) -> GoalVerification:
        looks.append(request_id)
        return _look(seen if len(looks) == 1 else [])

    feasibility = Pushes(Displaced("none", "none", "none", 0.0), after=10**6)
    report = TaskPlanner(HABITAT, feasibility, {"samples": 1, "glassware": 1},
                         verifier=verifier).run()
    if not HABITAT.spec.recovery:  # until habitat.toml ships one: it must say why
        assert not report.success and "approves no recovery for a container" in report.message
        return
    assert report.success, report.message
    last = [r for r in feasibility.requests if r.graph_index == report.recoveries[0].graph]
    assert last and all(a.params.get("object", "container1") == "container1"
                        for r in last for a in r.actions)
    assert len(looks) == 2
