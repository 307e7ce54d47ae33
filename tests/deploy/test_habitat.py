"""The paper's second benchmark for real: the Habitat lab on the service stack (a process per
service, the base's motion planner and both devices among them), judged on the robot's
ground truth; and a task made of nothing but a graph file and a scene file."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from eaog.deploy.mission import run_task
from eaog.deploy.report import TaskRun
from tests.conftest import REPO
from tests.support import free_port

#: Bound on one small Habitat mission with the stack's start and stop (about 25 s here).
MISSION_S = 400.0


def _run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "run", *args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=MISSION_S,
                          check=False)


@pytest.mark.slow
def test_habitat_past_its_defaults_on_the_stack(tmp_path: Path) -> None:
    """Three samples and two glasses, seed 7: where the aside spots of a fixed rule sent
    container 3 out of the arm's reach (FAILED after 9 expansions, all no_ik). Each
    container goes aside where the arm that holds it reaches, and comes back."""
    report = tmp_path / "habitat.json"
    done = _run(tmp_path, "habitat", "--param", "samples=3", "--param", "glassware=2",
                "--seed", "7", "--port", str(free_port()), "--json", str(report))
    assert done.returncode == 0, done.stderr[-4000:]
    r: dict[str, Any] = json.loads(report.read_text(encoding="utf-8"))
    assert r["success"] and r["final_state_ok"] and r["failure"] is None
    assert len(r["checks"]) == 19 and all(c["ok"] for c in r["checks"])
    restored = [c for c in r["checks"] if c["check"] == "restored"]
    assert len(restored) == 3 and all(c["error_mm"] < 10.0 for c in restored)
    assert r["messages"]["sent"] == r["messages"]["recorded"]


@pytest.mark.integration
def test_habitat_with_one_sample_and_one_glass_on_the_stack(tmp_path: Path) -> None:
    report = tmp_path / "habitat.json"
    done = _run(tmp_path, "habitat", "--param", "samples=1", "--param", "glassware=1",
                "--port", str(free_port()), "--json", str(report))
    assert done.returncode == 0, done.stderr[-4000:]
    r: dict[str, Any] = json.loads(report.read_text(encoding="utf-8"))
    assert r["mode"] == "stack" and r["success"] and r["final_state_ok"]
    # Judged on ground truth and the KB: each goal of the scene, the container restored.
    checks = {(c["object"], c["check"]): c for c in r["checks"]}
    assert {("sample1", "at experiment_bench"), ("sample1", "sterilised"),
            ("sample1", "incubated"), ("glass1", "at experiment_bench"),
            ("glass1", "sterilised"), ("container1", "restored")} <= set(checks)
    assert all(c["ok"] for c in r["checks"])
    assert checks[("container1", "restored")]["error_mm"] < 10.0
    # One process per service: a motion planner for the base, a process per device.
    names = {s["name"] for s in r["services"]}
    assert {"motion_planner_pr2_right_arm", "motion_planner_pr2_left_arm",
            "motion_planner_pr2_base", "device_steriliser", "device_heater", "robot_pr2"} <= names
    assert len({s["pid"] for s in r["services"]}) == len(r["services"])
    assert r["agents"]["base"]["mp_attempts"] > 0 and r["navigations"] >= 6
    assert r["device_cycles"] == 3  # the sample sterilised and incubated, the glass cleaned
    # Taking the sample past its container is refused by IK (both arms): the container
    # is moved aside and put back instead.
    tried = {(a["hyperarc"], a["reason"]) for a in r["alternatives"]}
    assert {("take_sample/1/right_arm", "no_ik"), ("take_sample/1/left_arm", "no_ik")} <= tried
    # Boxes and glassware seen by the head camera at each area; a part-hidden one may be
    # fitted far off, but what the KB took in is within its gate (1 cm).
    assert r["perception_detections"] > 0 and r["perception_error_median_mm"] < 3.0
    worst = r["perception_accepted_max_mm"]  # null: every detection confirmed the belief
    assert worst is None or worst < 10.0
    assert r["paper"]["total_s"] == 505.0
    assert r["messages"]["sent"] == r["messages"]["recorded"]
    assert "SUCCESS" in done.stdout and "restored" in done.stdout
    # Its success rests on a last look at every goal: at the experiment bench where the
    # mission ends, and at the workbench where the container stands, after a drive back.
    look = r["verification"]
    assert look["outcome"] == "succeeded" and look["looked_from"] == ["experiment_bench",
                                                                      "workbench"]
    assert {(c["object"], c["check"]) for c in look["checks"]} == set(checks)
    assert all(c["ok"] for c in look["checks"]) and look["motion_planning_s"] > 0
    assert "goal verified" in done.stdout


@pytest.mark.integration
@pytest.mark.parametrize(("task", "params"), [
    ("habitat", {"samples": 6, "glassware": 1}),
    ("habitat2", {"samples": 6, "glassware": 6}),
])
def test_habitat_at_the_top_of_its_declared_range(task: str, params: dict[str, int]) -> None:
    """Six samples, the most either graph declares (in process: real IK, OMPL, simulator
    and perception). The paper's Habitat failed here from 24 to 25 December unseen (sample
    6 at the steriliser's far end, beyond one stand's reach of the heater), and habitat2
    failed with its containers set aside across the bench: 28 of 32, and 38 of 42, checks."""
    result = run_task(task, params, 0, in_process=True, progress=None)
    assert isinstance(result, TaskRun)
    assert result.success and result.final_state_ok, result.message
    assert len(result.checks) == 5 * params["samples"] + 2 * params["glassware"]
    assert all(c.ok for c in result.checks)
    restored = [c for c in result.checks if c.check == "restored"]
    assert len(restored) == params["samples"]


def test_a_task_of_a_graph_and_a_scene_alone_runs(tmp_path: Path) -> None:
    """graphs/tidy.toml and graphs/tidy.scene.toml, nothing else: boxes into a bin."""
    result = run_task("tidy", {"boxes": 2}, 0, in_process=True, progress=None)
    assert isinstance(result, TaskRun)
    assert result.success and result.final_state_ok, result.message
    assert [(c.object, c.check, c.ok) for c in result.checks] == [
        ("box1", "at bin", True), ("box2", "at bin", True)]
    assert result.actions_executed == 4 and result.navigations == 0


@pytest.mark.parametrize(("args", "says"), [
    (["towers"], "no graph named 'towers'"),
    (["habitat", "--param", "samples=9"], "parameter samples=9 is outside 1..6"),
    (["habitat", "--param", "beakers=2"], "unknown parameter 'beakers'"),
    (["habitat", "--param", "samples"], "NAME=INT"),
])
def test_bad_tasks_and_parameters_are_refused_before_anything_runs(
        tmp_path: Path, args: list[str], says: str) -> None:
    done = _run(tmp_path, *args)
    assert done.returncode == 2, done.stderr
    assert says in done.stderr and "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []  # nothing started, nothing recorded
    assert REPO.exists()
