"""A symbolic stand-in for the TMP Interface, for planning without geometry (``--task-only``).

Every action is feasible unless a failure rule says otherwise, so the graph engine, the
alternatives and the network expansion can be exercised end to end, and reproducibly
(seeded), before motion planning exists.
"""

from __future__ import annotations

import fnmatch
import random
import re
from dataclasses import dataclass

from eaog.protocol.messages import ActionRequest, ActionResult, FailureReason, Outcome

_RULE = re.compile(r"^(?P<glob>[^#]+)(?:#(?P<times>[0-9]+))?$")


@dataclass
class FailRule:
    """Fail actions whose label matches ``glob`` (``fnmatch``), the first ``times`` times
    (always when None). Labels look like ``pick(at=rodA,object=disk1)@right_arm``."""

    glob: str
    times: int | None = None
    used: int = 0

    @classmethod
    def parse(cls, text: str) -> FailRule:
        """``GLOB`` or ``GLOB#K``: e.g. ``place(*rodC*)@right_arm`` or ``pick(*disk2)@*#1``."""
        match = _RULE.match(text.strip())
        if not match or not match.group("glob"):
            raise ValueError(f"bad failure rule {text!r}: expected GLOB or GLOB#COUNT")
        times = match.group("times")
        return cls(match.group("glob"), int(times) if times is not None else None)

    def fires(self, label: str) -> bool:
        if not fnmatch.fnmatchcase(label, self.glob):
            return False
        if self.times is not None and self.used >= self.times:
            return False
        self.used += 1
        return True


class SymbolicFeasibility:
    """Answers action requests from rules and a seeded coin, never from geometry."""

    def __init__(self, rules: list[FailRule] | None = None, infeasible_prob: float = 0.0,
                 seed: int = 0) -> None:
        if not 0.0 <= infeasible_prob < 1.0:
            raise ValueError(f"infeasible probability {infeasible_prob} is not in [0, 1)")
        self.rules = rules or []
        self.infeasible_prob = infeasible_prob
        self.random = random.Random(seed)

    def attempt(self, request: ActionRequest) -> ActionResult:
        result = ActionResult(request_id=request.request_id, outcome=Outcome.SUCCEEDED,
                              attempts=len(request.actions))
        for index, action in enumerate(request.actions):
            label = action.label()
            rule = next((r for r in self.rules if r.fires(label)), None)
            if rule is not None or (self.infeasible_prob and
                                    self.random.random() < self.infeasible_prob):
                why = f"rule {rule.glob!r}" if rule else f"p={self.infeasible_prob}"
                result = ActionResult(request_id=request.request_id,
                                      outcome=Outcome.INFEASIBLE,
                                      reason=FailureReason.INJECTED, failed_action=index,
                                      detail=f"{label} injected infeasible ({why})",
                                      attempts=index + 1)
                break
        return result
