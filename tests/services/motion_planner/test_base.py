"""The base as a motion-planning agent: SE(2) drives around the furniture, on the real PR2
model in pybullet, with the right reason when the start or goal is in collision."""

from __future__ import annotations

import math
from collections.abc import Iterator
from itertools import pairwise

import pytest

from eaog.graphs.robot import shipped_robot
from eaog.protocol.messages import (
    BoxShape,
    FailureReason,
    JointGoal,
    KbSnapshot,
    ObjectState,
    Outcome,
    PlanRequest,
    Pose,
    PoseGoal,
    Stamp,
    Vec3,
)
from eaog.services.motion_planner.base import BasePlanner, BasePlannerConfig
from tests.pr2 import BASE_JOINTS

PR2_MODEL = shipped_robot("pr2")

#: A bench across the way: 2 m wide, from y = -1 to 1, at x = 1.2.
BENCH = ObjectState(object_id="bench", category="table", pose=Pose(Vec3(1.2, 0.0, 0.4)),
                    size=Vec3(0.5, 2.0, 0.8), shape=BoxShape(Vec3(0.25, 1.0, 0.4)))


@pytest.fixture(scope="module")
def planner() -> Iterator[BasePlanner]:
    with BasePlanner(PR2_MODEL, BasePlannerConfig(bounds=(-1.5, 3.5, -2.5, 2.5))) as planner:
        planner.update_world(KbSnapshot(revision=1, stamp=Stamp(0), objects=[BENCH]))
        yield planner


def request(rid: str, start: list[float], goal: list[float], revision: int = 1) -> PlanRequest:
    return PlanRequest(request_id=rid, agent="base", start=start, goal=JointGoal(goal),
                       seed=3, kb_revision=revision)


def test_a_drive_goes_around_the_bench(planner: BasePlanner) -> None:
    result = planner.plan(request("around", [0.0, 0.0, 0.0], [2.4, 0.0, math.pi]))
    assert result.outcome is Outcome.SUCCEEDED, result.detail
    assert result.trajectory is not None and result.trajectory.joint_names == list(BASE_JOINTS)
    points = result.trajectory.points
    assert points[0] == [0.0, 0.0, 0.0] and points[-1][:2] == [2.4, 0.0]
    assert math.cos(points[-1][2] - math.pi) == pytest.approx(1.0)
    # Around, not through: somewhere beyond the bench's end, every waypoint clear of it.
    assert max(abs(q[1]) for q in points) > 1.0
    assert all(planner.in_the_way(q) is None for q in points)
    steps = [(math.dist(a[:2], b[:2]), abs(b[2] - a[2])) for a, b in pairwise(points)]
    assert max(s for s, _ in steps) <= 0.05 + 1e-9 and max(t for _, t in steps) <= 0.1 + 1e-9


def test_a_turn_takes_the_short_way_round(planner: BasePlanner) -> None:
    result = planner.plan(request("turn", [0.0, 0.0, 3.0], [0.0, 0.0, -3.0]))
    assert result.outcome is Outcome.SUCCEEDED and result.trajectory is not None
    yaws = [q[2] for q in result.trajectory.points]
    assert abs(yaws[-1] - yaws[0]) < 0.3  # 0.28 rad through pi, not 6 rad the other way


@pytest.mark.parametrize(("start", "goal", "reason", "words"), [
    ([1.2, 0.0, 0.0], [2.4, 0.0, 0.0], FailureReason.START_IN_COLLISION, "of bench"),
    ([0.0, 0.0, 0.0], [1.0, 0.5, 0.0], FailureReason.GOAL_IN_COLLISION, "of bench"),
])
def test_start_or_goal_in_collision_names_the_object(planner: BasePlanner, start: list[float],
                                                     goal: list[float], reason: FailureReason,
                                                     words: str) -> None:
    result = planner.plan(request("blocked", start, goal))
    assert (result.outcome, result.reason) == (Outcome.INFEASIBLE, reason)
    assert words in result.detail and result.trajectory is None


def test_requests_it_cannot_plan_are_rejected(planner: BasePlanner) -> None:
    outside = planner.plan(request("outside", [0.0, 0.0, 0.0], [9.0, 0.0, 0.0]))
    assert (outside.outcome, outside.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
    assert "outside the room" in outside.detail
    short = planner.plan(request("short", [0.0, 0.0], [1.0, 0.0, 0.0]))
    assert short.reason is FailureReason.INVALID_REQUEST and "3 finite" in short.detail
    pose = planner.plan(PlanRequest(request_id="pose", agent="base", start=[0.0, 0.0, 0.0],
                                    goal=PoseGoal(Pose(Vec3(1, 1, 0)))))
    assert pose.reason is FailureReason.INVALID_REQUEST
    arm = planner.plan(PlanRequest(request_id="arm", agent="left_arm", start=[0.0] * 3,
                                   goal=JointGoal([0.0] * 3)))
    assert arm.reason is FailureReason.INVALID_REQUEST and "drives the base" in arm.detail
    with BasePlanner(PR2_MODEL) as empty:
        stale = empty.plan(request("none", [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]))
        assert stale.reason is FailureReason.STALE_REVISION


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match="bounds"):
        BasePlannerConfig(bounds=(1.0, 0.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="unknown planner"):
        BasePlannerConfig(planner="Teleport")


def test_the_base_planner_serves_over_a_node_with_the_knowledge_bases_world() -> None:
    """``eaog service motion_planner --agent base`` and the KB, composed over an in-process
    network: the base drives back from the Hanoi table; into the table it may not."""
    from eaog.protocol import keys
    from eaog.services.transport import Node
    from tests.support import services_in_process

    with services_in_process(("knowledge_base", ["--params", "disks=1"]),
                             ("motion_planner", ["--params", "disks=1", "--robot", "pr2",
                                                 "--agent", "base"])
                             ) as transport, \
            Node(transport, name="test") as client:
        client.wait_for(["knowledge_base", "motion_planner_pr2_base"], 60)
        back = client.call(keys.PLAN, request("back", [0.0, 0.0, 0.0],
                                              [-1.0, 0.0, math.pi / 2], 0), robot="pr2",
                            agent="base")
        assert back.outcome is Outcome.SUCCEEDED, back.detail
        assert back.trajectory is not None and back.trajectory.points[-1][0] == -1.0
        into = client.call(keys.PLAN, request("into", [0.0, 0.0, 0.0],
                                              [0.66, 0.0, 0.0], 0), robot="pr2",
                            agent="base")
        assert (into.outcome, into.reason) == (Outcome.INFEASIBLE,
                                               FailureReason.GOAL_IN_COLLISION)
        assert "table" in into.detail


def test_the_base_stands_free_in_every_habitat_area_and_drives_between_them() -> None:
    """The Habitat scene's areas are floor the PR2 fits on; a drive from the workbench to the
    lab's devices goes through the room."""
    from eaog.graphs.scene import scene_of

    scene = scene_of("habitat", {"samples": 2, "glassware": 1})
    assert scene.room is not None
    with BasePlanner(PR2_MODEL, BasePlannerConfig(bounds=scene.room)) as base:
        base.update_world(KbSnapshot(revision=1, stamp=Stamp(0), objects=list(scene.objects)))
        for name, area in scene.areas.items():
            x0, x1, y0, y1 = area.region
            for x, y in ((x0, y0), (x0, y1), (x1, y0), (x1, y1), ((x0 + x1) / 2,
                                                                   (y0 + y1) / 2)):
                assert base.in_the_way((x, y, area.facing)) is None, (name, x, y)
        bench, lab = scene.areas["workbench"], scene.areas["lab"]
        drive = base.plan(request("to-lab", [bench.region[0], 0.0, bench.facing],
                                  [lab.region[1], 0.0, lab.facing]))
        assert drive.outcome is Outcome.SUCCEEDED, drive.detail
        assert drive.trajectory is not None and len(drive.trajectory.points) > 30


def test_the_tiagos_base_drives_around_the_bench_as_the_pr2s_does() -> None:
    """The TIAGo's PMB-2, planned as holonomic SE(2) like the PR2's base (its robot file):
    its drive goes around the bench, every waypoint clear of it."""
    tiago = shipped_robot("tiago")
    with BasePlanner(tiago, BasePlannerConfig(bounds=(-1.5, 3.5, -2.5, 2.5))) as planner:
        planner.update_world(KbSnapshot(revision=1, stamp=Stamp(0), objects=[BENCH]))
        result = planner.plan(request("around", [0.0, 0.0, 0.0], [2.4, 0.0, math.pi]))
        assert result.outcome is Outcome.SUCCEEDED, result.detail
        assert result.trajectory is not None
        assert result.trajectory.joint_names == list(tiago.base_joints)
        points = result.trajectory.points
        assert points[-1][:2] == [2.4, 0.0] and max(abs(q[1]) for q in points) > 1.0
        assert all(planner.in_the_way(q) is None for q in points)
