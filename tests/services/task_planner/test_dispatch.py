"""Hyper-arcs of different robots at the same time: what runs beside what (different
robots, nothing claimed twice, nothing that waits for a running one), that a resumed
mission and a re-decision take the answers up in the order they were taken up, and that
one robot still runs one hyper-arc at a time."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from eaog.deploy.redecide import RecordedCall, RecordedDispatch
from eaog.graphs.instance import Instantiator
from eaog.graphs.model import AndOrGraph, ArcStatus
from eaog.graphs.spec import LoadedGraph, load, loads
from eaog.graphs.task import load_task
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    Alike,
    Budgets,
    DecisionKind,
    DecisionTaken,
    FailureReason,
    MissionRequest,
    OperatorMode,
    Outcome,
    PendingDecision,
    Stamp,
    Verdict,
)
from eaog.services.task_planner.dispatch import (
    SPACE_LOCK_M,
    Dispatch,
    Lanes,
    RobotLog,
    in_sent_order,
    near_names,
    placed,
    standing_twin,
    strike_twins,
    swifter,
    track,
)
from eaog.services.task_planner.journal import MissionJournal, journaled
from eaog.services.task_planner.planner import TaskPlanner
from tests.conftest import GRAPHS

# Things to carry, each from its own spot to a shelf, by either robot's arm (robot a's
# first, by the file's order); then robot a checks the shelves. ``shelves`` says which
# shelf each thing goes to: two things to one shelf claim one place.
HEAD = """
[task]
name = "carry"
title = "Carry things"
description = "Each thing to its shelf."
goal = "All on their shelves."

[agents.a_arm]
kind = "arm"
doc = "Robot a's arm."

[agents.b_arm]
kind = "arm"
doc = "Robot b's arm."

[[node]]
id = "checked"
doc = "All checked."

[[node]]
id = "done"
root = true
doc = "Done."

[[hyperarc]]
id = "finish"
parent = "done"
children = ["checked"]
actions = []
cost = 0
doc = "Done."
"""
THING = """
[[node]]
id = "at_spot/{t}"
leaf = true
doc = "Thing {t} on its spot."

[[node]]
id = "shelved/{t}"
doc = "Thing {t} on its shelf."

[[hyperarc]]
id = "carry/{t}/{{r}}"
foreach = {{ r = ["a", "b"] }}
parent = "shelved/{t}"
children = ["at_spot/{t}"]
consumes = ["at_spot/{t}"]
actions = [
    {{ do = "pick", agent = "{{r}}_arm", object = "thing{t}", at = "spot{t}" }},
    {{ do = "place", agent = "{{r}}_arm", object = "thing{t}", at = "{shelf}" }},
]
cost = 2
doc = "A robot carries thing {t}."
"""
CHECK = """
[[hyperarc]]
id = "check"
parent = "checked"
children = [{children}]
actions = [{{ do = "place", agent = "a_arm", object = "marker", at = "shelf1" }}]
cost = 1
doc = "Robot a checks the shelves."
"""
LANES = Lanes({"a_arm": "a", "b_arm": "b"}, ["a", "b"])


def _graph(*shelves: str) -> LoadedGraph:
    """Thing t (1, 2...) goes to ``shelves[t - 1]``; default: each to its own shelf."""
    shelves = shelves or ("shelf1", "shelf2")
    text = HEAD + "".join(THING.format(t=t, shelf=shelf) for t, shelf in enumerate(shelves, 1))
    children = ", ".join(f'"shelved/{t}"' for t in range(1, len(shelves) + 1))
    return loads(text + CHECK.format(children=children), "carry.toml")


class Timed:
    """Answers every request after ``hold_s`` (on the caller's thread), noting which ran at
    the same time; ``fail`` names hyper-arcs that are infeasible."""

    def __init__(self, hold_s: float = 0.2, fail: frozenset[str] = frozenset(),
                 holds: dict[str, float] | None = None) -> None:
        """``holds``: how long some hyper-arcs take instead (s)."""
        self.hold_s, self.fail, self.holds = hold_s, fail, holds or {}
        self.lock = threading.Lock()
        self.now: set[str] = set()
        self.together: list[frozenset[str]] = []
        self.asked: list[ActionRequest] = []
        self.answered: list[ActionResult] = []

    def attempt(self, request: ActionRequest) -> ActionResult:
        with self.lock:
            self.asked.append(request)
            self.now.add(request.hyperarc)
            self.together.append(frozenset(self.now))
        time.sleep(self.holds.get(request.hyperarc, self.hold_s))
        with self.lock:
            self.now.discard(request.hyperarc)
        outcome = Outcome.FAILED if request.hyperarc in self.fail else Outcome.SUCCEEDED
        result = ActionResult(request.request_id, outcome)
        with self.lock:
            self.answered.append(result)
        return result


def test_an_idle_robot_takes_over_a_step_and_both_run_at_once() -> None:
    feasibility = Timed()
    report = TaskPlanner(_graph(), feasibility, mission="m", lanes=LANES).run()
    assert report.success
    assert {a.hyperarc for a in report.actions} == {"carry/1/a", "carry/2/b", "check"}
    assert frozenset({"carry/1/a", "carry/2/b"}) in feasibility.together
    # Nothing that waits for a running hyper-arc ran beside it, and each request once.
    assert all("check" not in t or t == {"check"} for t in feasibility.together)
    assert len({r.request_id for r in feasibility.asked}) == len(feasibility.asked) == 4
    second = next(r for r in feasibility.asked if r.hyperarc == "carry/2/b")
    first = next(r for r in feasibility.asked if r.hyperarc == "carry/1/a")
    assert second.alongside == [first.request_id] and first.alongside == []
    assert report.waited == []


def test_one_robot_runs_one_hyper_arc_at_a_time_as_search_always_did() -> None:
    alone = Timed(hold_s=0.01)
    report = TaskPlanner(_graph(), alone, mission="m",
                         lanes=Lanes({"a_arm": "a", "b_arm": "a"}, ["a"])).run()
    assert report.success
    assert [r.hyperarc for r in alone.asked] == ["carry/1/a", "carry/2/a", "check", "finish"]
    assert all(len(t) == 1 for t in alone.together)
    assert all(r.alongside == [] for r in alone.asked)


def test_two_hyper_arcs_never_claim_one_place_at_once() -> None:
    feasibility = Timed()
    report = TaskPlanner(_graph("table", "table"), feasibility, mission="m",
                         lanes=LANES).run()
    assert report.success
    assert all(len(t) == 1 for t in feasibility.together)
    assert report.waited == ["carry/2/b"]  # robot b was idle, the table taken: it waited
    assert [r.hyperarc for r in feasibility.asked] == ["carry/1/a", "carry/2/a", "check", "finish"]


def test_two_places_near_each_other_are_never_reached_for_at_once() -> None:
    """Shelves 1 and 2 are apart by name but within the space lock of each other: the two
    things are carried one after the other, as if they went to one shelf."""
    feasibility = Timed()
    near = Lanes(LANES.robot_of, LANES.robots, {"shelf1": ["shelf2"], "shelf2": ["shelf1"]})
    report = TaskPlanner(_graph(), feasibility, mission="m", lanes=near).run()
    assert report.success and all(len(t) == 1 for t in feasibility.together)


def test_the_space_lock_joins_what_stands_within_it_in_the_scene() -> None:
    """tidy.two's boxes stand on spots 0.3 m apart, within the lock; sort.two's halves
    0.42 m, not. Places only: an object moves on from where it stood."""
    tidy = load_task("tidy", scene=GRAPHS / "tidy.two.scene.toml").scene
    near = near_names(tidy, {"box1", "box2", "table_spot1", "table_spot2", "bin"})
    assert "table_spot2" in near["table_spot1"] and not {"box1", "box2"} & set(near), near
    assert SPACE_LOCK_M > 0.3
    sort = load_task("sort", {"pairs": 2}, GRAPHS / "sort.two.scene.toml").scene
    named = {n for n in [o.object_id for o in sort.objects] + list(sort.places)
             if n.startswith(("box_", "spot_")) or n in ("bin_a", "bin_b")}
    near = near_names(sort, named)
    assert near and all(n.split("_")[1][0] == name.split("_")[1][0]  # a with a, b with b
                        for name, others in near.items() for n in others), near


def test_a_thing_whose_every_way_clashes_waits_and_a_later_one_runs_beside() -> None:
    """Thing 2 goes to thing 1's shelf: while 1 is carried, neither robot may carry 2, and
    robot b carries thing 3 instead (the one clashing node must not hide the others)."""
    feasibility = Timed()
    report = TaskPlanner(_graph("shelf1", "shelf1", "shelf3"), feasibility, mission="m",
                         lanes=LANES).run()
    assert report.success
    assert [r.hyperarc for r in feasibility.asked][:2] == ["carry/1/a", "carry/3/b"]
    assert frozenset({"carry/1/a", "carry/3/b"}) in feasibility.together
    assert not any({"carry/1/a", "carry/2/a"} <= t or {"carry/1/a", "carry/2/b"} <= t
                   for t in feasibility.together)


def test_a_failure_beside_a_running_hyper_arc_turns_to_its_alternative_after_it() -> None:
    feasibility = Timed(fail=frozenset({"carry/2/b"}))
    report = TaskPlanner(_graph(), feasibility, mission="m", lanes=LANES).run()
    assert report.success
    assert [a.hyperarc for a in report.alternatives] == ["carry/2/b"]
    assert [r.hyperarc for r in feasibility.asked] == ["carry/1/a", "carry/2/b", "carry/2/a",
                                                       "check", "finish"]


def test_a_robot_whose_hyper_arc_failed_takes_up_other_work_beside_the_running_one() -> None:
    """Robot b's carry of thing 2 fails while robot a's long carry of thing 1 runs: with no
    operator deciding alternatives, b, idle, carries thing 3 beside a's (a failure of one
    robot says nothing of the other's work); thing 2 is carried after."""
    feasibility = Timed(fail=frozenset({"carry/2/b"}), holds={"carry/1/a": 1.5,
                                                              "carry/2/b": 0.05})
    report = TaskPlanner(_graph("shelf1", "shelf2", "shelf3"), feasibility, mission="m",
                         lanes=LANES).run()
    assert report.success
    assert [r.hyperarc for r in feasibility.asked][:3] == ["carry/1/a", "carry/2/b",
                                                           "carry/3/b"]
    assert frozenset({"carry/1/a", "carry/3/b"}) in feasibility.together
    assert "carry/2/a" in [r.hyperarc for r in feasibility.asked]


class OutOfReachAlike(Timed):
    """Robot b's carry of thing 2 is out of reach, and the answer says so for robot a, a
    robot alike, too (as the TMP Interface's does with two robots of one robot file)."""

    def attempt(self, request: ActionRequest) -> ActionResult:
        result = super().attempt(request)
        if request.hyperarc != "carry/2/b":
            return result
        return ActionResult(request.request_id, Outcome.INFEASIBLE, FailureReason.NO_IK,
                            detail="no collision-free IK", alike=[Alike("a", {"b_arm": "a_arm"})])


def test_a_verdict_that_holds_for_a_robot_alike_strikes_its_hyper_arc_unasked() -> None:
    """Robot b's carry of thing 2 is out of reach for robot a as well: a's carry of it is
    struck out with b's, never asked in that graph, and the report says why; the graph the
    network attaches for the failure asks anew (new initial conditions)."""
    feasibility = OutOfReachAlike(holds={"carry/1/a": 0.5, "carry/2/b": 0.05})
    report = TaskPlanner(_graph("shelf1", "shelf2", "shelf3"), feasibility, mission="m",
                         lanes=LANES).run()
    first = [r.hyperarc for r in feasibility.asked if r.graph_index == 0]
    assert "carry/2/b" in first and "carry/2/a" not in first
    assert [(a.graph, a.hyperarc, a.reason) for a in report.alternatives][:2] == [
        (0, "carry/2/b", "no_ik"), (0, "carry/2/a", "no_ik")]
    assert report.alternatives[1].detail == "as for carry/2/b, on a robot alike"
    assert report.success and report.expansions
    assert ("carry/2/a", 1) in [(r.hyperarc, r.graph_index) for r in feasibility.asked]


# Two robots' arms and bases, each robot's own (robot a's first, by the file's order).
TWO_ROBOTS = """
[agents.a_arm]
kind = "arm"
doc = "Robot a's arm."

[agents.a_base]
kind = "base"
doc = "Robot a's base."

[agents.b_arm]
kind = "arm"
doc = "Robot b's arm."

[agents.b_base]
kind = "base"
doc = "Robot b's base."
"""
TWO_ROBOT_LANES = Lanes({"a_arm": "a", "a_base": "a", "b_arm": "b", "b_base": "b"}, ["a", "b"])
ROOMS = """
[task]
name = "fetch"
title = "Fetch things"
description = "Each thing from its room to the hall."
goal = "All in the hall."
""" + TWO_ROBOTS + """
[[node]]
id = "in_room/{t}"
foreach = { t = ["1", "2", "3"] }
leaf = true
doc = "Thing {t} in its room."

[[node]]
id = "in_hall/{t}"
foreach = { t = ["1", "2", "3"] }
doc = "Thing {t} in the hall."

[[node]]
id = "done"
root = true
doc = "All fetched."

[[hyperarc]]
id = "fetch/{t}/{r}"
foreach = { t = ["1", "2"], r = ["a", "b"] }
parent = "in_hall/{t}"
children = ["in_room/{t}"]
consumes = ["in_room/{t}"]
actions = [
    { do = "navigate", agent = "{r}_base", to = "room{t}" },
    { do = "pick", agent = "{r}_arm", object = "thing{t}", at = "shelf{t}" },
    { do = "navigate", agent = "{r}_base", to = "hall{t}" },
]
cost = 2
doc = "A robot fetches thing {t}."

[[hyperarc]]
id = "fetch/3/{r}"
foreach = { r = ["a", "b"] }
parent = "in_hall/3"
children = ["in_room/3"]
consumes = ["in_room/3"]
actions = [
    { do = "navigate", agent = "{r}_base", to = "hall2" },
    { do = "pick", agent = "{r}_arm", object = "thing3", at = "shelf3" },
    { do = "navigate", agent = "{r}_base", to = "hall3" },
]
cost = 2
doc = "A robot fetches thing 3, which stands in hall 2."

[[hyperarc]]
id = "finish"
parent = "done"
children = ["in_hall/1", "in_hall/2", "in_hall/3"]
actions = []
cost = 0
doc = "Done."
"""


def test_of_one_step_two_robots_may_make_the_one_standing_where_it_starts_makes_it() -> None:
    """Robot b stands in room 2 and robot a does not: b's fetch of thing 2 is chosen over
    a's (the first in the file), unless b is busy or a stands there too; the answers say
    where each robot stands (a drive's end; unknown after a failure during a motion; a
    robot believed where another drove to has made way)."""
    graph = loads(ROOMS, "fetch.toml")
    instance = Instantiator(graph).instantiate({})
    g = AndOrGraph(instance.nodes, instance.root, instance.arcs, instance.leaves)
    a_fetch, b_fetch = g.arc("fetch/2/a"), g.arc("fetch/2/b")
    assert standing_twin(g, a_fetch, TWO_ROBOT_LANES, {"b": "room2"}, []) is b_fetch
    assert standing_twin(g, a_fetch, TWO_ROBOT_LANES, {"a": "room2"}, []) is a_fetch
    assert standing_twin(g, a_fetch, TWO_ROBOT_LANES, {}, []) is a_fetch
    busy_b = [g.arc("fetch/3/b")]
    assert standing_twin(g, a_fetch, TWO_ROBOT_LANES, {"b": "room2"}, busy_b) is a_fetch
    stands = {"a": "hall1", "b": "hall2"}
    track(stands, g.arc("fetch/1/b"), ActionResult("r", Outcome.SUCCEEDED), TWO_ROBOT_LANES)
    assert stands == {"b": "hall1"}  # a made way for b
    track(stands, b_fetch, ActionResult("r", Outcome.INFEASIBLE, FailureReason.NO_IK),
          TWO_ROBOT_LANES)
    assert stands == {"b": "hall1"}  # nothing moved
    track(stands, b_fetch, ActionResult("r", Outcome.FAILED,
                                        FailureReason.EXECUTION_COLLISION), TWO_ROBOT_LANES)
    assert stands == {}  # b may have driven on to room 2, or to hall 2
    stands = {"b": "hall2"}
    track(stands, g.arc("fetch/3/b"), ActionResult("r", Outcome.FAILED,
                                                    FailureReason.EXECUTION_COLLISION),
          TWO_ROBOT_LANES)
    assert stands == {}  # its drives go to hall 2, then to hall 3
    oven = Instantiator(_oven()).instantiate({})
    bench = AndOrGraph(oven.nodes, oven.root, oven.arcs, oven.leaves)
    stands = {"a": "bench_area"}
    track(stands, bench.arc("tidy/a"), ActionResult("r", Outcome.FAILED,
                                                     FailureReason.EXECUTION_COLLISION),
          TWO_ROBOT_LANES)
    assert stands == {"a": "bench_area"}  # its one drive goes where it stood


def test_a_much_swifter_idle_robot_makes_the_step() -> None:
    """Robot a behind a slow link (``eaog apart``, 0.5 s each way) made most of habitat2
    while robot b stood idle. A robot's pace is the seconds an action its answers took,
    its waits for the other's space left out, once two answers say; of one step both may
    make, b's is chosen when its pace is under half a's, else a's: the robots' paces
    unknown, near each other, or b busy (then left to b if b would make it sooner after its
    own hyper-arc)."""
    graph = loads(ROOMS, "fetch.toml")
    instance = Instantiator(graph).instantiate({})
    g = AndOrGraph(instance.nodes, instance.root, instance.arcs, instance.leaves)
    a_fetch, b_fetch = g.arc("fetch/2/a"), g.arc("fetch/2/b")
    heard = RobotLog()
    for robot, wall_s, waited_s in (("a", 40.0, 0.0), ("a", 44.0, 4.0), ("b", 30.0, 25.0)):
        arc = g.arc(f"fetch/1/{robot}")
        heard.took_up(arc, ActionResult("r", Outcome.SUCCEEDED, wall_s=wall_s,
                                        waited_s=waited_s), TWO_ROBOT_LANES)
    heard.took_up(g.arc("fetch/3/b"), ActionResult("r", Outcome.INFEASIBLE, FailureReason.NO_IK,
                                                   wall_s=90.0), TWO_ROBOT_LANES)
    actions = len(g.arc("fetch/1/a").actions)
    assert heard.paces() == {"a": 80.0 / (2 * actions)}  # b: one answer that counts
    assert swifter(g, a_fetch, TWO_ROBOT_LANES, heard.paces(), []) is a_fetch
    heard.took_up(g.arc("fetch/1/b"), ActionResult("r", Outcome.SUCCEEDED, wall_s=5.0),
                  TWO_ROBOT_LANES)
    assert heard.paces()["b"] == 10.0 / (2 * actions)
    assert swifter(g, a_fetch, TWO_ROBOT_LANES, heard.paces(), []) is b_fetch
    assert placed(g, a_fetch, TWO_ROBOT_LANES, {}, [], heard.paces()) is b_fetch
    assert swifter(g, a_fetch, TWO_ROBOT_LANES, heard.paces(), [g.arc("fetch/3/b")]) is a_fetch
    assert swifter(g, b_fetch, TWO_ROBOT_LANES, heard.paces(), []) is b_fetch
    assert swifter(g, a_fetch, TWO_ROBOT_LANES, {"a": 2.0, "b": 1.5}, []) is a_fetch
    # Beside b's running fetch of thing 3, a's fetch of thing 2 is left to b, who makes it
    # sooner after its own (by their paces); not when a is near b's pace.
    busy_b = [g.arc("fetch/3/b")]
    assert placed(g, a_fetch, TWO_ROBOT_LANES, {}, busy_b, {"a": 10.0, "b": 1.0}) is None
    assert placed(g, a_fetch, TWO_ROBOT_LANES, {}, busy_b, {"a": 2.0, "b": 1.5}) is a_fetch
    assert placed(g, b_fetch, TWO_ROBOT_LANES, {}, [g.arc("fetch/3/a")],
                  {"a": 10.0, "b": 1.0}) is b_fetch


def test_with_nothing_running_a_step_a_robot_is_in_place_for_goes_first() -> None:
    """Nothing runs; the next optimal step is fetching thing 1, and no robot stands in room
    1, but robot b stands in room 2: b's fetch of thing 2 goes first (the solution's ready
    steps cost the same in any order). A robot in room 1: thing 1 first, as search says."""
    graph = loads(ROOMS, "fetch.toml")
    instance = Instantiator(graph).instantiate({})
    g = AndOrGraph(instance.nodes, instance.root, instance.arcs, instance.leaves)
    first = g.next_optimal()
    assert first is not None and first.name == "fetch/1/a"
    assert placed(g, first, TWO_ROBOT_LANES, {"b": "room2"}, []).name == "fetch/2/b"
    assert placed(g, first, TWO_ROBOT_LANES, {"a": "room1", "b": "room2"}, []) is first
    assert placed(g, first, TWO_ROBOT_LANES, {"b": "room1"}, []).name == "fetch/1/b"
    assert placed(g, first, TWO_ROBOT_LANES, {"b": "room2"}, [g.arc("fetch/2/b")]) is first


def test_the_robot_that_stands_where_a_hyper_arc_starts_is_sent() -> None:
    """Robot a fetches thing 1 and robot b thing 2 at once; thing 3 stands in hall 2, where
    b's fetch ends: a's fetch of it, the file's first, waits for b's (hall 2 is claimed),
    and then b, standing there, fetches it instead of a."""
    feasibility = Timed(holds={"fetch/1/a": 0.1, "fetch/2/b": 0.6})
    report = TaskPlanner(loads(ROOMS, "fetch.toml"), feasibility, mission="m",
                         lanes=TWO_ROBOT_LANES).run()
    assert report.success
    assert [r.hyperarc for r in feasibility.asked] == ["fetch/1/a", "fetch/2/b", "fetch/3/b",
                                                       "finish"]


# Robot a or b loads the oven, the oven bakes, a robot takes the bread out to the table; once
# the dough is in, a robot tidies the bench. ``{warmup}``: a long first job of robot b's.
OVEN = """
[task]
name = "bake"
title = "Bake"
description = "Bake the bread and tidy the bench."
goal = "Bread on the table, bench tidy."
""" + TWO_ROBOTS + """
[agents.oven]
kind = "device"
does = "bake"
effect = "baked"
doc = "The oven."

[[node]]
id = "raw"
leaf = true
doc = "Dough on the counter."

[[node]]
id = "mess"
leaf = true
doc = "A cloth on the bench."

[[node]]
id = "in_oven"
doc = "Dough in the oven."

[[node]]
id = "baked"
doc = "Bread baked."

[[node]]
id = "out"
doc = "Bread on the table."

[[node]]
id = "tidy"
doc = "Bench tidy."

[[node]]
id = "cold"
leaf = true
doc = "Robot b not warmed up."

[[node]]
id = "warm"
doc = "Robot b warmed up."

[[node]]
id = "done"
root = true
doc = "All done."

[[hyperarc]]
id = "load/{r}"
foreach = { r = ["a", "b"] }
parent = "in_oven"
children = ["raw"]
consumes = ["raw"]
actions = [
    { do = "navigate", agent = "{r}_base", to = "oven_area" },
    { do = "place", agent = "{r}_arm", object = "dough", at = "oven" },
]
cost = 2
doc = "Load the oven."

[[hyperarc]]
id = "bake"
parent = "baked"
children = ["in_oven"]
actions = [{ do = "bake", agent = "oven", object = "dough" }]
cost = 1
doc = "Bake."

[[hyperarc]]
id = "unload/{r}"
foreach = { r = ["a", "b"] }
parent = "out"
children = ["baked"]
actions = [
    { do = "navigate", agent = "{r}_base", to = "oven_area" },
    { do = "pick", agent = "{r}_arm", object = "dough", at = "oven" },
    { do = "navigate", agent = "{r}_base", to = "table_area" },
    { do = "place", agent = "{r}_arm", object = "dough", at = "table" },
]
cost = 2
doc = "Bread to the table."

[[hyperarc]]
id = "tidy/{r}"
foreach = { r = ["a", "b"] }
parent = "tidy"
children = ["in_oven", "mess"]
consumes = ["mess"]
actions = [
    { do = "navigate", agent = "{r}_base", to = "bench_area" },
    { do = "pick", agent = "{r}_arm", object = "cloth", at = "bench" },
    { do = "place", agent = "{r}_arm", object = "cloth", at = "hook" },
]
cost = 2
doc = "Tidy the bench."

[[hyperarc]]
id = "warm_up"
parent = "warm"
children = ["cold"]
actions = [{ do = "navigate", agent = "b_base", to = "yard" }]
cost = {warmup}
doc = "Robot b's first job."

[[hyperarc]]
id = "finish"
parent = "done"
children = ["out", "tidy"{warm}]
actions = []
cost = 0
doc = "Done."
"""


def _oven(warmup: bool = False) -> LoadedGraph:
    return loads(OVEN.replace("{warmup}", "1").replace("{warm}", ', "warm"' if warmup else ""),
                 "bake.toml")


def test_a_device_cycle_keeps_no_robot_busy() -> None:
    """While the oven bakes (a hyper-arc of devices, in the first robot's lane), robot a,
    which loaded it, tidies the bench beside it: robot b is busy with its first job."""
    feasibility = Timed(hold_s=0.05, holds={"warm_up": 1.0, "bake": 0.4})
    report = TaskPlanner(_oven(warmup=True), feasibility, mission="m", lanes=TWO_ROBOT_LANES).run()
    assert report.success
    assert frozenset({"bake", "tidy/a", "warm_up"}) in feasibility.together


def test_the_robot_standing_where_a_coming_step_starts_stays_for_it() -> None:
    """Robot a loaded the oven and stands at it: while it bakes, robot b tidies the bench
    (a's tidy is the file's first) and a, still there, takes the bread out after."""
    feasibility = Timed(hold_s=0.05, holds={"bake": 0.3})
    report = TaskPlanner(_oven(), feasibility, mission="m", lanes=TWO_ROBOT_LANES).run()
    assert report.success
    assert [r.hyperarc for r in feasibility.asked] == ["load/a", "bake", "tidy/b", "unload/a",
                                                       "finish"]


def test_a_verdict_for_a_robot_alike_strikes_only_its_same_step() -> None:
    """Habitat: a sample out of reach past its container for robot a is for robot b too;
    b's carry of it once the container is aside (the same actions, from other children) is
    another step, not struck."""
    loaded = load(GRAPHS / "habitat2.toml")
    instance = Instantiator(loaded).instantiate({"samples": 1, "glassware": 1})
    graph = AndOrGraph(instance.nodes, instance.root, instance.arcs, instance.leaves)
    arc = graph.arc("take_sample/1/a_right_arm")
    answer = ActionResult("r", Outcome.INFEASIBLE, FailureReason.NO_IK, alike=[
        Alike("pr2-b", {"a_base": "b_base", "a_right_arm": "b_right_arm"})])
    struck = strike_twins(0, graph, arc, answer)
    assert [a.hyperarc for a in struck] == ["take_sample/1/b_right_arm"]
    assert graph.arc("load_sample/1/b_right_arm").status is ArcStatus.PENDING


def test_the_alternative_to_a_failure_beside_a_running_one_waits_for_the_operator() -> None:
    """Robot b's carry fails while robot a's runs: nothing else starts beside a's (the
    alternative is not a companion), and once a's has ended the operator is asked about the
    alternative before it is sent."""
    asked: list[tuple[str, list[str]]] = []
    feasibility = Timed(fail=frozenset({"carry/2/b"}))

    def operator(pending: PendingDecision) -> DecisionTaken:
        asked.append((pending.proposal, [r.hyperarc for r in feasibility.asked]))
        return DecisionTaken(stamp=Stamp.from_ns(time.time_ns()), mission=pending.mission,
                             decision_id=pending.decision_id, kind=pending.kind,
                             proposal=pending.proposal, verdict=Verdict.APPROVE, by="test")

    report = TaskPlanner(_graph(), feasibility, mission="m", lanes=LANES,
                         operator=OperatorMode(kinds=[DecisionKind.ALTERNATIVE]),
                         decider=operator).run()
    assert report.success
    assert asked == [("carry/2/a", ["carry/1/a", "carry/2/b"])]
    assert [r.hyperarc for r in feasibility.asked][2] == "carry/2/a"
    assert not any({"carry/1/a", "carry/2/a"} <= t for t in feasibility.together)


def test_a_budget_counts_the_running_hyper_arcs_too() -> None:
    """At most three actions: robot a's first carry (two) runs, and robot b's (two more)
    would pass the limit with it, so it is not sent; the mission stops once a's ends."""
    feasibility = Timed()
    report = TaskPlanner(_graph(), feasibility, mission="m", lanes=LANES,
                         budgets=Budgets(actions=3)).run()
    assert not report.success and report.stopped is not None
    assert report.stopped.cause == "actions" and report.actions_executed == 2
    assert [r.hyperarc for r in feasibility.asked] == ["carry/1/a"]


def test_a_re_decision_takes_the_answers_up_in_their_recorded_order() -> None:
    """The live run's requests and answers, as a recording holds them (each request with
    those it went alongside), re-decide the same mission."""
    feasibility = Timed()
    live = TaskPlanner(_graph(), feasibility, mission="m", lanes=LANES).run()
    order = {r.request_id: i for i, r in enumerate(feasibility.answered)}
    results = {r.request_id: r for r in feasibility.answered}
    asked = feasibility.asked

    def calls(taken_up: dict[str, int]) -> list[RecordedCall]:
        out = []
        for index, request in enumerate(asked):
            later = next((k for k in range(index + 1, len(asked))
                          if request.request_id not in asked[k].alongside), len(asked))
            out.append(RecordedCall(request, results[request.request_id], False, index,
                                    (later, float(taken_up[request.request_id]))))
        return out

    recorded = RecordedDispatch(calls(order))
    again = TaskPlanner(_graph(), recorded, mission="m", lanes=LANES, dispatch=recorded).run()
    assert again.actions == live.actions and again.attempts == live.attempts == 4
    assert recorded.asked == recorded.answered == 4


def test_a_recording_puts_requests_published_out_of_order_back_in_the_order_sent() -> None:
    """Each request goes out on a thread of its own: robot b's, sent right after robot a's,
    may be published first. A request goes after those it names alongside."""
    a1 = ActionRequest("m-1", 0, "carry/1/a", [])
    b1 = ActionRequest("m-4", 0, "carry/2/b", [], alongside=["m-1"])
    a2 = ActionRequest("m-2", 0, "check", [], alongside=["m-4"])
    assert [r.request_id for r, _ in in_sent_order([(b1, 10), (a2, 11), (a1, 12)])] == [
        "m-1", "m-4", "m-2"]
    cycle = [(ActionRequest("x", 0, "p", [], alongside=["y"]), 1),
             (ActionRequest("y", 0, "q", [], alongside=["x"]), 2)]
    assert [r.request_id for r, _ in in_sent_order(cycle)] == ["x", "y"]  # as published


def test_a_resumed_mission_takes_up_the_journaled_answers_in_their_order(
        tmp_path: Path) -> None:
    """Killed while two hyper-arcs ran: the journal holds both requests, one answered; the
    resumed planner asks again only the other, with its id, and decides as before."""
    path = tmp_path / "m.jsonl"
    journal = MissionJournal(path)
    journal.begin(MissionRequest("run/m", "carry", {}, mission="m"), 1)
    first = Timed()
    whole = TaskPlanner(_graph(), first, mission="m", lanes=LANES,
                        dispatch=journaled(first, journal, concurrent=True)).run()
    log = MissionJournal(path).read()
    assert whole.success and log.pending == [] and len(log.results) == 4
    # Cut the journal after the first answer: the second request was in flight.
    sent = [r.request_id for r in first.asked]
    answered_first = log.results[0]
    cut = tmp_path / "cut.jsonl"
    kept, answers = [], 0
    for line in path.read_text().splitlines():
        if '"answered"' in line:
            answers += 1
            if answers > 1:
                break
        kept.append(line)
    cut.write_text("\n".join(kept) + "\n")
    cut_log = MissionJournal(cut).read()
    assert [r.request_id for r in cut_log.results] == [answered_first.request_id]
    assert [p.request_id for p in cut_log.pending] == [s for s in sent[:2]
                                                       if s != answered_first.request_id]
    second = Timed()
    resumed = TaskPlanner(_graph(), second, mission="m", lanes=LANES,
                          dispatch=journaled(second, MissionJournal(cut), True,
                                             cut_log.results)).run()
    assert resumed.success and resumed.actions == whole.actions
    assert answered_first.request_id not in {r.request_id for r in second.asked}
    assert cut_log.pending[0].request_id in {r.request_id for r in second.asked}


def test_a_replayed_answer_to_a_request_not_asked_is_refused() -> None:
    dispatch = Dispatch(Timed(), replay=[ActionResult("m-9", Outcome.SUCCEEDED)])
    with pytest.raises(ValueError, match="the graph changed since"):
        TaskPlanner(_graph(), Timed(), mission="m", lanes=LANES, dispatch=dispatch).run()
