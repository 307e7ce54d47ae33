"""Controlled autonomy on the real stack: an operator's veto, sent with ``eaog approve`` over
Zenoh, changes what the robot does; a budget that runs out stops a mission safely, arms at
their safe pose; both are recorded, and re-deciding the recording reproduces them."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from eaog.services.recorder.recording import open_recording
from tests.deploy.test_stack import MISSION_S, Mission, _eaog, _nothing_lost, _popen, _profile

pytestmark = pytest.mark.integration


def _approve(port: int, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "approve", "--connect",
                           f"tcp/127.0.0.1:{port}", *args], capture_output=True, text=True,
                          timeout=120, check=False)


@pytest.mark.slow
def test_an_operator_veto_on_the_stack_changes_what_the_robot_does(tmp_path: Path) -> None:
    """Hanoi N=3: the right arm cannot place disk 1 on C, so search turns to the handover;
    in operator mode that turn waits for a decision. Vetoed, the handover is struck out,
    the move's graph reaches its failure node and the network expands: the disk goes to
    another rod. Every later decision is approved. The mission still ends right."""
    profile, port = _profile(tmp_path)
    record, report_path = tmp_path / "run.mcap", tmp_path / "report.json"
    mission = Mission(*_popen(tmp_path, [
        "--disks", "3", "--profile", str(profile), "--record", str(record), "--json",
        str(report_path), "--operator", "alternative", "--decision-timeout", "120"]))
    try:
        mission.wait_line(r"operator mode: alternatives wait for `eaog approve`")
        # A decision for a mission that does not exist is refused, nothing else happens.
        wrong = _approve(port, "--mission", "no-such-mission", "--decision", "x-d1", "--by",
                         "tester")
        assert wrong.returncode == 1 and "refused: no mission 'no-such-mission' is running" \
            in wrong.stderr, wrong.stderr
        vetoed = _approve(port, "--veto", "--by", "tester", "--note", "not the handover")
        assert vetoed.returncode == 0, vetoed.stderr
        assert "waits for decision" in vetoed.stdout and "handover_right_to_left" in vetoed.stdout
        assert "taken: veto handover_right_to_left" in vetoed.stdout
        end = time.monotonic() + MISSION_S
        while mission.process.poll() is None and time.monotonic() < end:
            _approve(port, "--by", "tester", "--wait", "5")  # the rest: approved
        code = mission.finish()
    finally:
        mission.close()
    assert code == 0, "".join(mission.seen)[-3000:]
    report = json.loads(report_path.read_text())
    assert report["success"] and report["final_state_ok"]
    first = report["decisions"][0]
    assert (first["verdict"], first["by"], first["note"]) == ("veto", "operator tester",
                                                              "not the handover")
    # Without an operator this mission has no expansion (README: d 7, 0 expansions).
    assert report["expansions"] and report["depth"] > report["optimal_depth"]
    assert any(a["reason"] == "vetoed" for a in report["alternatives"])
    _nothing_lost(report)
    # The recording holds the verdicts as sent and as taken; re-deciding reproduces them.
    keys_seen = {m.key for m in open_recording(record).messages()}
    assert {"eaog/tp/decide/req", "eaog/tp/decide/rep", "eaog/tp/decision/pending",
            "eaog/tp/decision/taken"} <= keys_seen
    again = _eaog("replay", str(record), "--redecide", "--json")
    assert again.returncode == 0, again.stdout + again.stderr
    redecided = json.loads(again.stdout)
    assert redecided["matches"] and redecided["complete"]
    assert redecided["replayed"]["decisions"][0]["verdict"] == "veto"


def test_a_budget_stops_a_stack_mission_safely(tmp_path: Path) -> None:
    """N=2 with 3 actions allowed: disk 1 is on B, disk 2 lifted; the mission stops before
    its place, the arm holding it goes to its safe pose with it (nothing is let go where
    the graph did not say), the report says what ran out and where, and the exit status is
    3. The recording re-decides to the same stop."""
    profile, _ = _profile(tmp_path)
    record, report_path = tmp_path / "run.mcap", tmp_path / "report.json"
    mission = Mission(*_popen(tmp_path, ["--disks", "2", "--profile", str(profile), "--record",
                                         str(record), "--json", str(report_path),
                                         "--budget", "actions=3"]))
    try:
        code = mission.finish()
    finally:
        mission.close()
    assert code == 3, "".join(mission.seen)[-3000:]
    report = json.loads(report_path.read_text())
    assert not report["success"]
    stop = report["stopped"]
    assert stop["cause"] == "actions" and stop["limit"] == 3 and stop["used"] == 4
    assert stop["hyperarc"] == "place_right" and report["actions_executed"] == 3
    assert stop["held"] == {"right_arm": "disk2"} and not stop["stayed"]
    assert sorted(stop["retreated"]) == ["left_arm", "right_arm"]
    assert report["final_stacks"] == {"A": [], "B": [1], "C": []}  # ground truth
    assert report["budgets"]["actions"] == 3
    _nothing_lost(report)
    again = _eaog("replay", str(record), "--redecide", "--json")
    assert again.returncode == 0, again.stdout + again.stderr
    assert json.loads(again.stdout)["replayed"]["stopped"] == stop
