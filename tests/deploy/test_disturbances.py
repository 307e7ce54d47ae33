"""Missions under disturbances (``services/disturb.py``), with the real simulator,
perception, KB and planners composed in process: a disturbed mission ends right on ground
truth or says it failed, never a success claimed on a wrong world."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from eaog.deploy.bench.robustness import robustness
from eaog.deploy.mission import StackError, run_hanoi, run_task
from eaog.protocol.messages import Outcome
from eaog.services.disturb import DisturbancePlan, Move, Slip
from eaog.services.program import UsageError
from eaog.services.world.node import PROGRAM as WORLD
from tests.conftest import REPO


def test_a_disk_moved_between_moves_is_noticed_and_the_mission_recovers_on_ground_truth(
        ) -> None:
    """disk2 is pushed 1.6 cm after the robot's 4th look (the end of the first move's
    handover): the next hyper-arc, planned on the belief from before, touches it and
    fails; the look after it sees disk2 elsewhere twice, the KB moves it past its gate,
    and the planner's alternative and expansion finish the tower from where disk2 is."""
    plan = DisturbancePlan(0, [Move("disk2", 0.015, 0.005, after=4)])
    result = run_hanoi(3, seed=0, in_process=True, progress=None, disturb=plan)
    assert [(d.kind, d.object, d.when) for d in result.disturbances] == [
        ("move", "disk2", "after look 4")]
    assert "stopped" not in result.disturbances[0].detail  # pushed the whole way
    assert result.relocated >= 1  # the KB took the new pose
    assert result.success and result.final_state_ok, result.message
    assert result.final_stacks == {"A": [], "B": [], "C": [3, 2, 1]}
    # Recovery is visible: the failed move's graph expanded (saying why: the collision with
    # disk2 where the belief did not have it), and the move taken instead costs moves.
    assert result.expansions and all(e["reason"] for e in result.expansions)
    assert "disk2" in result.expansions[0]["reason"]
    assert result.depth == len(result.moves) + len(result.expansions) > result.optimal_depth


def test_a_disk_pushed_under_the_finished_tower_is_uncovered_reseated_and_restacked(
        ) -> None:
    """disk3, at the bottom of the tower on rod C, is pushed 3 cm off the rod's axis after
    the 17th look (seed 6 of the robustness bench, which ended "at no place" before the
    file had a recovery): threaded on the rod still, it is seen off its axis; the hanoi
    domain takes disks 2 and 1 off it, the file's recovery re-seats it from where it is
    seen, and the tower is rebuilt, judged right on ground truth."""
    plan = DisturbancePlan(6, [Move("disk3", -0.0068, -0.0292, after=17)])
    result = run_hanoi(3, seed=6, in_process=True, progress=None, disturb=plan)
    assert [(d.kind, d.object) for d in result.disturbances] == [("move", "disk3")]
    assert result.success and result.final_state_ok, result.message
    assert result.final_stacks == {"A": [], "B": [], "C": [3, 2, 1]}
    reseats = [m for m in result.moves if m.get("reseat")]
    assert [(m["disk"], m["to"]) for m in reseats] == [(3, "C")]
    assert [(r.seen.object, r.seen.place, r.succeeded) for r in result.recoveries] == [
        ("disk3", "rodC", True)]
    assert result.recoveries[0].seen.off_m > 0.02


def test_a_box_pushed_across_the_bin_is_still_in_it_at_the_goal_look() -> None:
    """tidy: box1 is pushed 2 cm inside the bin after it was put there. Seen through the
    bin's walls the box is never sharp enough for the KB to move it, so the look at the
    goal sees it outside the KB's gate; where it was seen is still in the bin, so the goal
    holds either way, and the ground truth agrees."""
    plan = DisturbancePlan(1, [Move("box1", -0.02, -0.0005, after=2)])
    result = run_task("tidy", {}, seed=1, in_process=True, progress=None, disturb=plan)
    assert [(d.kind, d.object) for d in result.disturbances] == [("move", "box1")]
    assert result.success and result.final_state_ok, result.message
    assert result.verification is not None
    box = next(c for c in result.verification.checks if c.object == "box1")
    assert box.ok and box.detail == "seen elsewhere in it than believed: in it either way"


@pytest.mark.slow
def test_a_grasp_that_slips_fails_its_hyper_arc_and_the_mission_ends_right_or_says_so(
        ) -> None:
    """Half of the grasps slip (seeded): each slip is the robot's ``not_held``, the Task
    Planner takes the alternative or expands, and the mission's claim matches the ground
    truth either way."""
    plan = DisturbancePlan(1, [Slip(p=0.5)])
    result = run_hanoi(2, seed=0, in_process=True, progress=None, disturb=plan)
    slips = [d for d in result.disturbances if d.kind == "slip"]
    assert slips, result.disturbances
    assert any("slipped" in str(a["detail"]) for a in result.alternatives)
    assert result.success == result.final_state_ok, result.message
    if not result.success:
        assert result.message  # it says why


@pytest.mark.slow
def test_a_container_pushed_after_its_last_look_is_seen_at_the_goal_and_put_back(
        ) -> None:
    """Container 2 is pushed 2 cm after the mission's last look at it (it stands restored
    at the workbench; the robot is at the experiment bench): every hyper-arc succeeds, so
    the graph's goal is reached symbolically. The look at the goal drives back to the
    workbench and sees the container off its place; the file's recovery takes it from
    where it is seen and sets it back, and the next look holds: right on ground truth."""
    plan = DisturbancePlan(17, [Move("container2", 0.0128, 0.0154, after=16)])
    result = run_task("habitat", {}, seed=17, in_process=True, progress=None, disturb=plan)
    assert [(d.kind, d.object) for d in result.disturbances] == [("move", "container2")]
    assert result.success and result.final_state_ok, result.message
    assert [(r.seen.object, r.seen.place, r.at, r.succeeded) for r in result.recoveries] == [
        ("container2", "container_home2", "goal", True)]
    assert result.verification is not None and result.verification.outcome is Outcome.SUCCEEDED


def test_a_plan_naming_an_unknown_object_is_refused_before_anything_runs(tmp_path: Path
                                                                         ) -> None:
    plan = DisturbancePlan(0, [Move("disk7", 0.01, 0.0)])
    with pytest.raises(ValueError, match="'disk7' is not in the scene; the scene's movable "
                       "objects are disk1, disk2, disk3"):
        run_hanoi(3, seed=0, in_process=True, progress=None, disturb=plan)
    bad = tmp_path / "bad.toml"
    bad.write_text('[[disturbance]]\nkind = "move"\nobject = "disk7"\ndx = 0.01\ndy = 0.0\n')
    done = subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "run", "hanoi",
                           "--in-process", "--disturb", str(bad)], cwd=REPO,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2 and "'disk7' is not in the scene" in done.stderr
    assert "[graph" not in done.stderr  # no hyper-arc was tried
    # The world service refuses it too (what the supervisor checks before starting any).
    with pytest.raises(UsageError, match="'disk7' is not in the scene"):
        WORLD.check(["--task", "hanoi", "--params", "disks=3", "--disturb", str(bad)])
    # A running stack's robot was started as it was: a plan for it is refused, not ignored.
    with pytest.raises(StackError, match="--disturb needs a stack brought up"):
        run_hanoi(3, connect="tcp/127.0.0.1:9", progress=None,
                  disturb=DisturbancePlan(0, [Move("disk1", 0.01, 0.0)]))


def test_the_robustness_bench_reports_every_level(tmp_path: Path) -> None:
    code = robustness("hanoi", {"disks": 2}, "move", [0.01], [0], tmp_path)
    data = json.loads((tmp_path / "robustness-hanoi-move.json").read_text())
    assert code == 0
    assert data["kind"] == "move" and data["seeds"] == [0] and data["mode"] == "in-process"
    reference, level = data["rows"]
    assert reference["level"] is None and level["level"] == 0.01
    for key in ("success_rate", "wrong_final_states", "said_failed", "not_verified",
                "expansions_median", "extra_actions_median", "mission_s_median",
                "extra_mission_s_median", "relocated", "applied", "errors"):
        assert key in level, key
    assert level["wrong_final_states"] == 0 and level["errors"] == 0
    run = level["runs_detail"][0]
    assert run["plan"] and run["plan"][0].startswith("move disk")
    table = (tmp_path / "robustness-hanoi-move.md").read_text()
    assert "| none |" in table and "| 0.01 |" in table


def test_a_stack_mission_of_the_bench_brings_its_router_up_on_a_free_port(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Two benches on one machine collided on the profile's port: every mission of the
    second failed before it started. Each stack mission takes a free loopback port, as
    `eaog run` does; in process there is no router to place."""
    from eaog.deploy import mission
    from eaog.deploy.bench import robustness as bench
    from eaog.deploy.profile import DEFAULT_PROFILE, load_profile

    asked: list[object] = []

    def fake_run(*args: object, profile: object, **kwargs: object) -> object:
        asked.append(profile)
        raise RuntimeError("not run")  # counted as an error by the bench

    monkeypatch.setattr(mission, "run_task", fake_run)
    for stack in (True, True, False):
        assert "not run" in bench._mission("hanoi", {"disks": 2}, 0, None, stack)["error"]
    default = load_profile(DEFAULT_PROFILE).router.endpoint
    first, second, in_process = asked
    endpoints = [p.router.endpoint for p in (first, second)]  # type: ignore[attr-defined]
    assert all(e.startswith("tcp/127.0.0.1:") and e != default for e in endpoints)
    assert in_process == DEFAULT_PROFILE
