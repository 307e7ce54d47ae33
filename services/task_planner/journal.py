"""The mission journal: what a restarted task planner needs to go on where the last one was.

The planner's decisions are a function of the mission request and the results of the action
requests it sent, and of the operator's decisions (the property ``eaog replay --redecide``
checks), so the journal holds only those: the request that began the mission, each action
request before it is sent, each result as it arrives, each decision taken, and the
mission's result. A restarted planner builds the same graph
network again by feeding the journaled results to a new planner in order
(:class:`Replayed`); the request that was in flight is then sent again with its id, and the
TMP Interface answers it from its reply cache (or, having never received it, runs it): no
hyper-arc is executed twice.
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
from eaog.services.task_planner.planner import Feasibility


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
    pending: ActionRequest | None = None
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
                log.pending = entry.request
            elif isinstance(entry, Answered):
                if log.pending is None or log.pending.request_id != entry.result.request_id:
                    raise ValueError(f"journal {self.path}: result {entry.result.request_id!r} "
                                     "answers no pending request")
                log.results.append(entry.result)
                log.pending = None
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


class Journaled:
    """A ``Feasibility`` that journals each request before it goes out and each result as
    it comes back, answering the first ones from an earlier journal (a resumed mission)."""

    def __init__(self, live: Feasibility, journal: MissionJournal,
                 replay: list[ActionResult] | None = None) -> None:
        self._live = live
        self._journal = journal
        self._replay = list(replay or [])
        self._replayed = 0
        #: Whether the last answer came from the journal (its status went out before).
        self.last_replayed = False

    def attempt(self, request: ActionRequest) -> ActionResult:
        self.last_replayed = self._replayed < len(self._replay)
        if self.last_replayed:
            result = self._replay[self._replayed]
            if result.request_id != request.request_id:
                raise ValueError(f"journal {self._journal.path}: the resumed mission asked "
                                 f"{request.request_id!r} where the journal has "
                                 f"{result.request_id!r} (the graph changed since?)")
            self._replayed += 1
            return result
        self._journal.sent(request)
        result = self._live.attempt(request)
        self._journal.answered(result)
        return result
