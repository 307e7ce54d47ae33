"""Where a mission's time went: executing motions, planning that did not hide behind them,
perceiving, the TMP Interface's own grounding (IK, candidates) and the rest (waiting: for
the task planner, the KB, the links).

A robot's mission lasts at least as long as its motions: what planning, looking and waiting
add on top is what a faster planner, planning ahead or a second robot could take away. The
run's client stamps each request and answer as it hears them (``TimeSplit.saw``); a motion
is executing from its execute request to its ack, a plan is the planner's own time before
its answer (``planning_s``), a look from the perceive request to its answer. Overlaps count
once, in that order: planning while a motion runs is hidden; a look while planning is
planning; what else passes inside a hyper-arc's request is its grounding. Run with
``--motion-time-scale 1`` for the times a robot would take (the simulator otherwise
executes at once, and nothing hides).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import msgspec

from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    ExecuteAck,
    ExecuteRequest,
    MissionRequest,
    MissionResult,
    PerceiveRequest,
    PerceiveResult,
    PlanResult,
)

Interval = tuple[float, float]


class MissionTime(msgspec.Struct, frozen=True):
    """A mission's time (s), split: the parts add up to ``mission_s``."""

    mission_s: float
    executing_s: float
    planning_not_hidden_s: float
    perceiving_s: float
    grounding_s: float
    waiting_s: float

    def describe(self) -> str:
        share = (lambda s: f"{100 * s / self.mission_s:.0f} %") if self.mission_s else str
        return (f"mission {self.mission_s:.1f} s: executing {self.executing_s:.1f} s, "
                f"planning not hidden behind it {self.planning_not_hidden_s:.1f} s, "
                f"perceiving {self.perceiving_s:.1f} s, grounding {self.grounding_s:.1f} s, "
                f"waiting {self.waiting_s:.1f} s "
                f"(planning not hidden and waiting: "
                f"{share(self.planning_not_hidden_s + self.waiting_s)})")


def union(intervals: Iterable[Interval]) -> list[Interval]:
    """The intervals merged where they overlap, in order."""
    out: list[Interval] = []
    for start, end in sorted(i for i in intervals if i[1] > i[0]):
        if out and start <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], end))
        else:
            out.append((start, end))
    return out


def minus(a: Sequence[Interval], b: Sequence[Interval]) -> list[Interval]:
    """What of the merged intervals ``a`` the merged intervals ``b`` leave."""
    out: list[Interval] = []
    for start, end in a:
        cursor = start
        for b_start, b_end in b:
            if b_end <= cursor or b_start >= end:
                continue
            if b_start > cursor:
                out.append((cursor, b_start))
            cursor = max(cursor, b_end)
        if cursor < end:
            out.append((cursor, end))
    return out


def within(a: Sequence[Interval], b: Sequence[Interval]) -> list[Interval]:
    """What the merged intervals ``a`` and ``b`` share."""
    return minus(a, minus(a, b))


def length(intervals: Iterable[Interval]) -> float:
    return sum(end - start for start, end in intervals)


class TimeSplit:
    """Requests and answers as the client heard them, by request id, and the split."""

    def __init__(self) -> None:
        kinds = (ExecuteRequest, PerceiveRequest, ActionRequest)
        self._asked: dict[type, dict[str, float]] = {kind: {} for kind in kinds}
        self._answered: dict[type, dict[str, float]] = {kind: {} for kind in kinds}
        self._plans: dict[str, Interval] = {}
        self._mission: list[float] = []

    def saw(self, message: msgspec.Struct, at: float) -> None:
        """``message`` heard at ``at`` (s, one clock for the whole run); a retry or a re-sent
        answer keeps the first time."""
        match message:
            case ExecuteRequest() | PerceiveRequest() | ActionRequest():
                self._asked[type(message)].setdefault(message.request_id, at)
            case ActionResult():
                self._answered[ActionRequest].setdefault(message.request_id, at)
            case ExecuteAck():
                self._answered[ExecuteRequest].setdefault(message.request_id, at)
            case PerceiveResult():
                self._answered[PerceiveRequest].setdefault(message.request_id, at)
            case PlanResult():
                self._plans.setdefault(message.request_id, (at - message.planning_s, at))
            case MissionRequest() if not self._mission:
                self._mission.append(at)
            case MissionResult() if len(self._mission) == 1:
                self._mission.append(at)

    def _spans(self, kind: type) -> list[Interval]:
        answered = self._answered[kind]
        return union((start, answered[rid]) for rid, start in self._asked[kind].items()
                     if rid in answered)

    def split(self) -> MissionTime | None:
        """The mission's time split, or None before its answer was heard."""
        if len(self._mission) != 2:
            return None
        window = [(self._mission[0], self._mission[1])]
        executing = within(window, self._spans(ExecuteRequest))
        planning = minus(within(window, union(self._plans.values())), executing)
        busy = union([*executing, *planning])
        perceiving = minus(within(window, self._spans(PerceiveRequest)), busy)
        busy = union([*busy, *perceiving])
        grounding = minus(within(window, self._spans(ActionRequest)), busy)
        mission_s = length(window)
        parts = {"executing_s": length(executing), "planning_not_hidden_s": length(planning),
                 "perceiving_s": length(perceiving), "grounding_s": length(grounding)}
        return MissionTime(mission_s=mission_s, **parts,
                           waiting_s=max(0.0, mission_s - sum(parts.values())))
