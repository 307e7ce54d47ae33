"""Skills on the real PR2 in the Habitat lab (graphs/habitat.scene.toml): boxes picked from
above, a sample its container blocks, placement inside the steriliser through its open top,
drives with a load in hand, base poses chosen for the pick that follows, and devices that
refuse what is not inside them. Real IK, real OMPL planners (both arms and the base), the
ground-truth simulator and device cores; only the transport is left out."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest

from eaog.protocol.messages import (
    Action,
    ActionRequest,
    ExecuteRequest,
    FailureReason,
    KbUpdate,
    Outcome,
    Trajectory,
)
from tests.pr2 import BASE_JOINTS
from tests.support import RobotLink, TaskWorld, act, task_world


@pytest.fixture(scope="module")
def lab() -> Iterator[TaskWorld]:
    """One lab for the module's tests, which run in order as one experiment's steps."""
    with task_world("habitat", {"samples": 1, "glassware": 1}, seed=1) as world:
        yield world


def attempt(world: TaskWorld, rid: str, *actions: Action) -> tuple[Outcome, FailureReason,
                                                                    int | None, str]:
    result = world.tmpi.attempt(ActionRequest(rid, 0, rid, list(actions)))
    return result.outcome, result.reason, result.failed_action, result.detail


def truth(world: TaskWorld, oid: str) -> tuple[float, float, float]:
    pose = {o.object_id: o.pose for o in world.sim.ground_truth()}[oid]
    return pose.position.x, pose.position.y, pose.position.z


def test_a_sample_behind_its_container_cannot_be_taken_directly(lab: TaskWorld) -> None:
    before = truth(lab, "sample1")
    outcome, reason, failed, detail = attempt(
        lab, "direct", act("navigate", "base", to="workbench"),
        act("pick", "right_arm", object="sample1", at="workbench_slot1"))
    # Refused by geometry (every base pose of the area tried), before anything moved.
    assert (outcome, reason, failed) == (Outcome.INFEASIBLE, FailureReason.NO_IK, 1), detail
    assert lab.sim.base == (0.0, 0.0, 0.0) and truth(lab, "sample1") == before


def _aside_ok(world: TaskWorld, oid: str) -> None:
    """``oid`` stands in the aside row, off every spot the scene names (the homes it and
    the others come back to, the samples' slots) by an object's width and 2 cm."""
    x0, x1, y0, y1 = world.scene.regions["workbench_aside"]
    x, y, _ = truth(world, oid)
    assert x0 < x < x1 and y0 < y < y1, (x, y)
    width = max(o.size.x for o in world.scene.objects if o.object_id == oid)
    for name, (px, py, _) in world.scene.places.items():
        if name.startswith(("container_home", "workbench_slot")):
            assert math.hypot(x - px, y - py) >= width * math.sqrt(2) + 0.02 - 1e-3, name
    assert world.kb.holds("on", oid, "workbench_aside")


def test_the_container_set_aside_uncovers_the_sample(lab: TaskWorld) -> None:
    home = truth(lab, "container1")
    outcome, _, _, detail = attempt(
        lab, "aside", act("navigate", "base", to="workbench"),
        act("pick", "right_arm", object="container1", at="container_home1"),
        act("place", "right_arm", object="container1", at="workbench_aside"))
    assert outcome is Outcome.SUCCEEDED, detail
    _aside_ok(lab, "container1")
    x, y, _ = truth(lab, "container1")
    assert math.dist(home[:2], (x, y)) > 0.1
    assert lab.sim.holding("right_arm") is None


def _load(world: TaskWorld, rid: str, s: int, area: str
          ) -> tuple[Outcome, FailureReason, int | None, str]:
    """Carry sample ``s`` from its workbench slot into the steriliser with the right arm,
    the steriliser worked from ``area`` (habitat's lab, habitat2's steriliser_area)."""
    return attempt(world, rid, act("navigate", "base", to="workbench"),
                   act("pick", "right_arm", object=f"sample{s}", at=f"workbench_slot{s}"),
                   act("navigate", "base", to=area),
                   act("place", "right_arm", object=f"sample{s}", at="steriliser"))


def test_the_uncovered_sample_goes_into_the_steriliser_through_its_top(lab: TaskWorld) -> None:
    outcome, _, _, detail = _load(lab, "load", 1, "lab")
    assert outcome is Outcome.SUCCEEDED, detail
    x0, x1, y0, y1 = lab.scene.regions["steriliser"]
    x, y, z = truth(lab, "sample1")
    assert x0 < x < x1 and y0 < y < y1
    assert z == pytest.approx(lab.scene.places["steriliser"][2] + 0.025, abs=0.005)
    assert lab.kb.holds("in", "sample1", "steriliser")
    # The base drove, with the sample in hand, to the lab's area and faces the devices.
    area = lab.scene.areas["lab"]
    bx, by, byaw = lab.sim.base
    assert area.region[0] <= bx <= area.region[1] and area.region[2] <= by <= area.region[3]
    assert math.cos(byaw - area.facing) == pytest.approx(1.0)
    assert lab.tmpi.navigations >= 2


def test_a_hyper_arc_into_a_full_receptacle_is_refused_before_any_planning(
        lab: TaskWorld, monkeypatch: pytest.MonkeyPatch) -> None:
    """The steriliser made to hold one (sample1 is in it): a hyper-arc that would place a
    second there is refused for room at that place action, before one motion is planned or
    the base moves (the Task Planner puts such an arc off, often, as a task grows)."""
    assert lab.kb.holds("in", "sample1", "steriliser")
    monkeypatch.setitem(lab.scene.capacities, "steriliser", 1)
    base = lab.sim.base
    result = lab.tmpi.attempt(ActionRequest("full", 0, "full", [
        act("navigate", "base", to="side_table"),
        act("pick", "left_arm", object="glass1", at="side_table"),
        act("navigate", "base", to="lab"),
        act("place", "left_arm", object="glass1", at="steriliser")]))
    assert (result.outcome, result.reason, result.failed_action) == (
        Outcome.INFEASIBLE, FailureReason.NO_ROOM, 3), result.detail
    assert "steriliser is full: it holds 1 (sample1)" in result.detail
    assert result.attempts == 0 and lab.sim.base == base


def test_a_device_refuses_what_is_not_inside_it_before_anything_runs(lab: TaskWorld) -> None:
    cycles = lab.tmpi.device_cycles
    outcome, reason, failed, detail = attempt(
        lab, "glass-not-in", act("sterilise", "steriliser", object="glass1"))
    assert (outcome, reason, failed) == (Outcome.INFEASIBLE, FailureReason.NOT_INSIDE, 0)
    assert "glass1" in detail and lab.tmpi.device_cycles == cycles
    assert not lab.kb.holds("sterilised", "glass1")


def test_a_cycle_on_what_is_inside_enters_its_effect(lab: TaskWorld) -> None:
    outcome, _, _, detail = attempt(lab, "sterilise",
                                    act("sterilise", "steriliser", object="sample1"))
    assert outcome is Outcome.SUCCEEDED, detail
    assert lab.kb.holds("sterilised", "sample1")
    # The sample is not in the heater: it cannot be asked to work on it.
    outcome, reason, _, detail = attempt(lab, "not-in-heater",
                                         act("incubate", "heater", object="sample1"))
    assert (outcome, reason) == (Outcome.INFEASIBLE, FailureReason.NOT_INSIDE), detail


def test_the_container_returns_where_it_started(lab: TaskWorld) -> None:
    start = next(o for o in lab.scene.objects if o.object_id == "container1").pose.position
    outcome, _, _, detail = attempt(
        lab, "restore", act("navigate", "base", to="workbench"),
        act("pick", "left_arm", object="container1", at="workbench_aside"),
        act("place", "left_arm", object="container1", at="container_home1"))
    if outcome is not Outcome.SUCCEEDED:  # the left arm may not reach: the right one must
        outcome, _, _, detail = attempt(
            lab, "restore-right", act("navigate", "base", to="workbench"),
            act("pick", "right_arm", object="container1", at="workbench_aside"),
            act("place", "right_arm", object="container1", at="container_home1"))
    assert outcome is Outcome.SUCCEEDED, detail
    assert math.dist(truth(lab, "container1"), (start.x, start.y, start.z)) < 0.01


def test_a_base_pose_is_chosen_for_a_pick_the_area_centre_cannot_reach() -> None:
    """With six containers in the row, one set aside goes to an end of the bench: beyond
    what the right arm reaches from the middle of the area, within what it reaches from
    the pose the drive chooses for that pick."""
    with task_world("habitat", {"samples": 6, "glassware": 1}, seed=2) as world:
        outcome, _, _, detail = attempt(
            world, "aside", act("navigate", "base", to="workbench"),
            act("pick", "right_arm", object="container1", at="container_home1"),
            act("place", "right_arm", object="container1", at="workbench_aside"))
        assert outcome is Outcome.SUCCEEDED, detail
        _aside_ok(world, "container1")
        # The robot stands in the middle of the workbench's area, facing the bench...
        region = world.scene.areas["workbench"].region
        centre = [(region[0] + region[1]) / 2, (region[2] + region[3]) / 2, 0.0]
        drive = world.sim.execute(ExecuteRequest("to-centre", "base", Trajectory(
            list(BASE_JOINTS), [centre])))
        assert drive.outcome is Outcome.SUCCEEDED, drive.detail
        world.kb.update(KbUpdate("at-centre", "test",
                                 robots=RobotLink(world.sim).measured_states()))
        # ... from where the container, at the bench's end, is out of reach: IK says so.
        outcome, reason, _, detail = attempt(
            world, "from-centre", act("pick", "right_arm", object="container1",
                                      at="workbench_aside"))
        assert (outcome, reason) == (Outcome.INFEASIBLE, FailureReason.NO_IK), detail
        # Navigating first, the base goes towards that end of the bench and the pick succeeds.
        _, y, _ = truth(world, "container1")
        outcome, _, _, detail = attempt(
            world, "served", act("navigate", "base", to="workbench"),
            act("pick", "right_arm", object="container1", at="workbench_aside"))
        assert outcome is Outcome.SUCCEEDED, detail
        bx, by, _ = world.sim.base
        assert abs(by - y) < abs(centre[1] - y) - 0.2, (bx, by, y)
        assert world.sim.holding("right_arm") == "container1"


def _either_arm(world: TaskWorld, rid: str, oid: str, start: str, end: str
                ) -> tuple[Outcome, FailureReason, int | None, str]:
    """Drive to the workbench, pick ``oid`` at ``start`` and place it at ``end`` with the
    right arm, or else the left (the graph's two alternatives)."""
    result = None
    for arm in ("right_arm", "left_arm"):
        result = attempt(world, f"{rid}-{arm}", act("navigate", "base", to="workbench"),
                         act("pick", arm, object=oid, at=start),
                         act("place", arm, object=oid, at=end))
        if result[0] is Outcome.SUCCEEDED:
            break
    assert result is not None
    return result


def test_every_container_is_set_aside_by_geometry() -> None:
    """Three samples (the rule the aside spots once came from sent container 3 where the
    arm holding it could not reach): each container goes aside with whichever arm can, to
    a spot the placement finds off the others' homes (the way back home, once the sample
    has left, is the lab's restore test and every Habitat mission's)."""
    with task_world("habitat", {"samples": 3, "glassware": 1}, seed=7) as world:
        for s in (1, 2, 3):
            result = _either_arm(world, f"aside{s}", f"container{s}", f"container_home{s}",
                                 "workbench_aside")
            assert result[0] is Outcome.SUCCEEDED, result
            _aside_ok(world, f"container{s}")


def test_a_base_stops_clear_of_another_robot_and_is_put_off_where_it_stands() -> None:
    """Two PR2s (graphs/habitat2.two.scene.toml): the drive to the workbench stops where
    this PR2's footprint keeps ``ROBOT_CLEARANCE_M`` from pr2-b's, as pr2-b is measured;
    when pr2-b stands in the middle of the area, the drive is refused before anything
    moves, as no room (the Task Planner puts it off until pr2-b has driven away)."""
    from eaog.graphs.scene import GRAPHS_DIR, footprints_overlap
    from eaog.protocol.messages import RobotState
    from eaog.services.tmp_interface.skills.navigate import ROBOT_CLEARANCE_M

    def stand_b(world: TaskWorld, rid: str, pose: tuple[float, float, float]) -> None:
        world.kb.update(KbUpdate(rid, "test", robots={
            "pr2-b": RobotState(list(BASE_JOINTS), list(pose))}))

    size = (0.668, 0.668)
    with task_world(str(GRAPHS_DIR / "habitat2.two.scene.toml"),
                    {"samples": 1, "glassware": 1}) as world:
        stand_b(world, "b-middle", (0.9, 0.0, 0.0))
        outcome, reason, failed, detail = attempt(
            world, "full", act("navigate", "base", to="workbench"))
        assert (outcome, reason, failed) == (Outcome.INFEASIBLE, FailureReason.NO_ROOM, 0)
        assert "pr2-b stands there" in detail and world.sim.base == (0.0, 0.0, 0.0)
        b = (0.9, 0.42, 0.0)  # at the area's left end: room at its right end
        stand_b(world, "b-left", b)
        outcome, _, _, detail = attempt(world, "room", act("navigate", "base", to="workbench"))
        assert outcome is Outcome.SUCCEEDED, detail
        assert world.tmpi.crowded  # its answer depended on pr2-b: no verdict to share
        assert footprints_overlap(world.sim.base, size, b, size) <= -ROBOT_CLEARANCE_M + 1e-3
        assert world.sim.base[1] < -0.3, world.sim.base


def test_a_container_whose_free_spot_is_across_the_bench_goes_there() -> None:
    """habitat2 at six samples (its workbench area as wide as the bench): with containers
    1, 2, 4 and 5 aside, container 6's nearest free spot is across the bench, 1.5 m away. A
    base pose between the two reaches neither (each was found out of reach, ``no_ik``, and
    the mission failed graph after graph): the drive serves the pick (``ONE_STAND_M``), and
    the base drives again within the workbench's area for the place."""
    with task_world("habitat2", {"samples": 6, "glassware": 1}, seed=0) as world:
        for s in (1, 2, 4, 5):
            result = _either_arm(world, f"aside{s}", f"container{s}", f"container_home{s}",
                                 "workbench_aside")
            assert result[0] is Outcome.SUCCEEDED, result
        drives = world.tmpi.navigations
        result = _either_arm(world, "aside6", "container6", "container_home6",
                             "workbench_aside")
        assert result[0] is Outcome.SUCCEEDED, result
        assert world.tmpi.navigations == drives + 2
        _aside_ok(world, "container6")
        assert abs(truth(world, "container6")[1] - 0.55) > 1.0  # across the bench


def test_a_base_stands_again_within_its_area_for_a_place_its_pick_s_stand_cannot_reach(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A sample at the steriliser's far end and the heater, 0.85 m apart, from one stand in
    the lab's area: no pose serves both the pick and the place (Habitat at six samples put
    sample 6 there, and its incubation failed graph after graph). The base drives again
    within the area the graph sent it to, between the two, and the hyper-arc succeeds."""
    with task_world("habitat", {"samples": 1, "glassware": 1}, seed=1) as world:
        result = _either_arm(world, "aside", "container1", "container_home1", "workbench_aside")
        assert result[0] is Outcome.SUCCEEDED, result
        x0, x1, _, y1 = world.scene.regions["steriliser"]
        with monkeypatch.context() as far:  # the steriliser's far half only, for this load
            far.setitem(world.scene.regions, "steriliser", (x0, x1, y1 - 0.12, y1))
            outcome, _, _, detail = _load(world, "load", 1, "lab")
            assert outcome is Outcome.SUCCEEDED, detail
        assert truth(world, "sample1")[1] > y1 - 0.13
        drives = world.tmpi.navigations
        outcome, _, _, detail = attempt(
            world, "incubate", act("navigate", "base", to="lab"),
            act("pick", "right_arm", object="sample1", at="steriliser"),
            act("place", "right_arm", object="sample1", at="heater"))
        assert outcome is Outcome.SUCCEEDED, detail
        assert world.tmpi.navigations == drives + 2
        assert world.kb.holds("in", "sample1", "heater")
        area = world.scene.areas["lab"].region
        bx, by, _ = world.sim.base
        assert area[0] <= bx <= area[1] and area[2] <= by <= area[3]


def test_a_container_set_aside_far_from_its_home_is_taken_from_its_own_stand() -> None:
    """habitat2 at six samples, containers 1-5 set aside in turn: container 3 stands aside
    near the bench's end, over 0.8 m from its home, near enough for one base pose to weigh
    both the pick and the place (``ONE_STAND_M``). Once sample 3 has left, every such pose
    between the two reached neither (with two robots the mission failed graph after
    graph): the poses serving the pick alone take turns with them, and the place is
    served after a drive within the workbench's area."""
    with task_world("habitat2", {"samples": 6, "glassware": 1}, seed=0) as world:
        for s in range(1, 6):
            result = _either_arm(world, f"aside{s}", f"container{s}", f"container_home{s}",
                                 "workbench_aside")
            assert result[0] is Outcome.SUCCEEDED, result
        home = world.scene.places["container_home3"]
        assert math.dist(truth(world, "container3")[:2], home[:2]) > 0.8
        outcome, _, _, detail = _load(world, "load3", 3, "steriliser_area")
        assert outcome is Outcome.SUCCEEDED, detail
        result = _either_arm(world, "back3", "container3", "workbench_aside", "container_home3")
        assert result[0] is Outcome.SUCCEEDED, result
        assert math.dist(truth(world, "container3")[:2], home[:2]) < 0.01
