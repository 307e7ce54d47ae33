"""Two robots, one network, on the full stack: two PR2s across a table (graphs/tidy.two.scene.toml)
share the tidy task, each robot with its own driver, its own planners and its own keys, in
one simulated world. The driver of one of them is SIGKILLed mid-mission: only that robot
waits, the restarted driver gets the world's first answers, nothing runs twice and the
mission succeeds on the ground truth; the recording draws both robots, each in its own frame
tree."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eaog.deploy.bench.multi import inter_robot_collisions, recorded_acks
from eaog.deploy.redecide import redecide
from eaog.protocol import keys
from eaog.protocol.messages import ActionRequest
from eaog.services.recorder import open_recording
from tests.conftest import GRAPHS
from tests.deploy.test_stack import (
    Mission,
    _each_command_answered_once,
    _nothing_lost,
    _popen,
    _profile,
)

pytestmark = pytest.mark.integration


def _two_robots(tmp_path: Path, task: str, *params: str, scale: float = 1.0
                ) -> tuple[Mission, Path, Path]:
    """``task`` on the stack in its two-robot scene (``TASK.two.scene.toml``), motions at
    ``scale`` times their time at the speed limits, recorded: the run, its recording and
    its report's path."""
    profile, _ = _profile(tmp_path)
    record, report_path = tmp_path / "run.mcap", tmp_path / "report.json"
    mission = Mission(*_popen(tmp_path, [
        "--scene", str(GRAPHS / f"{task}.two.scene.toml"), *params, "--profile", str(profile),
        "--record", str(record), "--json", str(report_path), "--motion-time-scale",
        str(scale)], task=task))
    return mission, record, report_path


def test_two_robots_share_the_table_and_a_killed_driver_stops_only_its_robot(
        tmp_path: Path) -> None:
    mission, record, report_path = _two_robots(tmp_path, "tidy")
    try:
        # pr2 has put box 1 away; pr2-b's driver dies before its turn.
        again = mission.kill_midway("robot_pr2-b", r"\[graph +0\] bin/1/right_arm +ok")
    except BaseException:
        mission.close()
        raise
    report = mission.succeeded(report_path)
    pids = {s["name"]: s["pid"] for s in report["services"]}
    assert pids["robot_pr2-b"] == again
    assert {"world", "robot_pr2", "robot_pr2-b", "motion_planner_pr2_right_arm",
            "motion_planner_pr2-b_left_arm"} <= set(pids)
    # Each robot did its share (the box on its side), its figures under its own name.
    agents = report["agents"]
    assert set(agents) == {"pr2:right_arm", "pr2-b:left_arm"}
    assert all(a["motions_executed"] > 0 and a["motion_s"] > 0 for a in agents.values()), agents
    # Each robot's time, split from its own requests, adds up to the mission.
    time = report["time"]
    assert set(time["by_robot"]) == {"pr2", "pr2-b"} and time["moving_together_s"] >= 0.0
    for parts in time["by_robot"].values():
        assert parts["executing_s"] > 0 and sum(
            parts[k] for k in ("executing_s", "planning_not_hidden_s", "perceiving_s",
                               "grounding_s", "waiting_s")) == pytest.approx(parts["mission_s"])
    _each_command_answered_once(record)
    # pr2-b moved in the world; the recording draws both robots, each in its own frame tree.
    messages = list(open_recording(record).messages())
    assert any(m.key.startswith("eaog/world/pr2-b/") for m in messages)
    frames, drawn = set(), set()
    for message in messages:
        if message.key == keys.VIEW_TF.template:
            frames |= {t["child_frame_id"] for t in json.loads(message.payload)["transforms"]}
        elif message.key == keys.VIEW_ROBOT.template:
            drawn |= {e["frame_id"] for e in json.loads(message.payload)["entities"]}
    for robot in ("pr2", "pr2-b"):
        assert f"{robot}/base_link" in frames and f"{robot}/r_gripper_palm_link" in frames
        assert f"{robot}/base_link" in drawn
    _nothing_lost(report)


def test_two_robots_sort_their_halves_at_the_same_time_and_the_recording_redecides(
        tmp_path: Path) -> None:
    """graphs/sort.two.scene.toml: each PR2 has a box and a bin on its half of the table, so
    the Task Planner starts the second robot's hyper-arc while the first robot's runs; both
    execute at once, nothing runs twice, the one world saw no contact between them, and
    the recording re-decides the mission, answers taken up in their recorded order."""
    mission, record, report_path = _two_robots(tmp_path, "sort")
    report = mission.succeeded(report_path)
    assert report["time"]["moving_together_s"] > 0.0, report["time"]
    assert not report["alternatives"] and not report["waited"], report
    requests = {m.message.request_id: m.message for m in open_recording(record).decoded(
        (keys.ACTION.requests,)) if isinstance(m.message, ActionRequest)}
    pairs = [(requests[a].hyperarc, r.hyperarc) for r in requests.values()
             for a in r.alongside]
    assert ("sort/a1/right_arm", "sort/b1/left_arm") in pairs, pairs
    _each_command_answered_once(record)
    again = redecide(record)
    assert again.matches and again.complete, again.first_mismatch or again.report_differences


@pytest.mark.parametrize("service", ["task_planner", "tmp_interface", "world", "robot_pr2-b"])
def test_a_service_killed_while_two_robots_run_hyper_arcs_resumes_both(
        tmp_path: Path, service: str) -> None:
    """SIGKILL once robot pr2's first box is in, while pr2-b's first runs: of the Task
    Planner (its journal holds what was in flight), of the TMP Interface (both robots'
    parts mid-hyper-arc), of the world (both robots mid-motion) or of pr2-b's driver. The
    restarted one takes up what was in flight under the same ids, and nothing runs twice."""
    mission, record, report_path = _two_robots(tmp_path, "sort", "--param", "pairs=2")
    try:
        again = mission.kill_midway(service, r"\[graph +0\] sort/a1/right_arm +ok")
    except BaseException:
        mission.close()
        raise
    report = mission.succeeded(report_path)
    assert {s["name"]: s["pid"] for s in report["services"]}[service] == again
    # What was in flight (pr2-b's first box at least) was asked again with its id, and no
    # hyper-arc was asked under two ids (the restarted one decided as the killed one)...
    sent: dict[str, int] = {}
    ids: dict[str, set[str]] = {}
    for message in open_recording(record).decoded((keys.ACTION.requests,)):
        request = message.message
        sent[request.request_id] = sent.get(request.request_id, 0) + 1
        ids.setdefault(request.hyperarc, set()).add(request.request_id)
    if service in ("task_planner", "tmp_interface"):  # a driver's or world's caller retries
        assert any(n > 1 for n in sent.values()), sent
    assert all(len(named) == 1 for named in ids.values()), ids
    # ...and each box went in once: four hyper-arcs of two actions, each command once.
    assert report["actions_executed"] == 8, report["actions_executed"]
    _each_command_answered_once(record)
    _nothing_lost(report)


@pytest.mark.parametrize("samples", [2, 6])
def test_two_robots_share_the_habitat_lab_without_touching(tmp_path: Path, samples: int
                                                          ) -> None:
    """graphs/habitat2.two.scene.toml: two PR2s in one lab, every manipulation for either
    arm of either robot, motions taking a fifth of their time. The mission succeeds on the
    ground truth, each robot's time is reported under its own name, no execution was
    stopped by the other robot (each claims the space it sweeps before it moves), and each
    command ran once. At the top of the samples' range too, where six containers fill the
    aside row to its ends (one set aside far from its home, once out of reach of every
    pose weighing both) and a robot whose hyper-arcs fail before they move stood in the
    other's way (it was waited for, never made to make way): the mission failed, graph
    after graph."""
    mission, record, report_path = _two_robots(
        tmp_path, "habitat2", "--param", f"samples={samples}", "--param", "glassware=1",
        scale=0.2)
    report = mission.succeeded(report_path)
    assert set(report["time"]["by_robot"]) == {"pr2", "pr2-b"}
    # Every execution, hyper-arcs' and drives out of the other's way alike, as the drivers
    # answered it: none stopped at a link of the other robot (ROBOT:LINK).
    acks = recorded_acks(record)
    assert len(acks) > 20 and inter_robot_collisions(acks, ["pr2", "pr2-b"]) == 0
    _each_command_answered_once(record)
    _nothing_lost(report)


@pytest.mark.slow
def test_a_driver_killed_during_a_motion_in_the_habitat_lab_stops_only_its_robot(
        tmp_path: Path) -> None:
    """habitat2 with two PR2s, motions at the robots' speed limits: pr2's driver SIGKILLed
    2 s after one of its hyper-arcs ends, when the next one's motion runs (pr2 is the
    robot the Task Planner keeps busy; the recording shows an execute request to it
    outstanding at the kill). Only pr2 waits; the restarted driver is asked again and
    answers, nothing runs twice, no execution stops at the other robot, and the mission
    succeeds on the ground truth. (Killed after a hyper-arc, the kill fell between pr2-b's
    commands in both runs tried.)"""
    mission, record, report_path = _two_robots(
        tmp_path, "habitat2", "--param", "samples=2", "--param", "glassware=1")
    try:
        again = mission.kill_midway("robot_pr2", r"\[graph +0\] move_aside/\S+/a_\w+ +ok",
                                    delay_s=2.0)
    except BaseException:
        mission.close()
        raise
    report = mission.succeeded(report_path)
    assert {s["name"]: s["pid"] for s in report["services"]}["robot_pr2"] == again
    asked: dict[str, int] = {}
    answered: dict[str, int] = {}
    for message in open_recording(record).messages():
        if message.key.startswith("eaog/robot/pr2/") and "/execute/" in message.key:
            rid = json.loads(message.payload)["request_id"]
            into = asked if message.key.endswith("/req") else answered
            into.setdefault(rid, message.publish_time_ns)
    during = [r for r, t in asked.items() if t < mission.killed_ns < answered.get(r, 0)]
    assert during, "the kill fell between pr2's commands"
    acks = recorded_acks(record)
    assert inter_robot_collisions(acks, ["pr2", "pr2-b"]) == 0
    _each_command_answered_once(record)
    _nothing_lost(report)
