"""Re-decide a recorded mission offline: the Task Planner again, fed the recorded answers.

A mission on the distributed stack leaves in its MCAP recording the ``MissionRequest``, every
``ActionRequest`` the Task Planner sent and every ``ActionResult`` it got, and the
``MissionResult``, and, in operator mode, every decision taken (``DecisionTaken``) and a
safe stop's answer. :func:`redecide` runs a fresh :class:`TaskPlanner` on the same graph,
parameters, budgets and operator mode, without simulator, TMP Interface, motion planners or
operator: the recorded decisions answer its pending ones in order, a wall-time budget is
read on the recorded clock (the time each request was sent), the planner's n-th request
must be the n-th recorded one, and the recorded replies are taken up in the order the
planner took them up then (:class:`RecordedDispatch`: with two robots, a request names the
ones it went alongside). Since the planner is deterministic given its answers and their
order, any difference means that the decisions changed (a graph file edited, the planner
or the engine changed) or that the file is not what it claims; the first diverging
request says where.

Transport details the planner never saw are undone first: a retried request (same id) and a
reply recorded twice count once, and a request whose reply was not recorded before the
planner's next request (or not at all, in a whole file) is answered as the timeout the
planner met at its deadline. "Before" goes by the publishers' timestamps, not by when the
recorder wrote a message: a reply a restarted recorder recovered late was still published
in time. Nothing here imports zenoh.

    eaog replay run.mcap --redecide [--json]
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, NamedTuple

import msgspec
from mcap.exceptions import McapError

from eaog.graphs.spec import LoadedGraph, SpecError, load, loads, resolve_graph
from eaog.protocol import keys
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    DecisionTaken,
    FailureReason,
    GoalVerification,
    MissionGraph,
    MissionReport,
    MissionRequest,
    MissionResult,
    Outcome,
    PendingDecision,
    SafeStopResult,
)
from eaog.services.recorder.recording import DecodedMessage, open_recording
from eaog.services.task_planner.dispatch import Dispatch, Lanes, in_sent_order
from eaog.services.task_planner.planner import TaskPlanner

# What a fresh run must reproduce of the recorded report; timings are left out, they differ.
COMPARED_FIELDS = ("task", "parameters", "success", "depth", "actions_executed", "attempts",
                   "stages", "actions", "alternatives", "expansions", "message", "stopped",
                   "decisions", "verification", "waited")


class RedecideReport(msgspec.Struct, frozen=True):
    """What a re-decision found. ``matches``: nothing diverged in what the recording holds;
    ``complete``: the replay reached the recorded mission's end, so the comparison covered it
    all (every request, their count and the mission report)."""

    path: str
    mission: str
    mission_request_id: str
    task: str
    parameters: dict[str, int]
    max_depth: int | None
    chosen: str  # which recorded mission was re-decided, and why that one
    recorded_requests: int  # distinct action requests of that mission in the file
    decisions: int  # requests that matched the recording and got its answer
    matches: bool
    complete: bool
    first_mismatch: str | None = None
    mismatch_request: int | None = None  # 1-based position among the mission's requests
    expected: ActionRequest | None = None
    got: ActionRequest | None = None
    report_differences: list[str] = []
    truncated: bool = False
    note: str = ""
    replayed: MissionReport | None = None


class RecordedCall(NamedTuple):
    """One request as recorded, and the answer the planner got: ``None`` when the recording
    ends before it; ``inferred_timeout`` when no reply arrived in time (see the module doc).
    ``sent_ns``: when it was first published; ``taken_up``: where its answer came in the
    order the planner took answers up (the index of the first later request sent after
    it, then when the reply was published)."""

    request: ActionRequest
    result: ActionResult | None
    inferred_timeout: bool = False
    sent_ns: int = 0
    taken_up: tuple[int, float] = (0, 0.0)


StopKind = Literal["mismatch", "extra", "no_reply"]


class ReplayStopped(Exception):
    """Raised inside the planner's loop when the replay cannot go on faithfully."""

    def __init__(self, kind: StopKind, index: int, got: ActionRequest) -> None:
        super().__init__(f"{kind} at request {index + 1}")
        self.kind: StopKind = kind
        self.index = index
        self.got = got


class RecordedDispatch(Dispatch):
    """The planner's dispatch from a recording: the n-th request sent must be the n-th
    recorded request; the recorded answers are taken up in the order the planner took them
    up then; a request the recording holds no answer to stops the replay."""

    def __init__(self, calls: Sequence[RecordedCall]) -> None:
        self.calls = calls
        self.asked = 0  # requests the planner made
        self.answered = 0  # ...that matched the recording and have its answer
        super().__init__(self, replay=[c.result for c in sorted(calls, key=lambda c: c.taken_up)
                                       if c.result is not None])

    def start(self, request: ActionRequest) -> None:
        index = self.asked
        self.asked += 1
        if index >= len(self.calls):
            raise ReplayStopped("extra", index, request)
        call = self.calls[index]
        if not same_request(call.request, request):
            raise ReplayStopped("mismatch", index, request)
        if call.result is not None:
            self.answered += 1
        super().start(request)

    def attempt(self, request: ActionRequest) -> ActionResult:
        """What :class:`Dispatch` asks of a request the replay does not answer."""
        raise ReplayStopped("no_reply", self.asked - 1, request)


class DecisionDiverged(Exception):
    """The planner waits for another decision than the recording's next one."""


class RecordedDecisions:
    """The operator, from a recording: the n-th pending decision gets the n-th decision
    taken, provided it is the same decision (id, kind and proposal)."""

    def __init__(self, taken: Sequence[DecisionTaken]) -> None:
        self.taken = list(taken)
        self.asked = 0

    def __call__(self, pending: PendingDecision) -> DecisionTaken:
        index = self.asked
        self.asked += 1
        if index >= len(self.taken):
            raise DecisionDiverged(f"decision {index + 1}: the planner waits for "
                                   f"{pending.decision_id} ({pending.proposal}), but the "
                                   f"recording holds only {len(self.taken)} decisions")
        taken = self.taken[index]
        if (taken.decision_id, taken.kind, taken.proposal) != (
                pending.decision_id, pending.kind, pending.proposal):
            raise DecisionDiverged(f"decision {index + 1}: the recording has "
                                   f"{taken.decision_id} ({taken.kind.value}: {taken.proposal}), "
                                   f"the planner waits for {pending.decision_id} "
                                   f"({pending.kind.value}: {pending.proposal})")
        return taken


def same_request(recorded: ActionRequest, asked: ActionRequest) -> bool:
    """Equal in what the planner decides (not in transport settings such as the deadline)."""
    return (recorded.request_id, recorded.graph_index, recorded.hyperarc, recorded.actions,
            recorded.alongside) == (asked.request_id, asked.graph_index, asked.hyperarc,
                                    asked.actions, asked.alongside)


def describe(request: ActionRequest) -> str:
    actions = ", ".join(action.label() for action in request.actions)
    return f"{request.request_id} (graph {request.graph_index}, {request.hyperarc}: {actions})"


# --- reading the mission out of the recording -----------------------------------------------


class _Mission(NamedTuple):
    request: MissionRequest
    start_ns: int  # first copy of the request
    result: MissionResult | None
    end_ns: float  # first copy of the result; inf when unfinished


def _missions(messages: Sequence[DecodedMessage]) -> list[_Mission]:
    """Distinct mission requests in the order they were first sent, with their results."""
    requests: dict[str, tuple[MissionRequest, int]] = {}
    results: dict[str, tuple[MissionResult, int]] = {}
    for message in messages:
        value = message.message
        if isinstance(value, MissionRequest):
            requests.setdefault(value.request_id, (value, message.publish_time_ns))
        elif isinstance(value, MissionResult) and value.request_id in requests:
            results.setdefault(value.request_id, (value, message.publish_time_ns))
    missions = []
    for request_id, (request, start_ns) in requests.items():
        result, end_ns = results.get(request_id, (None, math.inf))
        missions.append(_Mission(request, start_ns, result, end_ns))
    return missions


def _choose(missions: list[_Mission], request_id: str | None, path: Path
            ) -> tuple[_Mission, str]:
    """The mission asked for, else the first that ran to a report, else the last one."""
    count = f"{len(missions)} mission requests" if len(missions) > 1 else ""
    if request_id is not None:
        for mission in missions:
            if mission.request.request_id == request_id:
                return mission, f"mission request {request_id!r}, as asked"
        ids = ", ".join(repr(m.request.request_id) for m in missions)
        raise ValueError(f"{path}: no mission request {request_id!r} recorded (there are {ids})")
    if len(missions) == 1:
        finished = "finished" if missions[0].result is not None else "unfinished"
        return missions[0], f"the only mission recorded ({finished})"
    for mission in missions:
        if mission.result is not None and mission.result.report is not None:
            return mission, f"the first of {count} with a recorded result"
    return missions[-1], f"the last of {count}; none has a recorded result"


def _recorded_calls(messages: Sequence[DecodedMessage], mission: _Mission, until_ns: float,
                    next_mission_ns: float) -> tuple[list[RecordedCall], list[int]]:
    """The mission's action requests (first copy of each id, between the mission request and
    ``until_ns``) with the reply the planner used; the 1-based positions of inferred
    timeouts. A reply counts if recorded before the planner's next request (before the next
    mission, for the last request: missions with one name repeat request ids)."""
    requests: list[tuple[ActionRequest, int]] = []
    seen: set[str] = set()
    replies: dict[str, list[tuple[ActionResult, int]]] = {}
    for message in messages:
        value = message.message
        if (isinstance(value, ActionRequest) and value.request_id not in seen
                and mission.start_ns <= message.publish_time_ns < until_ns):
            seen.add(value.request_id)
            requests.append((value, message.publish_time_ns))
        elif isinstance(value, ActionResult):
            replies.setdefault(value.request_id, []).append((value, message.publish_time_ns))
    requests = in_sent_order(requests)
    recorded = mission.result.report if mission.result is not None else None
    calls: list[RecordedCall] = []
    timeouts: list[int] = []
    for index, (request, sent_ns) in enumerate(requests):
        # The planner took this answer up before the first later request that does not go
        # alongside it (one robot: the next request).
        later = next((k for k in range(index + 1, len(requests))
                      if request.request_id not in requests[k][0].alongside), len(requests))
        last = later == len(requests)
        moved_on = next_mission_ns if last else requests[later][1]
        in_time = [(result, ns) for result, ns in replies.get(request.request_id, [])
                   if sent_ns <= ns <= moved_on]
        if in_time:
            result: ActionResult | None = in_time[0][0]
            timeout, at = False, float(in_time[0][1])
        elif not last or mission.result is not None:
            result = ActionResult(request.request_id, Outcome.FAILED, FailureReason.TIMEOUT)
            timeout, at = True, float(moved_on)
            timeouts.append(index + 1)
        else:
            result, timeout, at = None, False, math.inf
        calls.append(RecordedCall(request, result, timeout, sent_ns, (later, at)))
    # A timeout's detail names the deadline, which only the recorded report still holds: as
    # the alternative it led to, counted among the answers other than success in the order
    # the planner took them up.
    failures = 0
    for index in sorted(range(len(calls)), key=lambda i: calls[i].taken_up):
        call = calls[index]
        if call.result is None or call.result.outcome is Outcome.SUCCEEDED:
            continue
        if call.inferred_timeout:
            calls[index] = call._replace(result=_timeout(call.request, recorded, failures))
        failures += 1
    return calls, timeouts


def _timeout(request: ActionRequest, recorded: MissionReport | None,
             failures: int) -> ActionResult:
    """The answer the planner's client makes up at its deadline. Its detail names the
    deadline, which only the recorded report still holds (as the alternative it led to)."""
    detail = (f"{keys.ACTION.requests.template}: no reply to request "
              f"{request.request_id!r} recorded "
              "before the planner moved on")
    if recorded is not None and failures < len(recorded.alternatives):
        alternative = recorded.alternatives[failures]
        if (alternative.graph, alternative.hyperarc, alternative.reason) == (
                request.graph_index, request.hyperarc, FailureReason.TIMEOUT.value):
            detail = alternative.detail
    return ActionResult(request.request_id, Outcome.FAILED, FailureReason.TIMEOUT,
                        detail=detail)


# --- comparing ------------------------------------------------------------------------------


def report_differences(recorded: MissionReport, replayed: MissionReport) -> list[str]:
    """Every compared field that differs, with the first differing item of a list."""
    differences = []
    for name in COMPARED_FIELDS:
        before, after = getattr(recorded, name), getattr(replayed, name)
        if before == after:
            continue
        if isinstance(before, list) and isinstance(after, list):
            first = next((i for i, (b, a) in enumerate(zip(before, after, strict=False))
                          if b != a), min(len(before), len(after)))
            was = before[first] if first < len(before) else "nothing"
            now = after[first] if first < len(after) else "nothing"
            differences.append(f"{name}: recorded {len(before)}, replayed {len(after)}; first "
                               f"difference at #{first + 1}: recorded {was}, replayed {now}")
        else:
            differences.append(f"{name}: recorded {before!r}, replayed {after!r}")
    return differences


def _plural(count: int, word: str) -> str:
    return f"{count} {word}{'' if count == 1 else 's'}"


@dataclass
class _Compared:
    """How the planner's decisions compared with the recorded ones."""

    first_mismatch: str | None = None
    mismatch_at: int | None = None
    expected: ActionRequest | None = None
    got: ActionRequest | None = None
    differences: list[str] = field(default_factory=list)
    complete: bool = False
    replayed: MissionReport | None = None


def _recorded_graph(decoded: Sequence[DecodedMessage], request: MissionRequest, path: Path
                    ) -> LoadedGraph:
    """The graph the mission ran by, as recorded (a task from a user's folder, or a graph
    file edited since, re-decides the same); a recording without it: the task's file."""
    graphs = [m.message for m in decoded if isinstance(m.message, MissionGraph)
              and m.message.mission == request.mission]
    try:
        return (loads(graphs[-1].graph_text, graphs[-1].graph_file) if graphs
                else load(resolve_graph(request.task)))
    except FileNotFoundError as exc:
        raise ValueError(f"{path}: the recorded mission's task {request.task!r} is unknown: "
                         f"{exc}") from None
    except SpecError as exc:
        raise ValueError(f"{path}: the recorded mission's graph {request.task!r} does not "
                         f"load: {exc}") from None


def _compare(planner: TaskPlanner, feasibility: RecordedDispatch, calls: Sequence[RecordedCall],
             mission: _Mission, notes: list[str]) -> _Compared:
    """Run the planner on the recorded answers and compare what it asks, and its report,
    with the recording (what cannot be compared goes to ``notes``)."""
    out = _Compared()
    try:
        out.replayed = planner.run()
    except DecisionDiverged as diverged:
        out.first_mismatch = str(diverged)
    except ReplayStopped as stop:
        out.got = stop.got
        if stop.kind == "mismatch":
            out.mismatch_at, out.expected = stop.index + 1, calls[stop.index].request
            out.first_mismatch = (f"request {out.mismatch_at}: the recording has "
                                  f"{describe(out.expected)}, the planner asked "
                                  f"{describe(out.got)}")
        elif stop.kind == "extra" and mission.result is not None:
            out.mismatch_at = stop.index + 1
            out.first_mismatch = (f"request {out.mismatch_at}: the planner asked "
                                  f"{describe(out.got)}, but the recorded mission made only "
                                  f"{_plural(len(calls), 'request')}")
        elif stop.kind == "extra":
            notes.append(f"recording ends before request {stop.index + 1}")
        else:
            notes.append(f"recording ends before reply to request {stop.index + 1}")
    else:
        recorded = mission.result.report if mission.result is not None else None
        if feasibility.asked < len(calls):
            out.mismatch_at = feasibility.asked + 1
            out.expected = calls[feasibility.asked].request
            out.first_mismatch = (f"the planner finished after "
                                  f"{_plural(feasibility.asked, 'request')}; the recording "
                                  f"has {len(calls)} (the next: {describe(out.expected)})")
        elif recorded is not None:
            out.differences = report_differences(recorded, out.replayed)
            out.complete = True
        else:
            notes.append("recording ends before the mission's result: the report was not "
                         "compared")
    return out


def _replay_planner(decoded: Sequence[DecodedMessage], mission: _Mission, until_ns: float,
                    feasibility: RecordedDispatch, path: Path) -> TaskPlanner:
    """A fresh Task Planner on the recorded graph, all but the action replies answered from
    the recording too: the decisions taken (once each), the safe stop's and goal look's
    answers, and a budget clock reading when each request was sent (see ``redecide``)."""
    request = mission.request
    loaded = _recorded_graph(decoded, request, path)
    absent = next((m.message.absent for m in reversed(decoded)
                   if isinstance(m.message, MissionGraph)
                   and m.message.mission == request.mission), [])
    taken = [m.message for m in decoded if isinstance(m.message, DecisionTaken)
             and m.message.mission == request.mission
             and mission.start_ns <= m.publish_time_ns <= until_ns]
    taken = list({d.decision_id: d for d in reversed(taken)}.values())[::-1]  # once each
    stops = [m.message for m in decoded if isinstance(m.message, SafeStopResult)
             and m.message.request_id == f"{request.mission}-stop"]
    looks = [m.message for m in decoded if isinstance(m.message, GoalVerification)
             and m.message.request_id == f"{request.mission}-verify"]
    sent_ns = [c.sent_ns for c in feasibility.calls]
    end_ns = mission.end_ns if mission.end_ns != math.inf else (
        sent_ns[-1] if sent_ns else mission.start_ns)

    def recorded_clock() -> float:
        """The mission's time when the planner checks its budget before request n: when
        the n-th request was sent (after the last one: when the mission ended)."""
        at = sent_ns[feasibility.asked] if feasibility.asked < len(sent_ns) else end_ns
        return (at - mission.start_ns) / 1e9
    graphs = [m.message for m in decoded if isinstance(m.message, MissionGraph)
              and m.message.mission == request.mission]
    lanes = Lanes(graphs[-1].lanes, graphs[-1].robots, graphs[-1].near) if graphs else None
    try:
        return TaskPlanner(loaded, feasibility, request.parameters, request.max_depth,
                           mission=request.mission, budgets=request.budgets,
                           operator=request.operator,
                           decider=RecordedDecisions(taken) if request.operator else None,
                           stopper=(lambda _: stops[0]) if stops else None,
                           verifier=(lambda _: looks[0]) if looks else None,
                           elapsed=recorded_clock, absent=frozenset(absent), lanes=lanes,
                           dispatch=feasibility)
    except ValueError as exc:
        raise ValueError(f"{path}: the recorded mission {request.request_id!r} cannot be "
                         f"planned again: {exc}") from None


def redecide(path: str | os.PathLike[str], request_id: str | None = None) -> RedecideReport:
    """Re-decide the mission recorded in ``path`` (the one with ``request_id`` if given).

    Raises ValueError naming the file when it records no mission request, or when the
    recorded task's graph cannot be found or loaded; McapError/OSError when it is not a
    readable MCAP file. Divergence is reported, never raised.
    """
    path = Path(path)
    recording = open_recording(path)
    # Only the Task Planner's conversation: small, however long the mission's camera frames.
    decoded = list(recording.decoded((keys.MISSION.requests, keys.MISSION.replies,
                                      keys.ACTION.requests, keys.ACTION.replies,
                                      keys.DECISION_TAKEN, keys.SAFE_STOP.replies,
                                      keys.VERIFY.replies, keys.MISSION_GRAPH)))
    # In the order things were sent, not recorded: a restarted recorder writes what it
    # fetched from the publishers' histories (its predecessor's lost chunk, its own
    # downtime) after what it received live since, so a request can come later in the file
    # than the next one.
    decoded.sort(key=lambda m: m.publish_time_ns)
    missions = _missions(decoded)
    if not missions:
        cut = f" (the file was {recording.note})" if recording.truncated else ""
        raise ValueError(f"{path}: no MissionRequest recorded on "
                         f"{keys.MISSION.requests.template}{cut}")
    mission, chosen = _choose(missions, request_id, path)
    request = mission.request
    next_mission_ns = min([m.start_ns for m in missions if m.start_ns > mission.start_ns],
                          default=math.inf)
    until_ns = min(mission.end_ns, next_mission_ns)
    calls, timeouts = _recorded_calls(decoded, mission, until_ns, next_mission_ns)

    feasibility = RecordedDispatch(calls)
    planner = _replay_planner(decoded, mission, until_ns, feasibility, path)

    notes = []
    if timeouts:
        notes.append(f"no reply recorded in time to request{'s' if len(timeouts) > 1 else ''} "
                     f"{', '.join(map(str, timeouts))}: answered as the planner's timeout")
    if recording.invalid:
        notes.append("undecodable payloads: " + ", ".join(
            f"{k} x{n}" for k, n in sorted(recording.invalid.items())))
    outcome = _compare(planner, feasibility, calls, mission, notes)
    if recording.truncated:
        notes.append(f"file was {recording.note}")
    return RedecideReport(
        path=str(path), mission=request.mission, mission_request_id=request.request_id,
        task=request.task, parameters=dict(planner.params), max_depth=request.max_depth,
        chosen=chosen, recorded_requests=len(calls), decisions=feasibility.answered,
        matches=outcome.first_mismatch is None and not outcome.differences,
        complete=outcome.complete, first_mismatch=outcome.first_mismatch,
        mismatch_request=outcome.mismatch_at, expected=outcome.expected,
        got=outcome.got if outcome.first_mismatch is not None else None,
        report_differences=outcome.differences, truncated=recording.truncated,
        note="; ".join(notes), replayed=outcome.replayed)


def format_redecide(report: RedecideReport) -> str:
    """A few lines for a person: what was re-decided, and whether it matched."""
    params = ", ".join(f"{k}={v}" for k, v in sorted(report.parameters.items()))
    lines = [f"{report.path}: mission {report.mission!r} ({report.task}, {params}): "
             f"{report.chosen}"]
    decisions = _plural(report.decisions, "decision")
    if report.first_mismatch is not None:
        lines.append(f"{decisions} replayed; diverged: {report.first_mismatch}")
    elif report.report_differences:
        lines.append(f"{decisions} replayed and matched, but the mission report differs:")
        lines.extend(f"  {difference}" for difference in report.report_differences)
    elif report.complete:
        lines.append(f"{decisions} replayed: all match the recording")
    else:
        lines.append(f"{decisions} replayed: all match the recording as far as it goes "
                     f"({report.recorded_requests} requests recorded)")
    if report.note:
        lines.append(f"note: {report.note}")
    return "\n".join(lines)


def run_redecide(path: Path, mission: str | None, as_json: bool) -> int:
    """``eaog replay FILE --redecide``: exit 0 when the recording's decisions are
    reproduced, 1 when they diverge, 2 when the file cannot be re-decided."""
    try:
        report = redecide(path, mission)
    except (OSError, ValueError, McapError) as error:
        print(f"eaog replay --redecide: {error}", file=sys.stderr)
        return 2
    from eaog.deploy.metrics import printable

    print(msgspec.json.encode(report).decode() if as_json
          else "\n".join(map(printable, format_redecide(report).split("\n"))))
    return 0 if report.matches else 1
