"""One device's core: its cycle, what it refuses and why, and the facts a cycle makes true.

What is inside the device comes from the knowledge base's facts ``in(OBJECT, DEVICE)`` at
the start of a cycle. A cycle runs for ``cycle_s`` (a symbolic wait: no geometry changes);
when it ends, ``EFFECT(OBJECT)`` holds for every object the cycle was started on, e.g.
``sterilised(sample1)``. Refusals say why: a cycle already running (DEVICE_BUSY), nothing
inside (DEVICE_EMPTY), an object the KB does not know (UNKNOWN_OBJECT), an object not inside
(NOT_INSIDE), an action this device does not do (INVALID_REQUEST). Nothing here imports
zenoh; the node (``node.py``) serves it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import msgspec

from eaog.protocol.messages import (
    DeviceAck,
    DeviceCommand,
    DeviceRequest,
    Fact,
    FailureReason,
    KbSnapshot,
    Outcome,
)
from eaog.services.persist import read_state, write_atomic


class DeviceConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    #: The device's agent name in the graph (``steriliser``).
    name: str
    #: The graph's action it performs (``sterilise``), and the predicate a cycle makes true
    #: of each object it ran on (``sterilised``).
    action: str
    effect: str
    #: How long a cycle lasts (s): short by default, so missions are quick; reported.
    cycle_s: float = 0.5

    def __post_init__(self) -> None:
        for field, value in (("name", self.name), ("action", self.action),
                             ("effect", self.effect)):
            if not value.replace("_", "").isalnum():
                raise ValueError(f"device {field} {value!r}: use letters, digits and _")
        if not 0 <= self.cycle_s <= 3600:
            raise ValueError(f"cycle_s must be within 0..3600 s, got {self.cycle_s}")


class Cycle(msgspec.Struct, forbid_unknown_fields=True):
    """A cycle under way: on what, for which request, until when (Unix ns: it must mean
    the same to the process that resumes it)."""

    targets: list[str]
    request_id: str
    ends_at_ns: int


class DeviceState(msgspec.Struct, forbid_unknown_fields=True):
    """What a restarted device resumes: its count, its last cycle's facts, and the cycle
    under way (which then ends when it would have)."""

    cycles: int
    last: list[Fact]
    revision: int
    running: Cycle | None = None


class Device:
    """A device between requests: at most one cycle at a time, ended by a timer that enters
    its facts into the KB through ``commit`` (returns the new KB revision). With a
    ``state_file`` it is saved at each start and end of a cycle and resumed at start: a
    cycle cut short by a kill still ends, and its facts enter the KB once (the commit's
    request id is the cycle's)."""

    def __init__(self, config: DeviceConfig,
                 commit: Callable[[list[Fact], str], int],
                 state_file: str | None = None) -> None:
        self.config = config
        self._commit = commit
        self._state_file = state_file
        self._lock = threading.Lock()
        self._idle = threading.Condition(self._lock)
        self._ends_at: float | None = None
        self._timer: threading.Timer | None = None
        self._cycle: Cycle | None = None
        self._cycles = 0
        self._last: list[Fact] = []
        self._revision = -1
        saved = None if state_file is None else read_state(state_file, DeviceState,
                                                           "device state")
        if saved is not None:
            self._cycles, self._last, self._revision = saved.cycles, saved.last, saved.revision
            if saved.running is not None:
                left = max(0.0, (saved.running.ends_at_ns - time.time_ns()) / 1e9)
                self._begin(saved.running, left)

    @property
    def resumed_cycle(self) -> bool:
        """Whether a cycle of an earlier process goes on."""
        return self._cycle is not None

    def _begin(self, cycle: Cycle, seconds: float) -> None:
        """Start the timer of ``cycle`` (under the lock, or before the device is shared)."""
        self._cycle = cycle
        self._ends_at = time.monotonic() + seconds
        self._timer = threading.Timer(seconds, self._finish,
                                      args=(cycle.targets, cycle.request_id))
        self._timer.daemon = True
        self._timer.start()

    def _save_locked(self) -> None:
        if self._state_file is not None:
            write_atomic(self._state_file, msgspec.json.encode(DeviceState(
                self._cycles, self._last, self._revision, self._cycle)))

    def handle(self, request: DeviceRequest, world: KbSnapshot | None) -> DeviceAck:
        """Answer ``request``; ``world`` is the KB as it is now (needed to start a cycle)."""
        if request.device != self.config.name:
            return self._ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                             f"this is {self.config.name}, not {request.device}")
        if request.command is DeviceCommand.STATUS:
            return self._ack(request, Outcome.SUCCEEDED)
        return self._start(request, world)

    def _start(self, request: DeviceRequest, world: KbSnapshot | None) -> DeviceAck:
        name = self.config.name
        if request.action != self.config.action:
            return self._ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                             f"{name} does {self.config.action!r}, not {request.action!r}")
        if world is None:
            return self._ack(request, Outcome.FAILED, FailureReason.TIMEOUT,
                             "the knowledge base did not answer")
        known = {o.object_id for o in world.objects}
        inside = {f.args[0] for f in world.facts
                  if f.predicate == "in" and len(f.args) == 2 and f.args[1] == name}
        with self._lock:
            if self._ends_at is not None:
                return self._ack_locked(request, Outcome.INFEASIBLE,
                                        FailureReason.DEVICE_BUSY,
                                        f"{name} is running a cycle")
            unknown = [o for o in request.objects if o not in known]
            if unknown:
                return self._ack_locked(request, Outcome.REJECTED,
                                        FailureReason.UNKNOWN_OBJECT,
                                        f"no object {', '.join(unknown)} in the KB")
            if not inside:
                return self._ack_locked(request, Outcome.INFEASIBLE,
                                        FailureReason.DEVICE_EMPTY, f"{name} is empty")
            outside = [o for o in request.objects if o not in inside]
            if outside:
                return self._ack_locked(request, Outcome.INFEASIBLE, FailureReason.NOT_INSIDE,
                                        f"{', '.join(outside)} not in {name} (inside: "
                                        f"{', '.join(sorted(inside))})")
            targets = list(request.objects) or sorted(inside)
            self._begin(Cycle(targets, request.request_id,
                              time.time_ns() + int(self.config.cycle_s * 1e9)),
                        self.config.cycle_s)
            self._save_locked()
            return self._ack_locked(request, Outcome.SUCCEEDED,
                                    detail=f"{self.config.action} {', '.join(targets)}: "
                                    f"{self.config.cycle_s:g} s")

    def _finish(self, targets: list[str], request_id: str) -> None:
        facts = [Fact(self.config.effect, [t]) for t in targets]
        try:
            revision = self._commit(facts, request_id)
        except Exception:  # the KB gone: the cycle ends, its facts are not known to be in
            revision = -1
            facts = []
        with self._lock:
            self._ends_at, self._timer, self._cycle = None, None, None
            self._cycles += 1
            self._last, self._revision = facts, revision
            self._save_locked()
            self._idle.notify_all()

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until no cycle runs (tests; a node closing)."""
        with self._idle:
            return self._idle.wait_for(lambda: self._ends_at is None, timeout=timeout_s)

    def close(self) -> None:
        with self._lock:
            timer = self._timer
        if timer is not None:
            timer.cancel()

    def _ack(self, request: DeviceRequest, outcome: Outcome,
             reason: FailureReason = FailureReason.NONE, detail: str = "") -> DeviceAck:
        with self._lock:
            return self._ack_locked(request, outcome, reason, detail)

    def _ack_locked(self, request: DeviceRequest, outcome: Outcome,
                    reason: FailureReason = FailureReason.NONE, detail: str = "") -> DeviceAck:
        remaining = 0.0 if self._ends_at is None else max(0.0, self._ends_at - time.monotonic())
        return DeviceAck(request_id=request.request_id, device=self.config.name,
                         outcome=outcome, reason=reason, detail=detail,
                         running=self._ends_at is not None, remaining_s=remaining,
                         cycles=self._cycles, facts=list(self._last),
                         kb_revision=self._revision)
