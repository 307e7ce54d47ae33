"""The mission journal: what a restarted task planner needs to go on where the last one was.

The planner's decisions are a function of the mission request and the results of the action
requests it sent, and of the operator's decisions (the property ``eaog replay --redecide``
checks), so the journal holds only those: the request that began the mission, each action
request before it is sent, each result as it arrives, each decision taken, and the
mission's result. A restarted planner builds the same graph
network again by feeding the journaled results to a new planner in order
in the order it took them up (:func:`journaled`); the requests that were in flight are then
sent again with their ids, and the TMP Interface answers each from its reply cache (or,
having never received it, runs it): no hyper-arc is executed twice.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    DecisionTaken,
    MissionRequest,
    MissionResult,
)
from eaog.services.persist import Journal
from eaog.services.task_planner.dispatch import Dispatch, Feasibility


class Began(msgspec.Struct, tag="began"):
    mission: MissionRequest
    #: Wall-clock start (ns since the epoch), so a resumed mission reports its whole time.
    started_ns: int


class Sent(msgspec.Struct, tag="sent"):
    request: ActionRequest


class Answered(msgspec.Struct, tag="answered"):
    result: ActionResult


class Ended(msgspec.Struct, tag="ended"):
    result: MissionResult


class Decided(msgspec.Struct, tag="decided"):
    taken: DecisionTaken


Entry = Began | Sent | Answered | Ended | Decided


@dataclass
class MissionLog:
    """A journal read back: the mission, its answered requests in order, how it ended."""

    began: Began | None = None
    results: list[ActionResult] = field(default_factory=list)
    #: Requests sent and not answered, in the order they were sent (several when
    #: hyper-arcs of different robots ran at the same time).
    pending: list[ActionRequest] = field(default_factory=list)
    ended: MissionResult | None = None
    decisions: list[DecisionTaken] = field(default_factory=list)


class MissionJournal:
    """The journal of the current mission in one file (each new mission replaces it)."""

    def __init__(self, path: str | Path) -> None:
        self._journal: Journal[Entry] = Journal(path, Entry)

    @property
    def path(self) -> Path:
        return self._journal.path

    def read(self) -> MissionLog:
        log = MissionLog()
        for entry in self._journal.entries():
            if isinstance(entry, Began):
                log = MissionLog(began=entry)
            elif isinstance(entry, Sent):
                log.pending.append(entry.request)
            elif isinstance(entry, Answered):
                answers = [r for r in log.pending if r.request_id == entry.result.request_id]
                if not answers:
                    raise ValueError(f"journal {self.path}: result {entry.result.request_id!r} "
                                     "answers no pending request")
                log.results.append(entry.result)
                log.pending.remove(answers[0])
            elif isinstance(entry, Decided):
                log.decisions.append(entry.taken)
            else:
                log.ended = entry.result
        return log

    def begin(self, mission: MissionRequest, started_ns: int) -> None:
        self._journal.restart(Began(mission, started_ns))

    def sent(self, request: ActionRequest) -> None:
        self._journal.append(Sent(request))

    def answered(self, result: ActionResult) -> None:
        self._journal.append(Answered(result))

    def decided(self, taken: DecisionTaken) -> None:
        self._journal.append(Decided(taken))

    def ended(self, result: MissionResult) -> None:
        self._journal.append(Ended(result))


def journaled(live: Feasibility, journal: MissionJournal, concurrent: bool = False,
              replay: list[ActionResult] | None = None) -> Dispatch:
    """The planner's dispatch through ``journal``: each request journaled before it goes
    out and each answer as the planner takes it up; the answers of ``replay`` (an earlier
    journal's, a resumed mission) taken up first, in their order, without asking again."""
    return Dispatch(live, concurrent, replay or [], sending=journal.sent,
                    taken_up=journal.answered)
