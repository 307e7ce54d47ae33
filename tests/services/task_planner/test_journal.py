"""The mission journal: a planner killed mid-mission is resumed by a new one that makes the
same decisions, asks again only what was not answered, and never repeats a hyper-arc."""

from __future__ import annotations

from pathlib import Path

import pytest

from eaog.graphs.spec import load
from eaog.protocol.messages import ActionRequest, ActionResult, MissionRequest
from eaog.services.task_planner.journal import MissionJournal, journaled
from eaog.services.task_planner.planner import TaskPlanner
from eaog.services.task_planner.symbolic import FailRule, SymbolicFeasibility
from tests.conftest import GRAPHS

HANOI = load(GRAPHS / "hanoi.toml")
# Every place of the right arm fails, so the mission has alternatives and handovers to redo.
RULES = [FailRule.parse("place(*)@right_arm")]


class Killed(BaseException):
    """The planner process dies here (not an Exception: nothing may catch it)."""


class Recorder:
    """Symbolic feasibility that notes every request id it answers and can die mid-call."""

    def __init__(self, die_at: int | None = None) -> None:
        self.inner = SymbolicFeasibility(RULES)
        self.asked: list[str] = []
        self.die_at = die_at

    def attempt(self, request: ActionRequest) -> ActionResult:
        self.asked.append(request.request_id)
        if self.die_at is not None and len(self.asked) == self.die_at:
            raise Killed  # the request went out; its answer never came back
        return self.inner.attempt(request)


def _mission(path: Path, feasibility: Recorder, done: list[ActionResult] | None = None
             ) -> TaskPlanner:
    journal = MissionJournal(path)
    if not done:
        journal.begin(MissionRequest("run/mission", "hanoi", {"disks": 3}, mission="m"), 1)
    return TaskPlanner(HANOI, feasibility, {"disks": 3}, mission="m",
                       dispatch=journaled(feasibility, journal, replay=done))


def test_a_resumed_mission_decides_as_the_uninterrupted_one(tmp_path: Path) -> None:
    uncut = Recorder()
    whole = _mission(tmp_path / "whole.jsonl", uncut).run()
    whole_asked = uncut.asked
    first = Recorder(die_at=9)
    with pytest.raises(Killed):
        _mission(tmp_path / "cut.jsonl", first).run()
    log = MissionJournal(tmp_path / "cut.jsonl").read()
    assert log.began is not None and log.ended is None
    assert len(log.results) == 8 and len(log.pending) == 1
    assert log.pending[0].request_id == first.asked[-1] == whole_asked[8]
    second = Recorder()
    resumed = _mission(tmp_path / "cut.jsonl", second, log.results).run()
    # The new planner asked nothing already answered: the pending request (same id) first.
    assert second.asked[0] == first.asked[-1] and not set(second.asked) & set(first.asked[:-1])
    assert resumed.success and whole.success
    assert [a.action for a in resumed.actions] == [a.action for a in whole.actions]
    assert resumed.alternatives == whole.alternatives and resumed.stages == whole.stages
    assert resumed.attempts == whole.attempts == len(first.asked) - 1 + len(second.asked)


def test_a_line_cut_short_by_the_kill_is_ignored_but_not_a_changed_one(tmp_path: Path) -> None:
    path = tmp_path / "m.jsonl"
    with pytest.raises(Killed):
        _mission(path, Recorder(die_at=4)).run()
    whole = path.read_bytes()
    path.write_bytes(whole + b'{"type":"answered","res')  # the kill came mid-write
    assert len(MissionJournal(path).read().results) == 3
    lines = whole.split(b"\n")
    lines[1] = lines[1].replace(b'"sent"', b'"sant"')
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(ValueError, match=r"m\.jsonl, line 2"):
        MissionJournal(path).read()


def test_a_journal_from_another_graph_is_refused_not_followed(tmp_path: Path) -> None:
    path = tmp_path / "m.jsonl"
    with pytest.raises(Killed):
        _mission(path, Recorder(die_at=4)).run()
    done = MissionJournal(path).read().results
    other = TaskPlanner(HANOI, Recorder(), {"disks": 3}, mission="m",
                        dispatch=journaled(Recorder(), MissionJournal(path), replay=done[1:]))
    with pytest.raises(ValueError, match="the graph changed since"):
        other.run()
