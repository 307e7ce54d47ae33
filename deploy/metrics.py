"""A mission's metrics rebuilt from its messages: one fold for the live run and the recording.

``eaog run hanoi`` (on the stack) feeds it the messages it subscribes to while the mission
runs; ``eaog inspect`` feeds it the messages of an MCAP file. Both get the same figures
because both see the same messages: motion planning from the planners' replies, handovers
from the TMP Interface's, perception error from the KB's detection requests against the
simulator's ground truth at each frame, and the Task Planner's own report.
"""

from __future__ import annotations

import math
import statistics
import threading
import time
from collections.abc import Iterable
from typing import Any

import msgspec

from eaog.deploy.time_split import TimeSplit
from eaog.protocol import keys
from eaog.protocol.messages import (
    ActionKind,
    ActionRequest,
    ActionResult,
    Detections,
    ExecuteAck,
    ExecuteRequest,
    GroundTruth,
    KbDetectResult,
    MissionGraph,
    MissionRequest,
    MissionResult,
    NodeStats,
    Outcome,
    PlanResult,
    Stamp,
    StatsRequest,
)


class AgentMetrics(msgspec.Struct):
    mp_time_s: float
    mp_attempts: int
    mp_failures: int
    #: Trajectories the robot was asked to run for this agent (planned ones, straight
    #: approaches, back-offs): the ratio ``mp_attempts / motions_executed`` is what planning
    #: cost per motion the robot made, plans sent ahead and failures included.
    motions_executed: int = 0
    #: Plans made ahead for hyper-arcs that were named next but never asked (the handover
    #: after a place that turned out feasible): not in the figures above.
    mp_unasked: int = 0
    mp_unasked_s: float = 0.0
    #: How long those motions take on the robot at its speed limits (the robot file's):
    #: what executing them costs a mission, whatever the simulator takes.
    motion_s: float = 0.0

    @property
    def attempts_per_motion(self) -> float:
        return self.mp_attempts / self.motions_executed if self.motions_executed else math.nan


class PerceptionMetrics(msgspec.Struct):
    detections: int
    error_mean_mm: float
    error_median_mm: float
    error_max_mm: float
    rejected: int  # detections the KB's gate refused
    accepted_max_mm: float  # worst error that entered the world model
    unmatched: int  # detections with no ground truth for their frame
    relocated: int = 0  # objects the KB moved past its gate on two agreeing frames
    frames: int = 0  # camera frames perception looked at


def perception_figures(errors: list[float], accepted: list[float], rejected: int,
                       unmatched: int = 0, relocated: int = 0, frames: int = 0
                       ) -> PerceptionMetrics:
    """The perception figures of a report from every detection's error [mm] and those of
    the detections the KB took in (NaN where there are none)."""
    nan = float("nan")
    return PerceptionMetrics(
        detections=len(errors), error_mean_mm=statistics.fmean(errors) if errors else nan,
        error_median_mm=statistics.median(errors) if errors else nan,
        error_max_mm=max(errors, default=nan), rejected=rejected,
        accepted_max_mm=max(accepted, default=nan), unmatched=unmatched,
        relocated=relocated, frames=frames)


#: The channels the fold reads (``eaog inspect`` decodes only these: not the camera frames).
READ_BY_METRICS: tuple[keys.Channel[Any], ...] = (
    keys.MISSION.requests, keys.MISSION.replies, keys.PLAN.replies, keys.EXECUTE.requests,
    keys.EXECUTE.replies, keys.ACTION.requests, keys.ACTION.replies, keys.KB_DETECT.requests,
    keys.KB_DETECT.replies, keys.TRUTH.replies, keys.STATS.requests, keys.STATS.replies,
    keys.MISSION_GRAPH)


class MissionMetrics:
    """Folds messages (by key-table name) into the figures of a Hanoi report. Thread-safe:
    the live run feeds it from several subscriber threads. Retried requests and re-sent
    replies are counted once, by request id."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.mission_request: MissionRequest | None = None
        self.mission_result: MissionResult | None = None
        self.rules: MissionGraph | None = None  # the graph and scene the mission ran by
        self._plans: dict[str, dict[str, PlanResult]] = {}
        self._executions: dict[str, set[str]] = {}  # agent -> execute request ids
        self._refused: set[str] = set()  # execute request ids the robot refused (REJECTED)
        self._motion_s: dict[str, float] = {}  # per execute request id: its motion's time
        #: When the run's client heard each request and answer (live runs only: a recording
        #: folded afterwards has no such times).
        self.time = TimeSplit()
        #: Every mission asked; the one reported is the one the Task Planner ran (its
        #: ``MissionGraph``), not the first request anyone sent.
        self._requests: dict[str, MissionRequest] = {}
        self._mission_results: dict[str, MissionResult] = {}
        self._actions: dict[str, ActionRequest] = {}
        self._results: dict[str, ActionResult] = {}
        self._frames: dict[int, Detections] = {}  # by frame stamp
        self._gated: dict[str, KbDetectResult] = {}  # by the detection request's id
        self._truth: dict[int, GroundTruth] = {}  # by frame stamp
        self.final_truth: GroundTruth | None = None
        self.stats: dict[str, NodeStats] = {}
        self._fences: dict[str, StatsRequest] = {}  # stats requests that ask the recorder to wait

    def add(self, message: msgspec.Struct, at: float | None = None) -> None:
        """One message as it travelled (each type the fold reads has one channel), heard at
        ``at`` (``time.monotonic()``; default: now) for the mission's time split."""
        with self._lock:
            self.time.saw(message, time.monotonic() if at is None else at)
            self._add(message)

    def add_all(self, messages: Iterable[msgspec.Struct]) -> None:
        with self._lock:
            for message in messages:
                self._add(message)

    def _add(self, message: msgspec.Struct) -> None:
        match message:
            case MissionRequest():
                self._requests.setdefault(message.request_id, message)
                self._choose()
            case MissionResult():
                self._mission_results[message.request_id] = message
                self._choose()
            case MissionGraph():
                self.rules = message
                self._choose()
            case ExecuteAck() if message.outcome is Outcome.REJECTED:
                self._refused.add(message.request_id)
            case ExecuteAck():
                self._motion_s[message.request_id] = message.motion_s
            case PlanResult():
                self._plans.setdefault(message.agent, {})[message.request_id] = message
            case ExecuteRequest():
                self._executions.setdefault(message.agent, set()).add(message.request_id)
            case ActionRequest():
                self._actions[message.request_id] = message
            case ActionResult():
                self._results[message.request_id] = message
            case Detections():
                self._frames[message.stamp.to_ns()] = message
            case KbDetectResult():
                self._gated[message.request_id] = message
            case GroundTruth(frame=None):
                self.final_truth = message
            case GroundTruth(found=True, frame=Stamp() as frame):
                self._truth[frame.to_ns()] = message
            case NodeStats():
                self.stats[message.service] = message
            case StatsRequest() if message.expect_recorded:
                self._fences[message.request_id] = message

    def _choose(self) -> None:
        """The mission of the report: the request whose mission the Task Planner ran (its
        ``MissionGraph``); before one is recorded, the first request it did not refuse,
        else the first request."""
        ran = [r for r in self._requests.values()
               if self.rules is not None and r.mission == self.rules.mission]
        not_refused = [r for r in self._requests.values()
                       if (res := self._mission_results.get(r.request_id)) is None
                       or res.outcome is not Outcome.REJECTED]
        chosen = next(iter(ran or not_refused or self._requests.values()), None)
        self.mission_request = chosen
        self.mission_result = (None if chosen is None
                               else self._mission_results.get(chosen.request_id))

    # --- figures ----------------------------------------------------------------------------

    def account(self) -> tuple[int, int] | None:
        """``(sent, recorded)`` as the run counted them at its end: what every process said
        it sent (the run's own count rides in its request to the recorder) against what the
        recorder held; None if the recording has no such count."""
        with self._lock:
            recorder = self.stats.get("recorder")
            fence = None if recorder is None else self._fences.get(recorder.request_id)
            if recorder is None or fence is None or recorder.recorded is None:
                return None
            return fence.expect_recorded + recorder.sent, recorder.recorded

    def agents(self) -> dict[str, AgentMetrics]:
        """Per agent, as the planner counts them: requests that reached planning (refusals
        such as a stale revision are not attempts), those without a path, their time; and the
        trajectories the robot was asked to run (a re-sent request counted once). Plans for
        hyper-arcs that were named next but never asked are counted apart."""
        with self._lock:
            out = {}
            for agent, results in sorted(self._plans.items()):
                made = [r for r in results.values() if r.outcome is not Outcome.REJECTED]
                planned = [r for r in made if r.request_id.split("/", 1)[0] in self._actions]
                unasked = [r for r in made if r.request_id.split("/", 1)[0] not in self._actions]
                out[agent] = AgentMetrics(
                    mp_time_s=sum(r.planning_s for r in planned), mp_attempts=len(planned),
                    mp_failures=sum(r.outcome is not Outcome.SUCCEEDED for r in planned),
                    motions_executed=len(self._executions.get(agent, set())
                                         - self._refused),
                    mp_unasked=len(unasked), mp_unasked_s=sum(r.planning_s for r in unasked),
                    motion_s=sum(self._motion_s.get(rid, 0.0)
                                 for rid in self._executions.get(agent, set())))
            return out

    def handovers(self) -> int:
        """Executed hyper-arcs in which an arm took an object from the other."""
        with self._lock:
            return sum(
                1 for rid, result in self._results.items()
                if result.outcome is Outcome.SUCCEEDED and rid in self._actions
                and any(a.kind is ActionKind.TAKE for a in self._actions[rid].actions))

    def executed(self, kind: ActionKind | None) -> int:
        """Actions of this skill in executed hyper-arcs (navigations); None: those that are
        no skill, the device cycles."""
        with self._lock:
            return sum(
                1 for rid, result in self._results.items()
                if result.outcome is Outcome.SUCCEEDED and rid in self._actions
                for a in self._actions[rid].actions if a.skill is kind)

    def perception(self) -> PerceptionMetrics:
        """Every detection's distance to where the object really was at its frame."""
        with self._lock:
            errors: list[float] = []
            accepted_errors: list[float] = []
            unmatched = rejected = relocated = 0
            for stamp, frame in self._frames.items():
                gated = self._gated.get(frame.request_id)
                if gated is not None:
                    rejected += len(gated.rejected)
                    relocated += len(gated.relocated)
                truth = self._truth.get(stamp)
                if truth is None:
                    unmatched += len(frame.detections)
                    continue
                where = {o.object_id: o.pose.position for o in truth.objects}
                for d in frame.detections:
                    t = where.get(d.object_id)
                    if t is None:
                        unmatched += 1
                        continue
                    p = d.pose.position
                    error = 1000.0 * math.dist((p.x, p.y, p.z), (t.x, t.y, t.z))
                    errors.append(error)
                    if gated is not None and d.object_id in gated.accepted:
                        accepted_errors.append(error)
            return perception_figures(errors, accepted_errors, rejected, unmatched, relocated,
                                      len(self._frames))


def from_recording(messages: Iterable[msgspec.Struct]) -> MissionMetrics:
    metrics = MissionMetrics()
    metrics.add_all(messages)
    return metrics


def printable(text: str) -> str:
    """``text`` with every character a terminal would act on (a NUL, an escape sequence, a
    carriage return) written as its escape: a recording's strings come from whoever sent
    them."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def describe(metrics: MissionMetrics) -> str:
    """The mission part of ``eaog inspect``: the figures of the run's report, rebuilt."""
    request, result = metrics.mission_request, metrics.mission_result
    if request is None:
        return "no mission recorded (no MissionRequest on eaog/tp/mission/req)"
    params = " ".join(f"{k}={v}" for k, v in request.parameters.items())
    lines = [f"mission {request.mission} ({request.task} {params})"]
    report = result.report if result is not None else None
    if result is None:
        lines.append("  no result recorded: the recording ends during the mission")
    elif report is None:
        lines.append(f"  {result.outcome}: {result.detail}")
    else:
        verdict = "reached the goal" if report.success else f"FAILED: {report.message}"
        lines.append(f"  {verdict}: network depth {report.depth}, {report.actions_executed} "
                     f"actions, {len(report.alternatives)} alternatives, "
                     f"{len(report.expansions)} expansions, task planning "
                     f"{report.task_planning_s:.3f} s")
    if metrics.rules is not None:
        rules = metrics.rules
        lines.append(f"  graph {rules.graph_file} (sha256 {rules.graph_sha256[:12]}…)"
                     + (f" and {rules.scene_file}" if rules.scene_file else "")
                     + f": {rules.approval}")
    lines.append(f"  handovers {metrics.handovers()}")
    for agent, m in metrics.agents().items():
        lines.append(f"  {agent}: motion planning {m.mp_time_s:.2f} s, {m.mp_attempts} "
                     f"attempts, {m.mp_failures} failures, {m.motions_executed} motions "
                     f"executed ({m.attempts_per_motion:.2f} attempts a motion, "
                     f"{m.motion_s:.1f} s of motion at its speed limits)"
                     + (f"; {m.mp_unasked} planned ahead for hyper-arcs not asked after all "
                        f"({m.mp_unasked_s:.2f} s)" if m.mp_unasked else ""))
    seen = metrics.perception()
    if seen.detections:
        lines.append(f"  perception: {seen.detections} detections, error median "
                     f"{seen.error_median_mm:.1f} mm (mean {seen.error_mean_mm:.1f}, max "
                     f"{seen.error_max_mm:.1f}), {seen.rejected} refused by the KB's gate, "
                     f"worst accepted {seen.accepted_max_mm:.1f} mm")
    if metrics.final_truth is not None and metrics.final_truth.stacks:
        stacks = " ".join(f"{k}:{v}" for k, v in metrics.final_truth.stacks.items())
        lines.append(f"  ground truth at the end: {stacks}")
    navigations = metrics.executed(ActionKind.NAVIGATE)
    cycles = metrics.executed(None)
    if navigations or cycles:
        lines.append(f"  navigations {navigations}, device cycles {cycles}")
    account = metrics.account()
    if account is not None:
        sent, recorded = account
        verdict = "all recorded" if sent == recorded else "MISMATCH"
        lines.append(f"  messages at the end of the mission: {sent} sent by the stack's "
                     f"processes, {recorded} recorded ({verdict})")
    return "\n".join(map(printable, lines))
