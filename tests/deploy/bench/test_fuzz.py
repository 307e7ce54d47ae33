"""The fuzzing bench: its corpus is hostile by construction, and a real stack survives it."""

from __future__ import annotations

import json
import random
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec
import pytest

from eaog.deploy.bench import fuzz, fuzz_harness
from eaog.protocol import codec, keys
from eaog.protocol.keys import Rpc


@pytest.mark.parametrize("rpc", keys.RPCS, ids=lambda rpc: rpc.name)
def test_the_corpus_never_holds_a_request_that_decodes(rpc: Rpc[Any, Any]) -> None:
    payloads = list(fuzz.corpus(rpc.request, 60, random.Random(7), huge=1))
    assert len(payloads) == 60
    assert set(Counter(p.kind for p in payloads)) == set(fuzz.KINDS)
    for hostile in payloads:
        with pytest.raises(msgspec.DecodeError):
            codec.decode(hostile.payload, rpc.request, max_bytes=4 * 1024 * 1024)
    answerable = [p for p in payloads if p.answerable]
    assert 0 < len(answerable) < len(payloads)  # some ids cannot be read: counted only
    assert max(len(p.payload) for p in payloads) > 4 * 1024 * 1024


def test_every_request_key_of_a_stack_is_fuzzed_as_one_of_its_callers() -> None:
    tokens = ["recorder", "knowledge_base", "world", "robot_pr2", "motion_planner_pr2_right_arm",
              "motion_planner_pr2_base", "device_heater", "perception", "tmp_interface",
              "task_planner"]
    found = {rpc.requests.key(**fields) for rpc, fields in fuzz_harness.endpoints(tokens)}
    assert {"eaog/mp/pr2/base/plan/req", "eaog/robot/pr2/base/execute/req",
            "eaog/device/heater/cycle/req", "eaog/stats/device_heater/req",
            "eaog/tp/mission/req", "eaog/robot/pr2/state/req", "eaog/sim/pr2/truth/req",
            "eaog/world/pr2/base/execute/req", "eaog/world/pr2/camera/req"} <= found
    assert "eaog/robot/pr2/left_arm/execute/req" not in found  # no planner: not on the stack
    assert "eaog/world/pr2/left_arm/execute/req" not in found
    assert len(found) == len(fuzz_harness.endpoints(tokens))
    assert fuzz_harness.caller_of(keys.EXECUTE, tokens) == "tmp_interface"
    assert fuzz_harness.caller_of(keys.CAMERA, tokens) == "perception"
    assert fuzz_harness.caller_of(keys.WORLD_CAMERA, tokens) == "robot_pr2"
    assert fuzz_harness.caller_of(keys.MISSION, tokens) == keys.OPERATOR


def test_a_fuzzed_stack_answers_everything_and_still_runs_a_mission(tmp_path: Path) -> None:
    """The real stack (authentication and ACL on), every request key fuzzed, then a
    mission on it: no crash, no restart, no traceback, every readable id answered."""
    code = fuzz.fuzz_stack(20, tmp_path, params={"disks": 2})
    written = json.loads((tmp_path / "fuzz.json").read_text())
    summary = written["summary"]
    assert code == 0 or not summary["ok"], summary
    assert summary["endpoints"] >= 20 and summary["payloads"] == 20 * summary["endpoints"]
    assert summary["unanswered"] == 0 and summary["rejected_replies"] == summary["answerable"]
    assert summary["crashes_or_restarts"] == 0 and summary["tracebacks"] == 0
    assert summary["mission_success"] and summary["all_recorded"], json.dumps(summary)
    rows = {s["service"]: s for s in written["services"]}
    # The driver's keys: each arm's execute, state, camera, stats; the world's: those of the
    # robot and its ground truth.
    robot, world = rows["robot_pr2"], rows["world"]
    assert robot["decode_errors"] >= 20 * 5 and robot["rejected_requests"] > 0
    assert world["decode_errors"] >= 20 * 6 and world["rejected_requests"] > 0
    assert "answered Rejected" in (tmp_path / "fuzz.md").read_text()
    assert summary["max_rss_growth_mb"] < 50 and code == 0, summary
