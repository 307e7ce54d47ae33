"""Device actions (the verb each device agent of the graph declares: ``sterilise``,
``incubate``): no motion, a cycle of the device agent.

A device works on what is inside it: the scene's place named after the device (a
receptacle). Grounding checks, in the world as the hyper-arc will have left it, that every
object the action names is inside, and refuses with NOT_INSIDE otherwise, before anything
runs; the device itself refuses what it cannot do when the step runs (busy, empty).
"""

from __future__ import annotations

from collections.abc import Sequence

from eaog.graphs.scene import Scene, place_of
from eaog.protocol.messages import Action, Fact, FailureReason, ObjectState
from eaog.services.failure import Refused
from eaog.services.tmp_interface.skills import Candidate
from eaog.services.tmp_interface.state import DeviceStep, PlanState, Step


class DeviceSkill:
    def __init__(self, scene: Scene) -> None:
        self.scene = scene

    def handles(self, action: Action, state: PlanState) -> bool:
        return action.skill is None  # not a motion: a device's verb

    def covers(self, obj: ObjectState) -> bool:
        return False

    def off_place(self, world: PlanState, oid: str, place: str) -> float | None:
        return None  # it moves no objects

    def facts(self, world: PlanState) -> list[Fact]:
        return []

    def candidates(self, action: Action, state: PlanState, after: Sequence[Action]
                   ) -> Sequence[Candidate]:
        device, oid = action.agent, action.params["object"]
        if device not in self.scene.regions:
            raise Refused(FailureReason.INVALID_REQUEST,
                          f"{device} has no place with a size in the scene (its inside)")

        def steps(trial: PlanState) -> list[Step]:
            if oid not in trial.poses:
                raise Refused(FailureReason.UNKNOWN_OBJECT, f"no object {oid!r} in the KB")
            # Inside is standing at the device's place, as the KB's in(OBJECT, DEVICE) says.
            inside = (trial.holder_of(oid) is None
                      and place_of(self.scene, trial.objects[oid], trial.poses[oid][0]) == device)
            if not inside:
                raise Refused(FailureReason.NOT_INSIDE, f"{oid} is not inside the {device}")
            return [DeviceStep(device, action.kind, [oid], f"{action.kind} {oid}")]

        return [steps]
