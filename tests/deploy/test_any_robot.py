"""Robots that are not a PR2 run tasks on the full stack: the Franka Panda on a fixed mount
(graphs/robots/panda.toml) solves Hanoi with its one arm (graphs/hanoi_one_arm.toml), the
TIAGo (graphs/robots/tiago.toml), its gripper one its file adds, tidies a table with its one
arm (graphs/tidy.toml, either arm's task, in graphs/tidy.tiago.scene.toml, which binds the
graph's right arm to the TIAGo's arm and so leaves the left arm's hyper-arcs out), and the
Kinova Jaco2 (graphs/robots/kinova.toml), whose fingers its file frees, solves the same Hanoi
in its own scene; every service takes the robot from the scene, one motion planner process
for the task's one agent, the robot's camera verifying the goal; judged by ground truth."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import GRAPHS
from tests.support import free_port


def _eaog(cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eaog.deploy.cli", *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "EAOG_STATE_DIR": str(cwd / "state")})


def test_a_fixed_panda_solves_hanoi_with_one_arm_on_the_stack(tmp_path: Path) -> None:
    run = _eaog(tmp_path, "run", "hanoi_one_arm", "--port", str(free_port()),
                "--json", "r.json", "--quiet")
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["success"] and report["final_state_ok"] and report["failure"] is None
    assert report["final_stacks"] == {"A": [], "B": [], "C": [3, 2, 1]}
    # where the mission's time went, as the client heard it: the parts add up to it
    time = report["time"]
    parts = [time[k] for k in ("executing_s", "planning_not_hidden_s", "perceiving_s",
                               "grounding_s", "waiting_s")]
    assert time["by_robot"] == {}  # one robot: the mission's split is its own
    assert time["executing_s"] > 0 and sum(parts) == pytest.approx(time["mission_s"])
    assert report["depth"] == report["optimal_depth"] == 7 and report["handovers"] == 0
    assert set(report["agents"]) == {"arm"} and report["agents"]["arm"]["mp_failures"] == 0
    assert report["agents"]["arm"]["motion_s"] > 0  # its motions timed at its speed limits
    assert report["verification"]["outcome"] == "succeeded", report["verification"]
    assert all(check["ok"] for check in report["verification"]["checks"])
    assert report["perception_detections"] > 0
    # the stack it ran on: a motion planner for the Panda's one agent, no base, no PR2 arm
    services = {service["name"] for service in report["services"]}
    assert "motion_planner_panda_arm" in services
    assert not services & {"motion_planner_pr2_base", "motion_planner_pr2_right_arm"}
    assert report["messages"]["sent"] == report["messages"]["recorded"]


def test_a_tiago_tidies_the_table_with_the_gripper_its_file_adds_on_the_stack(
        tmp_path: Path) -> None:
    scene = Path(__file__).resolve().parents[2] / "graphs" / "tidy.tiago.scene.toml"
    run = _eaog(tmp_path, "run", "tidy", "--scene", str(scene), "--param", "boxes=2",
                "--port", str(free_port()), "--json", "r.json", "--quiet")
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["success"] and report["final_state_ok"] and report["failure"] is None
    assert [check["ok"] for check in report["checks"]] == [True, True]  # both boxes in the bin
    assert report["actions_executed"] == 4 and report["handovers"] == 0
    assert set(report["agents"]) == {"arm"} and report["agents"]["arm"]["mp_failures"] == 0
    assert report["agents"]["arm"]["motion_s"] > 0  # its motions timed at its speed limits
    assert report["verification"]["outcome"] == "succeeded", report["verification"]
    assert report["perception_detections"] > 0
    # the TIAGo's driver and one planner for its arm: the graph drives no base
    services = {service["name"] for service in report["services"]}
    assert {"robot_tiago", "motion_planner_tiago_arm"} <= services
    assert not any(name.startswith("motion_planner_tiago_base") for name in services)
    assert report["messages"]["sent"] == report["messages"]["recorded"]


def test_a_kinova_jaco2_solves_hanoi_with_the_fingers_its_file_frees_on_the_stack(
        tmp_path: Path) -> None:
    run = _eaog(tmp_path, "run", "hanoi_one_arm", "--scene",
                str(GRAPHS / "hanoi_one_arm.kinova.scene.toml"),
                "--port", str(free_port()), "--json", "r.json", "--quiet")
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["success"] and report["final_state_ok"] and report["failure"] is None
    assert report["final_stacks"] == {"A": [], "B": [], "C": [3, 2, 1]}
    assert report["depth"] == report["optimal_depth"] == 7 and report["handovers"] == 0
    assert report["agents"]["arm"]["mp_failures"] == 0
    assert report["verification"]["outcome"] == "succeeded", report["verification"]
    services = {service["name"] for service in report["services"]}
    assert {"robot_kinova", "motion_planner_kinova_arm"} <= services
    assert report["messages"]["sent"] == report["messages"]["recorded"]
