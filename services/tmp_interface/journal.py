"""What the TMP Interface keeps of the hyper-arc under way, so that its restart finishes it.

A hyper-arc is planned, then executed motion by motion; the Task Planner, whose request
outlives a killed TMP Interface, asks the restarted one again with the same request id. The
new process has no reply cache and no memory of the motions: planning afresh from the
knowledge base (not updated until the hyper-arc ends) would start from a world the robot has
left (a disk already lifted, handed over), and every later hyper-arc would fail on it
(measured: a kill mid-handover ended Hanoi after 160 expansions, "right_arm does not hold
disk1"). So before the first motion the world and the steps are written here; the restarted
process, asked the same id, sends the same motions with the same ids (the robot answers
those it ran from its reply cache and runs the rest), and once answered the result is kept
too, so a request asked again after its answer is answered, never run twice.

One entry, the last hyper-arc's, written atomically in the service's state folder.
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from eaog.protocol.messages import ActionResult
from eaog.services.persist import read_state, write_atomic
from eaog.services.tmp_interface.state import DeviceStep, Motion, PlanState, Step


class _Step(msgspec.Struct, omit_defaults=True, forbid_unknown_fields=True):
    """One step, as the union of two dataclasses cannot be told apart when read."""

    motion: Motion | None = None
    device: DeviceStep | None = None

    def step(self) -> Step:
        found = self.motion if self.motion is not None else self.device
        if found is None:
            raise ValueError("a journalled step is neither a motion nor a device's")
        return found


class _Entry(msgspec.Struct, forbid_unknown_fields=True):
    request_id: str
    #: The world the steps start from (before the first).
    world: PlanState
    steps: list[_Step]
    result: ActionResult | None = None


class ActionJournal:
    """The hyper-arc under way (or the last one answered), in one file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._entry = read_state(self.path, _Entry, "the TMP Interface's journal")

    def begin(self, request_id: str, world: PlanState, steps: list[Step]) -> None:
        """Before the first step runs: once on disk, a restart resumes it."""
        self._entry = _Entry(request_id, world, [
            _Step(motion=s) if isinstance(s, Motion) else _Step(device=s) for s in steps])
        write_atomic(self.path, msgspec.json.encode(self._entry))

    def finish(self, result: ActionResult) -> None:
        """The hyper-arc's answer: asked again, it is answered with this."""
        if self._entry is not None and self._entry.request_id == result.request_id:
            self._entry = msgspec.structs.replace(self._entry, result=result)
            write_atomic(self.path, msgspec.json.encode(self._entry))

    def answered(self, request_id: str) -> ActionResult | None:
        entry = self._entry
        return entry.result if entry is not None and entry.request_id == request_id else None

    def unfinished(self, request_id: str) -> tuple[PlanState, list[Step]] | None:
        """The world and steps of ``request_id`` when it began and was not answered (a
        restart came in between)."""
        entry = self._entry
        if entry is None or entry.request_id != request_id or entry.result is not None:
            return None
        return entry.world, [s.step() for s in entry.steps]
