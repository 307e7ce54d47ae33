"""The one way a service core says a step cannot go on: a reason from the protocol's
``FailureReason`` and a sentence for the humans; the node turns it into the reply's
``reason`` and ``detail`` (a motion planner's REJECTED result, the TMP Interface's
INFEASIBLE hyper-arc)."""

from __future__ import annotations

from eaog.protocol.messages import FailureReason


class Refused(Exception):
    def __init__(self, reason: FailureReason, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail
