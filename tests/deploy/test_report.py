"""A task's end judged by its scene's goals: on ground truth (at a place, restored within 1 cm
and 5 degrees, a square box's quarter turn being no turn) and in the KB (device facts)."""

from __future__ import annotations

import math

import msgspec
import pytest

from eaog.graphs.scene import goal_checks, scene_of
from eaog.protocol.messages import Fact, GoalCheck, ObjectState, Pose, Quat, Vec3

SCENE = scene_of("habitat", {"samples": 1, "glassware": 1})


def moved(obj: ObjectState, dx: float = 0.0, dy: float = 0.0, z: float | None = None,
          yaw: float = 0.0) -> ObjectState:
    p = obj.pose.position
    return msgspec.structs.replace(obj, pose=Pose(
        Vec3(p.x + dx, p.y + dy, p.z if z is None else z),
        Quat(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))))


def checks(truth: list[ObjectState], facts: list[Fact]) -> dict[tuple[str, str], GoalCheck]:
    return {(c.object, c.check): c for c in goal_checks(SCENE, truth, facts)}


def test_the_start_is_not_the_goal_but_the_container_is_home() -> None:
    found = checks(list(SCENE.objects), [])
    assert not found[("sample1", "at experiment_bench")].ok
    assert not found[("sample1", "sterilised")].ok
    restored = found[("container1", "restored")]
    assert restored.ok and restored.error_mm == pytest.approx(0.0)


def test_every_goal_met() -> None:
    bench = SCENE.places["experiment_bench"]
    by_id = {o.object_id: o for o in SCENE.objects}
    truth = [o for o in SCENE.objects if o.object_id not in ("sample1", "glass1")]
    for oid, dy in (("sample1", -0.1), ("glass1", 0.1)):
        obj = by_id[oid]
        truth.append(moved(obj, bench[0] - obj.pose.position.x + 0.0,
                           bench[1] - obj.pose.position.y + dy, z=bench[2] + obj.size.z / 2))
    facts = [Fact("sterilised", ["sample1"]), Fact("incubated", ["sample1"]),
             Fact("sterilised", ["glass1"])]
    assert all(c.ok for c in goal_checks(SCENE, truth, facts))


@pytest.mark.parametrize(("dx", "yaw_deg", "ok"), [
    (0.005, 0.0, True), (0.02, 0.0, False), (0.0, 4.0, True), (0.0, 10.0, False),
    (0.0, 90.0, True),  # a square container a quarter turn round looks as it was
])
def test_a_container_is_restored_within_1_cm_and_5_degrees(dx: float, yaw_deg: float,
                                                           ok: bool) -> None:
    truth = [moved(o, dx=dx, yaw=math.radians(yaw_deg)) if o.object_id == "container1" else o
             for o in SCENE.objects]
    restored = checks(truth, [])[("container1", "restored")]
    assert restored.ok is ok
    assert restored.error_mm == pytest.approx(1000 * dx, abs=1e-6)


def test_a_failed_run_says_which_kind_of_failure_it_was() -> None:
    """What ``eaog run`` exits with and its JSON report's ``failure`` come from this."""
    from eaog.deploy.report import FAILURE_KINDS, failure_kind
    from eaog.protocol.messages import MissionReport, MissionResult, Outcome, SafeStop

    def report(success: bool, stopped: SafeStop | None = None) -> MissionReport:
        return MissionReport("tidy", {}, success, 1, 2, 2, 0.0, 0.0, 0.0, 1.0, stopped=stopped)

    def result(outcome: Outcome, mission: MissionReport | None) -> MissionResult:
        return MissionResult("m", outcome, mission, "why")

    kinds = [
        failure_kind(result(Outcome.REJECTED, None), False, None),
        failure_kind(result(Outcome.FAILED, report(False)), False, None),
        failure_kind(result(Outcome.FAILED, report(False, SafeStop("wall_s", "out"))), False,
                     None),
        failure_kind(result(Outcome.FAILED, report(False, SafeStop("operator", "stop"))),
                     False, None),
        failure_kind(result(Outcome.FAILED, None), False, None),  # the planner never answered
        failure_kind(result(Outcome.SUCCEEDED, report(True)), False, None),
    ]
    assert kinds == ["input", "infeasible", "budget", "operator", "fault", "final_state"]
    assert set(kinds) == set(FAILURE_KINDS)
    assert failure_kind(result(Outcome.SUCCEEDED, report(True)), True, None) is None
    assert failure_kind(result(Outcome.SUCCEEDED, report(True)), True, "robot gave up") == \
        "fault"
