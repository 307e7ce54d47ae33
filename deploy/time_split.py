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

Of several robots, each robot's time is split the same way from its own motions, plans, looks
and hyper-arcs (a robot waits while the other works), and ``moving_together_s`` is how long
two or more of them were executing at once: what concurrent hyper-arcs would make large.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping, Sequence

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


class TimeParts(msgspec.Struct, frozen=True):
    """A mission's time (s), or one robot's of it, split: the parts add up to
    ``mission_s``; ``for_space_s`` is the part of ``waiting_s`` a robot's planned hyper-arcs
    waited for the space another robot's held (``ActionResult.waited_s``)."""

    mission_s: float
    executing_s: float
    planning_not_hidden_s: float
    perceiving_s: float
    grounding_s: float
    waiting_s: float
    for_space_s: float = 0.0

    def describe(self, what: str = "mission") -> str:
        share = (lambda s: f"{100 * s / self.mission_s:.0f} %") if self.mission_s else str
        return (f"{what} {self.mission_s:.1f} s: executing {self.executing_s:.1f} s, "
                f"planning not hidden behind it {self.planning_not_hidden_s:.1f} s, "
                f"perceiving {self.perceiving_s:.1f} s, grounding {self.grounding_s:.1f} s, "
                f"waiting {self.waiting_s:.1f} s"
                + (f" ({self.for_space_s:.1f} s of it for another robot's space) "
                   if self.for_space_s else " ") +
                f"(planning not hidden and waiting: "
                f"{share(self.planning_not_hidden_s + self.waiting_s)})")


class MissionTime(TimeParts, frozen=True):
    """The mission's time split; of several robots, each robot's too, and how long two or
    more were executing at once."""

    by_robot: dict[str, TimeParts] = {}
    moving_together_s: float = 0.0

    def describe_all(self) -> list[str]:
        """The mission's line, then one per robot (of several)."""
        lines = [self.describe()]
        if self.by_robot:
            lines += [parts.describe(f"robot {rid}") for rid, parts in self.by_robot.items()]
            lines.append(f"robots executing at the same time: {self.moving_together_s:.1f} s")
        return lines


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
        #: Of several robots, the robot of each arm and base agent of the graph (the run
        #: sets it); each request's robot, by kind and id.
        self.robot_of: Mapping[str, str] = {}
        self._robot: dict[type, dict[str, str]] = {kind: {} for kind in kinds}
        self._plan_robot: dict[str, str] = {}
        #: How long each hyper-arc's robot waited for another's space, by request id.
        self._waited: dict[str, float] = {}

    def saw(self, message: msgspec.Struct, at: float) -> None:
        """``message`` heard at ``at`` (s, one clock for the whole run); a retry or a re-sent
        answer keeps the first time."""
        match message:
            case ExecuteRequest() | PerceiveRequest() | ActionRequest():
                self._asked[type(message)].setdefault(message.request_id, at)
                robot = self._robot_in(message)
                if robot is not None:
                    self._robot[type(message)].setdefault(message.request_id, robot)
            case ActionResult():
                self._answered[ActionRequest].setdefault(message.request_id, at)
                self._waited.setdefault(message.request_id, message.waited_s)
            case ExecuteAck():
                self._answered[ExecuteRequest].setdefault(message.request_id, at)
            case PerceiveResult():
                self._answered[PerceiveRequest].setdefault(message.request_id, at)
            case PlanResult():
                self._plans.setdefault(message.request_id, (at - message.planning_s, at))
                robot = _labelled(message.agent)
                if robot is not None:
                    self._plan_robot.setdefault(message.request_id, robot)
            case MissionRequest() if not self._mission:
                self._mission.append(at)
            case MissionResult() if len(self._mission) == 1:
                self._mission.append(at)

    def _robot_in(self, message: ExecuteRequest | PerceiveRequest | ActionRequest
                  ) -> str | None:
        """The robot a request is of, of several robots (None of one)."""
        if not self.robot_of:
            return None
        match message:
            case ExecuteRequest():
                return _labelled(message.agent)
            case PerceiveRequest():
                return message.robot
            case _:
                return next((self.robot_of[a.agent] for a in message.actions
                             if a.agent in self.robot_of), None)

    def _spans(self, kind: type, robot: str | None = None) -> list[Interval]:
        answered, of = self._answered[kind], self._robot[kind]
        return union((start, answered[rid]) for rid, start in self._asked[kind].items()
                     if rid in answered and (robot is None or of.get(rid) == robot))

    def _parts(self, window: list[Interval], robot: str | None = None
               ) -> tuple[dict[str, float], list[Interval]]:
        """The split's parts (s) of everything or of one robot, and its executing spans."""
        executing = within(window, self._spans(ExecuteRequest, robot))
        plans = (self._plans.values() if robot is None else
                 [span for rid, span in self._plans.items()
                  if self._plan_robot.get(rid) == robot])
        planning = minus(within(window, union(plans)), executing)
        busy = union([*executing, *planning])
        perceiving = minus(within(window, self._spans(PerceiveRequest, robot)), busy)
        busy = union([*busy, *perceiving])
        grounding = minus(within(window, self._spans(ActionRequest, robot)), busy)
        return ({"executing_s": length(executing), "planning_not_hidden_s": length(planning),
                 "perceiving_s": length(perceiving), "grounding_s": length(grounding)},
                executing)

    def split(self) -> MissionTime | None:
        """The mission's time split (and each robot's, of several), or None before its
        answer was heard."""
        if len(self._mission) != 2:
            return None
        window = [(self._mission[0], self._mission[1])]
        mission_s = length(window)
        parts, _ = self._parts(window)
        by_robot: dict[str, TimeParts] = {}
        moving: list[list[Interval]] = []
        for robot in dict.fromkeys(self.robot_of.values()):
            own, executing = self._parts(window, robot)
            # A claim's wait lies inside its hyper-arc's request, after its planning and
            # before its first motion: grounding by the spans, waiting in truth.
            for_space = min(own["grounding_s"], sum(
                s for rid, s in self._waited.items()
                if self._robot[ActionRequest].get(rid) == robot))
            own["grounding_s"] -= for_space
            by_robot[robot] = TimeParts(mission_s=mission_s, **own,
                                        waiting_s=max(0.0, mission_s - sum(own.values())),
                                        for_space_s=for_space)
            moving.append(executing)
        together = union(i for a, b in itertools.combinations(moving, 2) for i in within(a, b))
        return MissionTime(mission_s=mission_s, **parts,
                           waiting_s=max(0.0, mission_s - sum(parts.values())),
                           by_robot=by_robot if len(by_robot) > 1 else {},
                           moving_together_s=length(together))


def _labelled(agent: str) -> str | None:
    """The robot of an agent labelled ``ROBOT:AGENT`` (a run of several robots), else
    None."""
    robot, colon, _ = agent.partition(":")
    return robot if colon else None
