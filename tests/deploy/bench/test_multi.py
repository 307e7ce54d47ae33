"""``eaog bench multi``: one robot and two on the same task, on the stack, judged on the
ground truth; a collision between robots is one an execution stopped on another robot's
link."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from eaog.deploy.bench.multi import inter_robot_collisions, resolutions
from eaog.protocol.messages import (
    ActionResult,
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    Outcome,
    Trajectory,
)


def test_a_collision_between_robots_is_one_that_names_another_robots_link() -> None:
    def ack(rid: str, reason: FailureReason, detail: str) -> ExecuteAck:
        return ExecuteAck(rid, Outcome.FAILED, reason, detail=detail)

    acks = [ack("m-1/x3", FailureReason.EXECUTION_COLLISION, "step 4: r_forearm_link hit "
                "pr2-b:l_forearm_link (5.2 mm deep)"),
            ack("m-1/x3", FailureReason.EXECUTION_COLLISION, "step 4: r_forearm_link hit "
                "pr2-b:l_forearm_link (5.2 mm deep)"),  # the same answer, sent again
            ack("m-2/way/x0", FailureReason.EXECUTION_COLLISION, "step 9: base_link hit "
                "pr2:r_upper_arm_link (1 mm deep)"),  # a drive out of the other's way
            ack("m-3/x1", FailureReason.EXECUTION_COLLISION, "step 2: r_gripper hit table"),
            ack("m-4/x0", FailureReason.NO_PATH, "pr2-b:left_arm out of reach")]
    assert inter_robot_collisions(acks, ["pr2", "pr2-b"]) == 2
    assert inter_robot_collisions(acks, ["pr2-b"]) == 1


def test_conflicts_are_counted_by_how_they_were_resolved() -> None:
    """Two hyper-arcs waited for space (3.5 s in all; an answer sent again counts once), one
    was put off for room, and one drive out of the way ran (two motions, one id)."""
    move = Trajectory(["x"], [[0.0], [1.0]])
    messages = [ActionResult("m-1", Outcome.SUCCEEDED, waited_s=1.5),
                ActionResult("m-1", Outcome.SUCCEEDED, waited_s=1.5),
                ActionResult("m-2", Outcome.SUCCEEDED, waited_s=2.0),
                ActionResult("m-3", Outcome.SUCCEEDED),
                ActionResult("m-4", Outcome.INFEASIBLE, FailureReason.NO_ROOM),
                ExecuteRequest("m-4/way/x0", "pr2-b:base", move),
                ExecuteRequest("m-4/way/x1", "pr2-b:base", move),
                ExecuteRequest("m-5/x0", "pr2:base", move)]
    assert resolutions(messages) == {"waited_for_space": 2, "waited_for_space_s": 3.5,
                                     "put_off_for_room": 1, "made_way": 1}
    assert resolutions(iter(messages)) == resolutions(messages)  # as a recording gives them


@pytest.mark.slow
def test_bench_multi_runs_one_and_two_robots_and_writes_its_files(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "bench", "multi",
                           "--seeds", "0", "--out", str(tmp_path)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    written = json.loads((tmp_path / "multi.json").read_text())
    assert [r["robots"] for r in written["runs"]] == ["one", "two"]
    assert written["summary"]["all_ok"] and written["summary"]["inter_robot_collisions"] == 0
    two = written["runs"][1]
    assert set(two["executing_share"]) == {"pr2", "pr2-b"}
    assert {"waited_for_space", "put_off_for_room", "made_way"} <= set(two)
    assert written["summary"]["makespan_ratio"] > 0
    assert "Median makespan" in (tmp_path / "multi.md").read_text()
