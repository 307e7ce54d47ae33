"""What ``eaog inspect`` rebuilds from a recording trusts nothing a sender chose: the
mission is the one the Task Planner ran, motions count only if the robot ran them, and
strings reach the terminal escaped."""

from __future__ import annotations

from eaog.deploy.metrics import describe, from_recording, printable
from eaog.protocol.messages import (
    ExecuteAck,
    ExecuteRequest,
    MissionGraph,
    MissionRequest,
    MissionResult,
    Outcome,
    PlanResult,
    Stamp,
    Trajectory,
)


def test_the_mission_is_the_one_the_task_planner_ran_and_refused_motions_do_not_count(
        ) -> None:
    forged = MissionRequest("fuzz-1", "hanoi\x00", {"disks": 3}, mission="fuzz\x1b[2J")
    real = MissionRequest("run-1", "hanoi", {"disks": 3}, mission="hanoi3-s0-run")
    rules = MissionGraph(Stamp(1), real.mission, "hanoi", "hanoi.toml", "0" * 64, "", "ok",
                         True)
    names = [f"r_j{k}" for k in range(7)]
    ran = ExecuteRequest("run-1/a0/m0", "right_arm", Trajectory(names, [[0.0] * 7]))
    refused = ExecuteRequest("fuzz-1/x", "right_arm", Trajectory(names, [[0.0] * 7]))
    metrics = from_recording([
        forged, MissionResult("fuzz-1", Outcome.REJECTED, detail="unknown task"), real,
        rules, PlanResult("run-1/a0/m0", "right_arm", Outcome.SUCCEEDED), ran,
        ExecuteAck(ran.request_id, Outcome.SUCCEEDED), refused,
        ExecuteAck(refused.request_id, Outcome.REJECTED)])
    assert metrics.mission_request == real
    assert metrics.agents()["right_arm"].motions_executed == 1
    text = describe(metrics)
    assert text.startswith("mission hanoi3-s0-run (hanoi disks=3)")
    # Before the Task Planner's record, a refused request is not the mission either.
    early = from_recording([forged, MissionResult("fuzz-1", Outcome.REJECTED), real])
    assert early.mission_request == real


def test_control_characters_are_escaped_for_the_terminal() -> None:
    assert printable("hanoi\x00 \x1b[2J\r") == "hanoi\\x00 \\x1b[2J\\r"
    assert printable("disk1 at rodA: 2.0 mm / 0.0°") == "disk1 at rodA: 2.0 mm / 0.0°"
