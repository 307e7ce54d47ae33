"""Skills: how the TMP Interface grounds one kind of action on one kind of thing.

A skill turns a symbolic action into *candidates*: each a way of doing it (a grasp angle, a
placement spot, a base pose) that, applied to the planned world, yields the steps to run
(arm or base motions to joint goals, device commands) or refuses with a reason. The loop
(``interface.py``) plans every motion of every candidate it tries with the agents' motion
planners, in order, and executes nothing until the whole hyper-arc is planned.

Skills are chosen by action kind and by the shape of the object the action names: rings on
rods (the Tower of Hanoi's rim grasps and rod stacks, with that task's rule that only a
top ring moves), boxes and cylinders (top grasps, placement in a place's region or inside a
receptacle through its open top), the base's ``navigate`` (base poses sampled in the
area's region, nearest first to what the arms do next), and device actions. A skill also
says which facts about its objects hold in a world (``on(object, place)``), so the KB is
written from geometry, not from what the action's name promised.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

from eaog.protocol.messages import Action, Fact, ObjectState
from eaog.services.tmp_interface.state import PlanState, Step

#: One way of doing an action: the steps it takes from the given (planned) world, or a
#: ``Refused`` saying why not. It may change the world it is given (a trial copy).
Candidate = Callable[[PlanState], list[Step]]


class Skill(Protocol):
    def handles(self, action: Action, state: PlanState) -> bool:
        """Whether this skill grounds ``action`` (by kind, agent and object shape)."""
        ...

    def candidates(self, action: Action, state: PlanState, after: Sequence[Action]
                   ) -> Sequence[Candidate]:
        """The ways of doing ``action`` in ``state``, best first; ``after`` are the actions
        of the hyper-arc that follow it (what a base pose must serve)."""
        ...

    def covers(self, obj: ObjectState) -> bool:
        """Whether this skill keeps the facts about ``obj``."""
        ...

    def facts(self, world: PlanState) -> list[Fact]:
        """The placement facts about its objects that hold in ``world``."""
        ...

    def off_place(self, world: PlanState, oid: str, place: str) -> float | None:
        """How far (m) ``oid``, one of its objects, stands off ``place``, where the symbolic
        state holds it; None when it stands there (or ``place`` is none of this skill's)."""
        ...
