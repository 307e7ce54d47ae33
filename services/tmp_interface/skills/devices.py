"""Device actions (the verb each device agent of the graph declares: ``sterilise``,
``incubate``): no motion, a cycle of the device agent.

A device works on what is inside it: the scene's place named after the device (a
receptacle). Grounding checks, in the world as the hyper-arc will have left it, that every
object the action names is inside, and refuses with NOT_INSIDE otherwise, before anything
runs; the device itself refuses what it cannot do when the step runs (busy, empty).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Protocol

from eaog.graphs.scene import Scene, place_of
from eaog.protocol.messages import (
    Action,
    DeviceAck,
    DeviceCommand,
    DeviceRequest,
    Fact,
    FailureReason,
    ObjectState,
    Outcome,
)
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


class Devices(Protocol):
    def command(self, request: DeviceRequest) -> DeviceAck: ...


def run_cycle(devices: Devices, step_id: str, step: DeviceStep, poll_s: float, grace_s: float,
              started: Callable[[], None]) -> Refused | None:
    """Start ``step``'s cycle (``started`` is called once the device took it) and wait for
    its end, asking every ``poll_s``; refused when the device will not, or is still running
    ``grace_s`` after it said it would end."""
    ack = devices.command(DeviceRequest(step_id, step.agent, DeviceCommand.START,
                                        step.action, step.objects))
    if ack.outcome is not Outcome.SUCCEEDED:
        return Refused(ack.reason, ack.detail)
    started()
    deadline = time.monotonic() + ack.remaining_s + grace_s
    for n in range(1_000_000):
        status = devices.command(DeviceRequest(f"{step_id}/s{n}", step.agent,
                                               DeviceCommand.STATUS))
        if not status.running:
            return None
        if time.monotonic() > deadline:
            return Refused(FailureReason.TIMEOUT, f"{step.agent}'s cycle still running "
                           f"{grace_s:g} s after it was due to end")
        time.sleep(min(poll_s, max(status.remaining_s, 0.001)))
    return Refused(FailureReason.TIMEOUT, f"{step.agent} never finished")
