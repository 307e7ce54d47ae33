"""What the world moved that no hand took (graphs/habitat.scene.toml, real PR2, real
planners): the symbolic state keeps it where the graph put it, displaced from there; and a
receptacle's second object goes where a grasp still fits."""

from __future__ import annotations

from collections.abc import Iterator

import msgspec
import pytest

from eaog.protocol.messages import ActionRequest, KbUpdate, Outcome, Pose, Vec3
from eaog.services.tmp_interface.skills.objects import ROOMY_M, ObjectSkill
from eaog.services.tmp_interface.state import PlanState
from tests.support import TaskWorld, act, task_world


@pytest.fixture(scope="module")
def lab() -> Iterator[TaskWorld]:
    with task_world("habitat", {"samples": 1, "glassware": 1}, seed=2) as world:
        yield world


def test_the_second_object_of_a_receptacle_goes_where_a_grasp_fits(lab: TaskWorld) -> None:
    """The heater's middle taken, the spot with most room to every wall is on a diagonal,
    7 cm from two walls: a grasp closing along either axis meets a wall there. One on the
    middle line, with a hand's room along it, comes first."""
    world = PlanState.from_snapshot(lab.kb.snapshot(), lab.tmpi.joint_names, {},
                                    lab.tmpi.reach.model, robot=lab.tmpi.reach.robot_id)
    x, y, z = lab.scene.places["heater"]
    world.poses["glass1"] = ((x, y, z + 0.03), world.poses["glass1"][1])
    skill = next(k for k in lab.tmpi.skills if isinstance(k, ObjectSkill))
    spots = skill._spots("left_arm", "sample1", "heater", world)
    assert spots, "no free spot beside the glass"
    x0, x1, y0, y1 = lab.scene.regions["heater"]
    sx, sy, _ = spots[0]
    along = max(min(sx - x0, x1 - sx), min(sy - y0, y1 - sy))
    assert along >= ROOMY_M - 0.015, (spots[0], along)  # the 3 cm grid: to 1.5 cm


def test_what_no_hand_took_keeps_its_place_wherever_it_is_seen(lab: TaskWorld) -> None:
    """container1 misplaced 5 cm towards the row containers are set aside in stands in that
    row's region: a hyper-arc that does not take it leaves it on its home in the symbolic
    state, displaced from there, so its own pick "at" its home takes it from where it is."""
    snapshot = lab.kb.snapshot()
    obj = next(o for o in snapshot.objects if o.object_id == "container1")
    dx, dy = -0.046, -0.020
    assert lab.sim._shift("container1", dx, dy) is None
    p = obj.pose.position
    lab.kb.update(KbUpdate("misplaced", "perception", objects=[msgspec.structs.replace(
        obj, pose=Pose(Vec3(p.x + dx, p.y + dy, p.z), obj.pose.orientation))]))
    skill = next(k for k in lab.tmpi.skills if isinstance(k, ObjectSkill))
    world = PlanState.from_snapshot(lab.kb.snapshot(), lab.tmpi.joint_names, {},
                                    lab.tmpi.reach.model, robot=lab.tmpi.reach.robot_id)
    assert skill.where(world, "container1") == "workbench_aside"  # what makes this case

    drive = lab.tmpi.attempt(ActionRequest("drive", 0, "drive",
                                           [act("navigate", "base", to="workbench")]))
    assert drive.outcome is Outcome.SUCCEEDED, drive.detail
    assert lab.kb.holds("on", "container1", "container_home1")
    assert not lab.kb.holds("on", "container1", "workbench_aside")
    assert [(d.object, d.place) for d in drive.displaced] == [("container1", "container_home1")]

    aside = lab.tmpi.attempt(ActionRequest("aside", 0, "aside", [
        act("navigate", "base", to="workbench"),
        act("pick", "right_arm", object="container1", at="container_home1"),
        act("place", "right_arm", object="container1", at="workbench_aside")]))
    assert aside.outcome is Outcome.SUCCEEDED, aside.detail
    assert lab.kb.holds("on", "container1", "workbench_aside")
    assert not lab.kb.holds("on", "container1", "container_home1")
