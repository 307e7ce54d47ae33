"""Re-deciding recorded missions offline: recordings made here by the real Task Planner on the
Hanoi graph with seeded symbolic infeasibility, then replayed, retried, altered and cut."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import msgspec
import pytest

from eaog.deploy.cli import main
from eaog.deploy.redecide import format_redecide, redecide
from eaog.graphs.spec import load, resolve_graph
from eaog.protocol import codec, keys
from eaog.protocol.keys import Channel
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    FailureReason,
    MissionRequest,
    MissionResult,
    Outcome,
)
from eaog.services.recorder import McapRecorder
from eaog.services.task_planner.planner import Feasibility, TaskPlanner
from eaog.services.task_planner.symbolic import SymbolicFeasibility

T0_NS = 1_700_000_000_000_000_000
Event = tuple[Channel[Any], msgspec.Struct]  # a key-table channel and the message put on it
MISSION_REQ, MISSION_REP = keys.MISSION.requests, keys.MISSION.replies
ACTION_REQ, ACTION_REP = keys.ACTION.requests, keys.ACTION.replies


class Mission(NamedTuple):
    request: MissionRequest
    calls: list[tuple[ActionRequest, ActionResult]]
    result: MissionResult


class Capturing:
    """The planner's feasibility, keeping every request and the answer it got."""

    def __init__(self, inner: Feasibility,
                 override: Callable[[ActionRequest], ActionResult | None] | None = None) -> None:
        self.inner = inner
        self.override = override
        self.calls: list[tuple[ActionRequest, ActionResult]] = []

    def attempt(self, request: ActionRequest) -> ActionResult:
        result = self.override(request) if self.override is not None else None
        if result is None:
            result = self.inner.attempt(request)
        self.calls.append((request, result))
        return result


def run_mission(mission: str = "m", disks: int = 3, prob: float = 0.3, seed: int = 3,
                override: Callable[[ActionRequest], ActionResult | None] | None = None,
                ) -> Mission:
    """What the Task Planner service does for one MissionRequest, with a symbolic TMP."""
    request = MissionRequest(f"{mission}-req", "hanoi", {"disks": disks}, mission)
    feasibility = Capturing(SymbolicFeasibility(infeasible_prob=prob, seed=seed), override)
    report = TaskPlanner(load(resolve_graph(request.task)), feasibility, request.parameters,
                         request.max_depth, mission=request.mission).run()
    outcome = Outcome.SUCCEEDED if report.success else Outcome.FAILED
    return Mission(request, feasibility.calls,
                   MissionResult(request.request_id, outcome, report, report.message))


def traffic(mission: Mission, *, finished: bool = True) -> list[Event]:
    events: list[Event] = [(MISSION_REQ, mission.request)]
    for request, result in mission.calls:
        events += [(ACTION_REQ, request), (ACTION_REP, result)]
    if finished:
        events.append((MISSION_REP, mission.result))
    return events


def write(path: Path, events: Sequence[Event], flush_after: int | None = None,
          chunk_size: int = 64 * 1024) -> int | None:
    """Record ``events`` 1 ms apart; the file's size once event ``flush_after`` is flushed
    (what a recorder killed right after it leaves)."""
    size = None
    with McapRecorder(path, chunk_size=chunk_size, flush_interval_s=3600.0) as recorder:
        for index, (channel, message) in enumerate(events):
            recorder.record(channel.key(), codec.encode(message), T0_NS + index * 1_000_000)
            if index == flush_after:
                recorder.flush()
                size = path.stat().st_size
    return size


@pytest.fixture(scope="module")
def mission() -> Mission:
    recorded = run_mission()
    report = recorded.result.report
    assert report is not None and report.success
    assert report.alternatives and report.expansions  # the seed makes the test worth it
    return recorded


def test_recorded_mission_with_infeasibilities_redecides_identically(
        tmp_path: Path, mission: Mission) -> None:
    path = tmp_path / "run.mcap"
    write(path, traffic(mission))
    report = redecide(path)
    assert report.matches and report.complete and not report.truncated
    assert report.decisions == report.recorded_requests == len(mission.calls)
    assert report.first_mismatch is None and report.report_differences == []
    assert (report.mission, report.task, report.parameters) == ("m", "hanoi", {"disks": 3})
    assert report.chosen.startswith("the only mission")
    assert report.replayed is not None and report.replayed.success
    assert format_redecide(report).splitlines()[1] == (
        f"{len(mission.calls)} decisions replayed: all match the recording")


def test_retried_requests_and_replies_recorded_twice_count_once(
        tmp_path: Path, mission: Mission) -> None:
    events = traffic(mission)
    retried: list[Event] = []
    for index, event in enumerate(events):
        retried.append(event)
        if index % 3 == 1:  # a request retried, or a reply seen twice
            retried.append(event)
    # A retry whose copy arrives after the reply is still the same request.
    first_request, first_reply = events[1], events[2]
    retried.insert(retried.index(first_reply) + 1, first_request)
    path = tmp_path / "retried.mcap"
    write(path, retried)
    report = redecide(path)
    assert report.matches and report.complete
    assert report.decisions == report.recorded_requests == len(mission.calls)


def test_a_request_recorded_late_is_taken_in_the_order_it_was_sent(
        tmp_path: Path, mission: Mission) -> None:
    """A restarted recorder writes what it fetched from the publishers' histories (its
    predecessor's lost chunk) after what it received live since: the 4th request and its
    reply come in the file after the 6th's, with their own publish times. Re-deciding goes
    by when each was sent, and matches."""
    events = list(enumerate(traffic(mission)))  # (publish order, event)
    late = [e for e in events if e[0] in (7, 8)]  # the 4th request and its reply
    assert late[0][1][0] is ACTION_REQ and late[1][1][0] is ACTION_REP
    rest = [e for e in events if e[0] not in (7, 8)]
    at = next(i for i, e in enumerate(rest) if e[0] == 12) + 1  # after the 6th's reply
    order = rest[:at] + late + rest[at:]
    path = tmp_path / "late.mcap"
    with McapRecorder(path, flush_interval_s=3600.0) as recorder:
        for logged, (sent, (channel, message)) in enumerate(order):
            recorder.record(channel.key(), codec.encode(message), T0_NS + logged * 1_000_000,
                            T0_NS + sent * 1_000_000)
    report = redecide(path)
    assert report.matches and report.complete, report.first_mismatch
    assert report.decisions == report.recorded_requests == len(mission.calls)


def test_an_altered_answer_is_caught_at_the_first_request_that_changes(
        tmp_path: Path, mission: Mission) -> None:
    calls = mission.calls
    # A success followed by another request of the same graph: answered infeasible instead,
    # the planner must try something else there.
    k = next(i for i in range(len(calls) - 1) if calls[i][1].outcome is Outcome.SUCCEEDED
             and calls[i + 1][0].graph_index == calls[i][0].graph_index)
    request, result = calls[k]
    altered = ActionResult(request.request_id, Outcome.INFEASIBLE, FailureReason.NO_IK,
                           failed_action=0, detail="altered")
    events = traffic(mission)
    events[events.index((ACTION_REP, result))] = (ACTION_REP, altered)
    path = tmp_path / "altered.mcap"
    write(path, events)
    report = redecide(path)
    assert not report.matches and report.complete is False
    assert report.decisions == k + 1
    assert report.mismatch_request == k + 2
    assert report.expected == calls[k + 1][0] and report.got is not None
    assert report.got != report.expected
    assert report.first_mismatch is not None
    assert report.first_mismatch.startswith(
        f"request {k + 2}: the recording has {calls[k + 1][0].request_id}")
    assert "diverged: request" in format_redecide(report)


def test_an_altered_detail_keeps_the_decisions_but_not_the_report(
        tmp_path: Path, mission: Mission) -> None:
    events = traffic(mission)
    index, (_, result) = next((i, e) for i, e in enumerate(events) if isinstance(e[1], ActionResult)
                              and e[1].outcome is Outcome.INFEASIBLE)
    assert isinstance(result, ActionResult)
    events[index] = (ACTION_REP, msgspec.structs.replace(result, detail="another reason"))
    path = tmp_path / "detail.mcap"
    write(path, events)
    report = redecide(path)
    assert report.first_mismatch is None and report.decisions == len(mission.calls)
    assert not report.matches and report.complete
    assert any(d.startswith("alternatives: recorded") for d in report.report_differences)
    assert "another reason" in "\n".join(report.report_differences)
    assert "the mission report differs" in format_redecide(report)


@pytest.mark.parametrize("change", ["request dropped", "request added"])
def test_asking_fewer_or_more_requests_than_recorded_is_a_mismatch(
        tmp_path: Path, mission: Mission, change: str) -> None:
    events = traffic(mission)
    n = len(mission.calls)
    if change == "request dropped":  # the planner will ask request n, which is not there
        del events[-3:-1]
        expected_text = f"request {n}: the planner asked {mission.calls[-1][0].request_id}"
    else:  # the recording says the planner asked once more
        last_request, last_reply = mission.calls[-1]
        extra = msgspec.structs.replace(last_request, request_id="m-extra")
        events[-1:-1] = [(ACTION_REQ, extra),
                         (ACTION_REP, msgspec.structs.replace(last_reply,
                                                              request_id="m-extra"))]
        expected_text = f"the planner finished after {n} requests; the recording has {n + 1}"
    path = tmp_path / "count.mcap"
    write(path, events)
    report = redecide(path)
    assert not report.matches and report.first_mismatch is not None
    assert report.first_mismatch.startswith(expected_text)
    assert report.mismatch_request == n + (0 if change == "request dropped" else 1)


def test_cut_right_after_a_request_ends_before_its_reply(
        tmp_path: Path, mission: Mission) -> None:
    events = traffic(mission)
    k = 5  # 0-based: the recorder dies after request k + 1 went out
    path = tmp_path / "full.mcap"
    size = write(path, events, flush_after=events.index((ACTION_REQ, mission.calls[k][0])))
    assert size is not None
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: size + 40])  # a little of the next chunk, too
    report = redecide(cut)
    assert report.truncated and "cut short" in report.note
    assert report.matches and not report.complete
    assert report.decisions == k and report.recorded_requests == k + 1
    assert f"recording ends before reply to request {k + 1}" in report.note
    assert "as far as it goes" in format_redecide(report)


def test_cut_right_after_a_reply_ends_before_the_next_request(
        tmp_path: Path, mission: Mission) -> None:
    events = traffic(mission)
    k = 5
    path = tmp_path / "full.mcap"
    size = write(path, events, flush_after=events.index((ACTION_REP, mission.calls[k][1])))
    assert size is not None
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:size])
    report = redecide(cut)
    assert report.truncated and report.matches and not report.complete
    assert report.decisions == k + 1
    assert f"recording ends before request {k + 2}" in report.note


def test_a_file_cut_anywhere_is_reported_never_crashes(tmp_path: Path, mission: Mission) -> None:
    path = tmp_path / "full.mcap"
    write(path, traffic(mission), chunk_size=1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    seen = set()
    for size in range(0, len(data), max(1, len(data) // 40)):
        cut.write_bytes(data[:size])
        try:
            report = redecide(cut)
        except ValueError as error:
            assert "no MissionRequest recorded" in str(error) and "cut short" in str(error)
            continue
        assert report.truncated and report.matches, format_redecide(report)
        assert report.complete or "recording ends before" in report.note
        seen.add(report.decisions)
    assert len(seen) > 3 and min(seen) < len(mission.calls)


@pytest.mark.parametrize("late", [False, True])
def test_a_reply_missing_or_too_late_is_the_timeout_the_planner_met(
        tmp_path: Path, late: bool) -> None:
    asked: list[str] = []

    def deadline(request: ActionRequest) -> ActionResult | None:
        asked.append(request.request_id)
        if len(asked) != 4:  # the fourth request times out
            return None
        return ActionResult(request.request_id, Outcome.FAILED, FailureReason.TIMEOUT,
                            detail=f"{ACTION_REQ.key()}: no reply to request "
                            f"{request.request_id!r} within 60 s (3 attempts)")

    recorded = run_mission("t", override=deadline)
    timed_out = asked[3]
    events = traffic(recorded)
    reply = next(e for e in events if isinstance(e[1], ActionResult)
                 and e[1].request_id == timed_out)
    position = events.index(reply)
    del events[position]
    events[position - 1:position] = [events[position - 1]] * 3  # the client's retries
    if late:  # the TMP Interface answered after the planner had moved on
        events.insert(position + 4, (ACTION_REP, ActionResult(timed_out, Outcome.SUCCEEDED)))
    path = tmp_path / "timeout.mcap"
    write(path, events)
    report = redecide(path)
    assert report.matches and report.complete, format_redecide(report)
    assert report.decisions == len(recorded.calls)
    assert "request 4: answered as the planner's timeout" in report.note


def test_several_missions_first_finished_or_last_or_the_one_asked(tmp_path: Path) -> None:
    # Both missions carry the default name, so their request ids repeat: m-1, m-2, ...
    first, second = run_mission("mission", disks=2, seed=1), run_mission("mission", seed=3)
    second = second._replace(request=msgspec.structs.replace(second.request,
                                                             request_id="second"))
    second = second._replace(result=msgspec.structs.replace(second.result,
                                                            request_id="second"))
    path = tmp_path / "two.mcap"
    write(path, traffic(first) + traffic(second))
    report = redecide(path)
    assert report.chosen == "the first of 2 mission requests with a recorded result"
    assert report.parameters == {"disks": 2} and report.matches and report.complete
    assert report.decisions == len(first.calls)

    report = redecide(path, request_id="second")
    assert report.mission_request_id == "second" and report.matches and report.complete
    assert report.decisions == len(second.calls)

    unfinished = tmp_path / "unfinished.mcap"
    write(unfinished, traffic(first, finished=False) + traffic(second, finished=False))
    report = redecide(unfinished)
    assert report.chosen == "the last of 2 mission requests; none has a recorded result"
    assert report.mission_request_id == "second" and report.matches and not report.complete
    assert report.decisions == len(second.calls)
    assert "recording ends before the mission's result" in report.note

    # The first mission's last reply is lost: the second mission's reply to the same id
    # (its own request m-N, later) must not stand in for it.
    lost = tmp_path / "lost.mcap"
    write(lost, traffic(first, finished=False)[:-1] + traffic(second))
    report = redecide(lost, request_id="mission-req")
    assert report.matches and not report.complete
    assert report.decisions == len(first.calls) - 1
    assert f"recording ends before reply to request {len(first.calls)}" in report.note

    with pytest.raises(ValueError, match="no mission request 'third' recorded"):
        redecide(path, request_id="third")


def test_no_mission_request_or_unknown_task_names_the_file(
        tmp_path: Path, mission: Mission) -> None:
    path = tmp_path / "no_mission.mcap"
    write(path, traffic(mission)[1:-1])
    with pytest.raises(ValueError, match=r"no_mission\.mcap: no MissionRequest recorded"):
        redecide(path)
    unknown = tmp_path / "unknown.mcap"
    write(unknown, [(MISSION_REQ, MissionRequest("r", "juggling"))])
    with pytest.raises(ValueError, match=r"unknown\.mcap: .*task 'juggling' is unknown"):
        redecide(unknown)


def test_main_exits_by_whether_the_decisions_match(
        tmp_path: Path, mission: Mission, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    write(path, traffic(mission))
    assert main(["replay", str(path), "--redecide", "--json"]) == 0
    assert msgspec.json.decode(capsys.readouterr().out)["matches"] is True
    assert main(["replay", str(tmp_path / "missing.mcap"), "--redecide"]) == 2
    assert "missing.mcap" in capsys.readouterr().err
