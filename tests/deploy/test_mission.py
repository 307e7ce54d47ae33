"""Whole Hanoi missions with geometry in the loop (`eaog run hanoi --in-process`: the
profile's services composed in this process), judged by the robot's ground truth."""

from __future__ import annotations

from pathlib import Path

import pytest

from eaog.deploy.mission import run_hanoi
from eaog.graphs.approval import digest
from tests.conftest import GRAPHS


def test_one_disk_needs_a_handover_because_no_arm_reaches_both_side_rods() -> None:
    result = run_hanoi(1, seed=0, in_process=True, progress=None)
    assert result.mode == "in-process" and result.messages is None  # nothing recorded
    assert result.success and result.final_state_ok
    assert result.final_stacks == {"A": [], "B": [], "C": [1]}
    # One report for every task: judged by the scene's goals on ground truth.
    assert (result.task, result.params) == ("hanoi", {"disks": 1})
    assert [(c.object, c.check, c.ok) for c in result.checks] == [("disk1", "at towerC1", True)]
    assert result.optimal_depth == 1
    assert result.handovers == 1
    # The cheapest way (the right arm alone) failed on geometry, and said why.
    assert any(a["hyperarc"] == "place_right" and a["reason"] == "no_ik"
               for a in result.alternatives)
    assert result.moves == [{"disk": 1, "from": "A", "to": "C",
                             "agents": ["right_arm", "left_arm"]}]
    # Both arms moved: the robot was asked for trajectories of each (pick, give; take,
    # place), at least one per planned motion the hyper-arcs used.
    assert all(m.motions_executed >= 4 for m in result.agents.values()), result.agents
    # The shipped graph ran as approved, and the report says by whom.
    assert result.approval.startswith("approved by ")
    assert result.graph_sha256 == digest(GRAPHS / "hanoi.toml")


def test_an_unapproved_graph_runs_only_when_asked_and_says_so(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """With no approval of Hanoi's graph (an approvals file that has none), the mission is
    refused before anything moves; with ``--unapproved`` it runs, and its report says so."""
    import eaog.graphs.approval as approval

    monkeypatch.setattr(approval, "APPROVALS_FILE", str(tmp_path / "none.json"))
    refused = run_hanoi(1, seed=0, in_process=True, progress=None)
    assert not refused.success and "never been approved" in refused.message
    assert sum(m.motions_executed for m in refused.agents.values()) == 0
    allowed = run_hanoi(1, seed=0, in_process=True, progress=None, unapproved=True)
    assert allowed.success and allowed.final_state_ok
    assert allowed.approval.startswith("UNAPPROVED")


@pytest.mark.slow
def test_three_disks_end_to_end() -> None:
    result = run_hanoi(3, seed=0, in_process=True, progress=None)
    assert result.success and result.final_state_ok, result.message
    assert result.final_stacks["C"] == [3, 2, 1]
    assert result.handovers >= 1
    # Every graph beyond the optimum comes from an expansion that says why.
    assert result.depth == result.optimal_depth + len(result.expansions) == len(result.moves) \
        + len(result.expansions)
    assert all(e["reason"] for e in result.expansions)
    motions = sum(m.motions_executed for m in result.agents.values())
    attempts = sum(m.mp_attempts for m in result.agents.values())
    assert motions > 0 and attempts / motions <= 3
    assert result.perception_error_median_mm < 2.0
    # What entered the world model (NaN: every detection confirmed the belief within the
    # KB's 0.5 mm deadband, and none changed it).
    assert not result.perception_accepted_max_mm >= 5.0
