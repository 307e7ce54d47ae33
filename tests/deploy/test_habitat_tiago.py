"""The Habitat lab on a TIAGo (one arm, a mobile base): the shipped habitat.toml in
graphs/habitat.tiago.scene.toml, its furniture lowered to the TIAGo's reach and its one arm
bound to the graph's right arm (the left arm's alternatives left out), in process, judged by
ground truth. Seed 2 drives with a sample held where the PR2's carry pose has no IK
(``CARRY_ALSO``); seed 3 drives with the arm touching the head tilted down (a drive's
self-contacts)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import GRAPHS


@pytest.mark.parametrize("seed", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_a_tiago_runs_the_habitat_lab_with_one_arm(tmp_path: Path, seed: int) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "eaog.deploy.cli", "run", "habitat", "--scene",
         str(GRAPHS / "habitat.tiago.scene.toml"), "--in-process", "--param", "samples=2",
         "--param", "glassware=1", "--seed", str(seed), "--json", "r.json", "--quiet"],
        cwd=tmp_path, capture_output=True, text=True, timeout=280,
        env={**os.environ, "EAOG_STATE_DIR": str(tmp_path / "state")})
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["success"] and report["final_state_ok"] and report["failure"] is None
    assert all(check["ok"] for check in report["checks"]) and len(report["checks"]) == 12
    assert report["verification"]["outcome"] == "succeeded", report["verification"]
    assert report["approval"].startswith("approved by"), report["approval"]
    # Every step in one graph: the containers are moved aside (the samples behind them are
    # out of reach past them), nothing failed on execution, no expansion.
    assert report["expansions"] == [] and report["actions_executed"] == 48
    assert set(report["agents"]) == {"arm", "base"}
