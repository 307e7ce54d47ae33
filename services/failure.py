"""The one way a service core says a step cannot go on: a reason from the protocol's
``FailureReason`` and a sentence for the humans; the node turns it into the reply's
``reason`` and ``detail`` (a motion planner's REJECTED result, the TMP Interface's
INFEASIBLE hyper-arc)."""

from __future__ import annotations

from eaog.protocol.messages import FailureReason


class Refused(Exception):
    def __init__(self, reason: FailureReason, detail: str,
                 in_the_way: tuple[str, ...] = ()) -> None:
        """``in_the_way``: the other robots a ``no_room`` refusal waits for (their bases
        stand where this robot's must stop)."""
        super().__init__(detail)
        self.reason = reason
        self.detail = detail
        self.in_the_way = in_the_way
