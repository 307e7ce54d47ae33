"""Motion plan requests sent to the planners before the TMP Interface decides on them: the
answers wait, per question, for the decision that asks the same question (planning runs
ahead of execution; see ``TmpInterface``)."""

from __future__ import annotations

from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor, wait
from typing import Protocol

import msgspec

from eaog.protocol.messages import PlanRequest, PlanResult


class MotionPlanning(Protocol):
    def plan(self, request: PlanRequest) -> PlanResult: ...


class SentAhead:
    """Motion plan requests sent before they are decided on, one thread per agent (each
    agent's planner answers one request at a time, in the order sent), and their answers
    handed out to the identical request when deciding reaches it."""

    def __init__(self, planners: Mapping[str, MotionPlanning]) -> None:
        self._planners = planners
        self._pools = {agent: ThreadPoolExecutor(1, thread_name_prefix=f"ahead-{agent}")
                       for agent in planners}
        #: By question (``_key``): the hyper-arc request it was sent for, and its answer.
        self._sent: dict[bytes, tuple[str, Future[PlanResult]]] = {}
        self.sent = 0  # requests sent ahead...
        self.used = 0  # ...and those whose answer was used

    def send(self, request: PlanRequest) -> None:
        key = question_of(request)
        if key not in self._sent:
            self._sent[key] = (_hyperarc_of(request.request_id), self._pools[
                request.agent].submit(self._planners[request.agent].plan, request))
            self.sent += 1

    def plan(self, request: PlanRequest) -> PlanResult:
        """The answer to ``request``: the one sent ahead if it was, else asked now (after
        what is sent ahead to that agent, which its planner is busy with anyway)."""
        sent = self._sent.pop(question_of(request), None)
        if sent is not None:
            self.used += 1
            return sent[1].result()
        return self._pools[request.agent].submit(self._planners[request.agent].plan,
                                                 request).result()

    def settle(self, request_id: str) -> None:
        """Wait out what was sent ahead for hyper-arc ``request_id`` and not used (a failed
        first choice's later motions), so that none of it is still planning during the
        next; what was sent for the requests named after it stays."""
        mine = [key for key, (owner, _) in self._sent.items() if owner == request_id]
        wait([self._sent[key][1] for key in mine])  # an unused answer is no one's business
        for key in mine:
            del self._sent[key]

    def drop(self) -> None:
        """Forget all that was sent ahead: what has not started is never asked; what has
        runs out in its planner (the answer is thrown away)."""
        for _, future in self._sent.values():
            future.cancel()
        self._sent.clear()

    def close(self) -> None:
        for pool in self._pools.values():
            pool.shutdown(wait=True, cancel_futures=True)


def question_of(request: PlanRequest) -> bytes:
    """What makes two plan requests the same question: all but the KB revision they name,
    which only says how recent a mirror the planner must have (every pose and joint the
    motion depends on is in the request)."""
    return msgspec.json.encode(msgspec.structs.replace(request, kb_revision=0))


def _hyperarc_of(plan_id: str) -> str:
    """The hyper-arc request a plan request's id belongs to (``_plan_id``, then ``#`` and
    what the question is)."""
    return plan_id.split("/", 1)[0]
