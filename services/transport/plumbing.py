"""The parts of :class:`~eaog.services.transport.node.Node` below its API: counters, the
worker thread of each subscribed key, and the demultiplexer matching replies to calls."""

from __future__ import annotations

import contextlib
import enum
import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Final

import msgspec

from eaog.services.transport import heartbeat

log = logging.getLogger(__name__)

#: Request ids remembered after their call ended, to tell late replies from foreign ones.
_ENDED_IDS: Final = 4096
#: How long a node's close waits for a worker that is inside a handler.
_WORKER_JOIN_S: Final = 5.0


class QuietLog:
    """Warnings about bad input, at most one line per key per ``interval_s`` with a count of
    those held back: hostile traffic must not flood a service's output (measured: 16 927
    lines for 21 000 malformed payloads before this)."""

    def __init__(self, logger: logging.Logger, interval_s: float = 10.0) -> None:
        self._log = logger
        self._interval_s = interval_s
        self._lock = threading.Lock()
        self._last: dict[str, tuple[float, int]] = {}  # key -> (last logged, held back)

    def warning(self, key: str, message: str) -> None:
        now = time.monotonic()
        with self._lock:
            last, held = self._last.get(key, (-self._interval_s, 0))
            if now - last < self._interval_s:
                self._last[key] = (last, held + 1)
                return
            self._last[key] = (now, 0)
        more = f" ({held} more like it since the last report)" if held else ""
        self._log.warning("%s%s", message, more)


class Delivery(enum.Enum):
    """What became of a reply handed to the demultiplexer."""

    DELIVERED = "delivered"
    LATE = "late"  # after its call's deadline: dropped
    DUPLICATE = "duplicate"  # the call already had its reply (a server re-sent it)
    FOREIGN = "foreign"  # another caller's reply on the shared reply key


class Counters(msgspec.Struct, frozen=True):
    """A snapshot of what a node has sent and received (per concrete key)."""

    sent: dict[str, int]
    received: dict[str, int]
    #: Replies that arrived after their call's deadline: dropped, never delivered.
    late_replies: int = 0
    #: Second replies to an already answered call (the server re-sent a cached reply).
    duplicate_replies: int = 0
    #: Payloads that did not decode as the key's message type (and their samples dropped).
    decode_errors: int = 0
    #: ``Rejected`` replies a subscriber to an Rpc's replies saw go by (not errors: a
    #: server's answer to a request it could not read).
    rejected_replies_seen: int = 0
    #: Handlers or callbacks that raised, or handlers that returned a wrong reply.
    handler_errors: int = 0
    #: Handler invocations (a retried request id served from the cache does not count).
    handler_calls: int = 0
    #: Requests answered again from the reply cache.
    cached_replies: int = 0
    #: Samples dropped because their key's worker queue was full.
    backlog_drops: int = 0
    #: Requests re-published by :meth:`Node.call` after an attempt got no reply.
    retries: int = 0
    #: ...and at once because the callee restarted (its token went and came back).
    restart_resends: int = 0
    #: Unreadable requests answered ``Rejected``, and those without a readable request id
    #: (nobody to answer: counted only).
    rejected_requests: int = 0
    unanswerable_requests: int = 0


class CounterBook:
    """Thread-safe counters that tests and supervisors can also wait on."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._sent: dict[str, int] = {}
        self._sent_total = 0
        #: Called with the running total under the lock after each send (a Tally).
        self._on_sent: Callable[[int], None] | None = None
        self._received: dict[str, int] = {}
        # Every count of Counters but the per-key ones, so no name is kept twice.
        self._scalars: dict[str, int] = dict.fromkeys(
            (f for f in Counters.__struct_fields__ if f not in ("sent", "received")), 0)

    def sent(self, key: str) -> None:
        with self._cond:
            self._sent[key] = self._sent.get(key, 0) + 1
            self._sent_total += 1
            if self._on_sent is not None:
                self._on_sent(self._sent_total)
            self._cond.notify_all()

    def keep_sent(self, write: Callable[[int], None]) -> None:
        """From now on hand ``write`` the running total of sends, in order (under the lock,
        so two threads never write an older total after a newer one)."""
        with self._cond:
            self._on_sent = write
            write(self._sent_total)

    def received(self, key: str) -> None:
        with self._cond:
            self._received[key] = self._received.get(key, 0) + 1
            self._cond.notify_all()

    def bump(self, name: str) -> None:
        with self._cond:
            self._scalars[name] += 1
            self._cond.notify_all()

    def snapshot(self) -> Counters:
        with self._cond:
            return self._snapshot()

    def _snapshot(self) -> Counters:
        return Counters(sent=dict(self._sent), received=dict(self._received), **self._scalars)

    def wait(self, predicate: Callable[[Counters], bool], timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self._snapshot()), timeout=timeout_s)


class Worker:
    """One thread and one bounded queue for one key: runs user code off zenoh's threads."""

    _STOP: Final = object()

    def __init__(self, name: str, size: int, run: Callable[[Any], None],
                 limit_s: float | None = None) -> None:
        """``limit_s``: the longest one item may take; past it the process is hung (its
        heartbeat stops, see ``heartbeat``)."""
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=size)
        self._run = run
        self._limit_s = limit_s
        self._busy_since: float | None = None
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()
        if limit_s is not None:
            heartbeat.watch(self)

    def overdue(self) -> str | None:
        since = self._busy_since
        if self._limit_s is None or since is None:
            return None
        busy = time.monotonic() - since
        return (f"{self._thread.name} busy with one item for {busy:.0f} s, limit "
                f"{self._limit_s:g} s" if busy > self._limit_s else None)

    def submit(self, item: Any) -> bool:
        """Enqueue without blocking (called on zenoh's thread); False when the queue is full."""
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            return False
        return True

    def _loop(self) -> None:
        while (item := self._queue.get()) is not self._STOP:
            self._busy_since = time.monotonic()
            try:
                self._run(item)
            except Exception:  # keep the key served; ``run`` counts what it can
                log.exception("worker %s: unhandled error", self._thread.name)
            finally:
                self._busy_since = None

    def stop(self) -> None:
        """Discard what is still queued (the subscriber is already undeclared, so nothing
        new arrives), then stop after the item in hand, waiting a bounded time."""
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        with contextlib.suppress(queue.Full):
            self._queue.put_nowait(self._STOP)
        if threading.current_thread() is self._thread:
            return  # closed from inside a handler: the loop ends when it returns
        self._thread.join(timeout=_WORKER_JOIN_S)
        if self._thread.is_alive():
            log.warning("worker %s still busy at close; abandoned", self._thread.name)


class Pending:
    __slots__ = ("deadline", "event", "reply")

    def __init__(self, deadline: float) -> None:
        self.deadline = deadline
        self.event = threading.Event()
        self.reply: msgspec.Struct | None = None


class ReplyDemux:
    """All calls on one reply key: one subscriber, replies matched to calls by request id."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.pending: dict[str, Pending] = {}
        self.expired: OrderedDict[str, None] = OrderedDict()
        self.answered: OrderedDict[str, None] = OrderedDict()

    def register(self, request_id: str, deadline: float) -> Pending:
        with self.lock:
            if request_id in self.pending:
                raise ValueError(f"request {request_id!r} is already waiting for its reply")
            self.expired.pop(request_id, None)
            self.answered.pop(request_id, None)
            slot = self.pending[request_id] = Pending(deadline)
            return slot

    def extend(self, request_id: str, seconds: float) -> None:
        """Move a waiting call's deadline ``seconds`` later (its callee was away)."""
        if seconds > 0:
            with self.lock:
                slot = self.pending.get(request_id)
                if slot is not None:
                    slot.deadline += seconds

    def finish(self, request_id: str) -> msgspec.Struct | None:
        """End a call: its reply (or None), and remember the id for later stragglers."""
        with self.lock:
            slot = self.pending.pop(request_id)
            ended = self.expired if slot.reply is None else self.answered
            ended[request_id] = None
            if len(ended) > _ENDED_IDS:
                ended.popitem(last=False)
            return slot.reply

    def deliver(self, request_id: str, reply: msgspec.Struct) -> Delivery:
        """Hand a reply to its call; says what became of it."""
        with self.lock:
            slot = self.pending.get(request_id)
            if slot is not None and slot.reply is None:
                if time.monotonic() > slot.deadline:
                    return Delivery.LATE
                slot.reply = reply
                slot.event.set()
                return Delivery.DELIVERED
            if slot is not None or request_id in self.answered:
                return Delivery.DUPLICATE
            if request_id in self.expired:
                return Delivery.LATE
            return Delivery.FOREIGN

    def wake_all(self) -> None:
        with self.lock:
            for slot in self.pending.values():
                slot.event.set()
