"""``Node``: the only way an eaog service talks to the others (one zenoh session per process).

Keys come from the protocol's table (``eaog.protocol.keys``); payloads are JSON (``codec``).

- Publishes: any table key given to :meth:`Node.publish`; the request key of each
  :meth:`Node.call` (``…/req``); the reply key of each :meth:`Node.serve` (``…/rep``).
- Subscribes: keys given to :meth:`Node.subscribe`; the request key of each served key; the
  reply key of each called key (one subscriber per reply key, shared by every call).
- Liveliness: declares ``eaog/alive/{service}`` (:meth:`Node.declare_alive`); watches
  ``eaog/alive/*`` while in :meth:`Node.wait_for`.

Request/reply is a pair of pub/sub samples, not a zenoh query, so a recorder on ``eaog/**``
receives every request, retry and reply (DESIGN.md §3).

Threading model. zenoh runs each callback entity on its own thread, but through a bounded
channel: once a few hundred samples wait behind a blocked callback, the *whole link's* receive
path stalls (measured: a blocked callback on one key held back samples on every other key, and
a stalled receiver also stops reading keep-alives). So zenoh callbacks here only decode and
enqueue without blocking; every subscribed or served key has its own worker thread with a
bounded queue, on which user callbacks and handlers run. A slow handler delays only its own
key; when its queue is full, new samples are dropped and counted (``backlog_drops``) — for a
request that is safe because the caller retries the same id. Reply demultiplexing runs on the
zenoh thread (a dict lookup and an ``Event.set``), so :meth:`Node.call` may be used from
inside a handler without deadlock.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable, Iterable
from types import TracebackType
from typing import Any, Final, TypeVar

import msgspec
import zenoh

from eaog.protocol import codec, keys
from eaog.protocol import messages as m
from eaog.services.transport.config import TransportConfig, to_zenoh

log = logging.getLogger(__name__)

M = TypeVar("M", bound=msgspec.Struct)
Q = TypeVar("Q", bound=msgspec.Struct)
R = TypeVar("R", bound=msgspec.Struct)

#: Request ids remembered after their call ended, to tell late replies from foreign ones.
_ENDED_IDS: Final = 4096
#: How long :meth:`Node.close` waits for a worker that is inside a handler.
_WORKER_JOIN_S: Final = 5.0


#: Nodes not closed yet. zenoh's callback threads are non-daemon Python threads, so the
#: interpreter joins them at exit *before* ``atexit`` runs: a forgotten session hangs the
#: process. ``threading._register_atexit`` hooks run before that join (concurrent.futures
#: relies on it), so they close what the program forgot. A safety net only: close nodes.
_OPEN_NODES: weakref.WeakSet[Node] = weakref.WeakSet()


def _close_forgotten_nodes() -> None:
    for node in list(_OPEN_NODES):
        log.warning("%s was not closed; closing it at exit", node.name)
        node.close()


_register_atexit: Callable[[Callable[[], None]], None] | None = getattr(
    threading, "_register_atexit", None)
if _register_atexit is not None:
    _register_atexit(_close_forgotten_nodes)


class DeadlineExceeded(TimeoutError):
    """No reply with the request's id arrived before the call's deadline."""

    def __init__(self, key: str, request_id: str, deadline_s: float, attempts: int) -> None:
        super().__init__(f"{key}: no reply to request {request_id!r} within {deadline_s:g} s "
                         f"({attempts} attempt{'s' if attempts != 1 else ''})")
        self.key = key
        self.request_id = request_id
        self.deadline_s = deadline_s
        self.attempts = attempts


class ServicesMissing(TimeoutError):
    """Some liveliness tokens did not appear in time; ``missing`` names those services."""

    def __init__(self, missing: Iterable[str], timeout_s: float) -> None:
        self.missing = tuple(sorted(missing))
        super().__init__(f"services not alive after {timeout_s:g} s: {', '.join(self.missing)}")


class NodeClosed(RuntimeError):
    """The node was closed; it can no longer publish, subscribe or call."""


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


class _CounterBook:
    """Thread-safe counters that tests and supervisors can also wait on."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._sent: dict[str, int] = {}
        self._received: dict[str, int] = {}
        self._scalars: dict[str, int] = dict.fromkeys(
            ("late_replies", "duplicate_replies", "decode_errors", "handler_errors",
             "handler_calls", "cached_replies", "backlog_drops", "retries"), 0)

    def sent(self, key: str) -> None:
        with self._cond:
            self._sent[key] = self._sent.get(key, 0) + 1
            self._cond.notify_all()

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


class _Worker:
    """One thread and one bounded queue for one key: runs user code off zenoh's threads."""

    _STOP: Final = object()

    def __init__(self, name: str, size: int, run: Callable[[Any], None]) -> None:
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=size)
        self._run = run
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, item: Any) -> bool:
        """Enqueue without blocking (called on zenoh's thread); False when the queue is full."""
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            return False
        return True

    def _loop(self) -> None:
        while (item := self._queue.get()) is not self._STOP:
            try:
                self._run(item)
            except Exception:  # keep the key served; ``run`` counts what it can
                log.exception("worker %s: unhandled error", self._thread.name)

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


class _Pending:
    __slots__ = ("deadline", "event", "reply")

    def __init__(self, deadline: float) -> None:
        self.deadline = deadline
        self.event = threading.Event()
        self.reply: msgspec.Struct | None = None


class _ReplyDemux:
    """All calls on one reply key: one subscriber, replies matched to calls by request id."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.pending: dict[str, _Pending] = {}
        self.expired: OrderedDict[str, None] = OrderedDict()
        self.answered: OrderedDict[str, None] = OrderedDict()

    def register(self, request_id: str, deadline: float) -> _Pending:
        with self.lock:
            if request_id in self.pending:
                raise ValueError(f"request {request_id!r} is already waiting for its reply")
            self.expired.pop(request_id, None)
            self.answered.pop(request_id, None)
            slot = self.pending[request_id] = _Pending(deadline)
            return slot

    def finish(self, request_id: str) -> msgspec.Struct | None:
        """End a call: its reply (or None), and remember the id for later stragglers."""
        with self.lock:
            slot = self.pending.pop(request_id)
            ended = self.expired if slot.reply is None else self.answered
            ended[request_id] = None
            if len(ended) > _ENDED_IDS:
                ended.popitem(last=False)
            return slot.reply

    def deliver(self, request_id: str, reply: msgspec.Struct) -> str:
        """Hand a reply to its call; says what became of it."""
        with self.lock:
            slot = self.pending.get(request_id)
            if slot is not None and slot.reply is None:
                if time.monotonic() > slot.deadline:
                    return "late"
                slot.reply = reply
                slot.event.set()
                return "delivered"
            if slot is not None or request_id in self.answered:
                return "duplicate"
            if request_id in self.expired:
                return "late"
            return "foreign"  # another caller's reply on the shared reply key

    def wake_all(self) -> None:
        with self.lock:
            for slot in self.pending.values():
                slot.event.set()


def _request_id(message: msgspec.Struct) -> str:
    request_id = getattr(message, "request_id", None)
    if not isinstance(request_id, str) or not request_id:
        raise TypeError(f"{type(message).__name__} has no non-empty request_id")
    return request_id


def _carries_id(message_type: type[msgspec.Struct]) -> bool:
    """Whether the type has its own ``request_id`` (``KbSnapshot``, the reply to a KB query,
    has none: its id travels only in the sample's attachment)."""
    return "request_id" in message_type.__struct_fields__


def _sample_request_id(sample: zenoh.Sample) -> str | None:
    attachment = sample.attachment
    return None if attachment is None else attachment.to_bytes().decode("utf-8", "replace")


def _spec(name: str, *patterns: keys.Pattern) -> keys.KeySpec:
    spec = keys.BY_NAME.get(name)
    if spec is None:
        raise KeyError(f"no key named {name!r} in the protocol table")
    if spec.pattern not in patterns:
        raise ValueError(f"key {name!r} is a {spec.pattern} key, expected one of "
                         f"{', '.join(str(p) for p in patterns)}")
    return spec


def _reply_spec(request_name: str) -> keys.KeySpec:
    return _spec(request_name.removesuffix("_req") + "_rep", keys.Pattern.REPLY)


def _check_type(spec: keys.KeySpec, message_type: type[Any]) -> type[msgspec.Struct]:
    if spec.message is None or message_type is not spec.message:
        expected = spec.message.__name__ if spec.message else "no message"
        raise TypeError(f"key {spec.name!r} carries {expected}, not {message_type.__name__}")
    return spec.message


_DATA_PATTERNS: Final = (keys.Pattern.PUBSUB, keys.Pattern.REQUEST, keys.Pattern.REPLY)


class Node:
    """One zenoh session with typed publish/subscribe, idempotent request/reply and
    liveliness. Use as a context manager: closing undeclares everything explicitly, because
    a process that exits with callback subscribers still open hangs (FACTS.md); a node left
    open anyway is closed by an exit hook that runs before the interpreter joins threads."""

    def __init__(self, config: TransportConfig | None = None, *, name: str = "node") -> None:
        self.config = config or TransportConfig()
        self.name = name
        self._counters = _CounterBook()
        self._lock = threading.Lock()
        self._closed = False
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list[zenoh.Subscriber[None]] = []
        self._tokens: list[zenoh.LivelinessToken] = []
        self._workers: list[_Worker] = []
        self._served: set[str] = set()
        self._demuxes: dict[str, _ReplyDemux] = {}
        try:
            self._session = zenoh.open(to_zenoh(self.config))
        except zenoh.ZError as exc:
            raise ConnectionError(f"{name}: cannot open a zenoh session "
                                  f"(connect {list(self.config.connect_endpoints)}): {exc}") \
                from exc
        _OPEN_NODES.add(self)

    # --- lifecycle ------------------------------------------------------------------------

    def __enter__(self) -> Node:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare tokens (peers see us leave first), subscribers (no more callbacks), stop
        the workers, undeclare publishers, close the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        _OPEN_NODES.discard(self)
        entities: list[Any] = [*self._tokens, *self._subscribers]
        for entity in entities:
            self._undeclare(entity)
        for demux in self._demuxes.values():
            demux.wake_all()
        for worker in self._workers:
            worker.stop()
        for publisher in self._publishers.values():
            self._undeclare(publisher)
        session: Any = self._session  # zenoh's stubs leave close() unannotated
        session.close()

    def _undeclare(self, entity: Any) -> None:
        """Undeclare, tolerating an entity already gone with a lost session. (``Any``:
        zenoh's stubs leave ``undeclare`` unannotated.)"""
        try:
            entity.undeclare()
        except zenoh.ZError as exc:
            log.debug("%s: undeclare failed: %s", self.name, exc)

    @property
    def closed(self) -> bool:
        return self._closed

    def counters(self) -> Counters:
        """What this node has sent, received, dropped and retried so far."""
        return self._counters.snapshot()

    def wait_counters(self, predicate: Callable[[Counters], bool], timeout_s: float) -> bool:
        """Block until ``predicate(counters)`` holds (True) or ``timeout_s`` passes (False);
        lets tests and supervisors wait on events instead of sleeping."""
        return self._counters.wait(predicate, timeout_s)

    # --- pub/sub --------------------------------------------------------------------------

    def publish(self, name: str, message: msgspec.Struct, **fields: str) -> None:
        """Put ``message`` on the table key ``name``; its type must be the key's type."""
        spec = _spec(name, *_DATA_PATTERNS)
        _check_type(spec, type(message))
        if spec.pattern is not keys.Pattern.REQUEST:
            self._check_owner(name, fields)
        self._put(spec, keys.key(name, **fields), codec.encode(message))

    def subscribe(self, name: str, message_type: type[M], callback: Callable[[M], None],
                  **fields: str) -> None:
        """Call ``callback`` (on this key's worker thread) with each decoded message. A bad
        payload is counted and logged, never raised into zenoh's thread."""
        spec = _spec(name, *_DATA_PATTERNS)
        wire_type = _check_type(spec, message_type)
        key = keys.key(name, **fields)

        def run(message: M) -> None:
            try:
                callback(message)
            except Exception:
                self._counters.bump("handler_errors")
                log.exception("%s: callback for %s raised", self.name, key)

        self._declare_worker_subscriber(key, wire_type, run)

    # --- request/reply --------------------------------------------------------------------

    def serve(self, req_name: str, handler: Callable[[Q], msgspec.Struct],
              **fields: str) -> None:
        """Answer requests on ``req_name`` with ``handler``'s reply on the matching reply key.

        Idempotent per request id: a repeated id gets the cached reply again and the handler
        is not called twice (the last ``reply_cache_size`` ids). Requests are handled one at a
        time in arrival order, so a retry that arrives while the first copy is being handled
        finds the cached reply when its turn comes.
        """
        spec = _spec(req_name, keys.Pattern.REQUEST)
        rep_spec = _reply_spec(req_name)
        if spec.message is None or rep_spec.message is None:
            raise TypeError(f"key {req_name!r} has no message type")
        self._check_owner(req_name, fields)
        req_key = keys.key(req_name, **fields)
        rep_key = keys.key(rep_spec.name, **fields)
        reply_type = rep_spec.message
        carries_id = _carries_id(reply_type)
        with self._lock:
            if req_key in self._served:
                raise ValueError(f"{req_key} is already served by this node")
            self._served.add(req_key)
        cache: OrderedDict[str, bytes] = OrderedDict()
        cache_size = self.config.reply_cache_size

        def run(request: Q) -> None:
            request_id = _request_id(request)
            tag = request_id.encode()
            payload = cache.get(request_id)
            if payload is not None:
                self._counters.bump("cached_replies")
                self._put(rep_spec, rep_key, payload, tag)
                return
            self._counters.bump("handler_calls")
            try:
                reply = handler(request)
            except Exception:
                self._counters.bump("handler_errors")
                log.exception("%s: handler for %s raised on %r", self.name, req_key, request_id)
                return
            if (carries_id and isinstance(reply, reply_type)
                    and not getattr(reply, "request_id", "")):
                # A reply type that is also published on its own (KbSnapshot) is stamped
                # here, so handlers need not know which request they answer.
                reply = msgspec.structs.replace(reply, request_id=request_id)
            if not isinstance(reply, reply_type) or (
                    carries_id and getattr(reply, "request_id", None) != request_id):
                self._counters.bump("handler_errors")
                log.error("%s: handler for %s must return %s with request_id %r, got %r",
                          self.name, req_key, reply_type.__name__, request_id, reply)
                return
            payload = cache[request_id] = codec.encode(reply)
            if len(cache) > cache_size:
                cache.popitem(last=False)
            self._put(rep_spec, rep_key, payload, tag)

        self._declare_worker_subscriber(req_key, spec.message, run)

    def call(self, req_name: str, request: msgspec.Struct, reply_type: type[R],
             deadline_s: float, retries: int = 2, **fields: str) -> R:
        """Publish ``request`` and return the reply carrying its request id.

        The deadline is split into ``retries + 1`` equal attempts; an attempt without a reply
        re-publishes the *same* request (same id), which an idempotent server answers from
        its cache. Raises :class:`DeadlineExceeded` at the deadline; a reply that arrives
        after it is dropped and counted, never handed to a later call.
        """
        spec = _spec(req_name, keys.Pattern.REQUEST)
        rep_spec = _reply_spec(req_name)
        _check_type(spec, type(request))
        _check_type(rep_spec, reply_type)
        if deadline_s <= 0 or retries < 0:
            raise ValueError(f"need deadline_s > 0 and retries >= 0, got {deadline_s}, {retries}")
        request_id = _request_id(request)
        req_key = keys.key(req_name, **fields)
        demux = self._reply_demux(rep_spec, keys.key(rep_spec.name, **fields))
        payload = codec.encode(request)
        attempts = retries + 1
        start = time.monotonic()
        slot = demux.register(request_id, start + deadline_s)
        try:
            for attempt in range(attempts):
                if attempt:
                    self._counters.bump("retries")
                self._put(spec, req_key, payload, request_id.encode())
                attempt_end = start + deadline_s * (attempt + 1) / attempts
                if slot.event.wait(max(0.0, attempt_end - time.monotonic())) or self._closed:
                    break
        finally:
            reply = demux.finish(request_id)
        if reply is None:
            if self._closed:
                raise NodeClosed(f"{self.name}: closed while calling {req_key}")
            raise DeadlineExceeded(req_key, request_id, deadline_s, attempts)
        assert isinstance(reply, reply_type)
        return reply

    def ask(self, req_name: str, request: msgspec.Struct, reply_type: type[R],
            **fields: str) -> R:
        """:meth:`call` with the deadline and retries the config gives this kind of request
        (``TransportConfig.deadlines``): how services call each other."""
        policy = self.config.deadlines.policy(req_name)
        return self.call(req_name, request, reply_type, policy.deadline_s, policy.retries,
                         **fields)

    # --- liveliness -----------------------------------------------------------------------

    def declare_alive(self, service: str, *, detail: str = "") -> None:
        """Serve ``eaog/stats/{service}`` (this process's message counts and pid, the basis
        of ``sent == recorded``), then declare the token ``eaog/alive/{service}``. Call it
        last, after ``serve`` and ``subscribe``: declarations travel in order, so whoever
        sees the token can already reach the service's subscribers."""

        def stats(request: m.StatsRequest) -> m.NodeStats:
            counters = self.counters()
            return m.NodeStats(request_id=request.request_id, service=service,
                               pid=os.getpid(), sent=sum(counters.sent.values()) + 1,
                               received=sum(counters.received.values()), detail=detail)

        self.serve("stats_req", stats, service=service)
        key = keys.key("alive", service=service)
        with self._lock:
            self._check_open()
            self._tokens.append(self._session.liveliness().declare_token(key))

    def wait_for(self, services: Iterable[str], timeout_s: float,
                 stop: threading.Event | None = None) -> bool:
        """Return True once every named service's token is present; raise
        :class:`ServicesMissing` naming the absent ones after ``timeout_s``; return False
        early if ``stop`` is set (a process asked to stop while it waits for its peers).
        Event-driven (history + changes)."""
        wanted = {keys.key("alive", service=s): s for s in services}
        present: set[str] = set()
        cond = threading.Condition()

        def on_token(sample: zenoh.Sample) -> None:
            service = wanted.get(str(sample.key_expr))
            if service is None:
                return
            with cond:
                if sample.kind == zenoh.SampleKind.PUT:
                    present.add(service)
                else:
                    present.discard(service)
                cond.notify_all()

        self._check_open()
        subscriber = self._session.liveliness().declare_subscriber(
            keys.BY_NAME["alive"].wildcard(), on_token, history=True)
        end = time.monotonic() + timeout_s
        everyone = set(wanted.values())
        try:
            with cond:
                while not present >= everyone:
                    left = end - time.monotonic()
                    if left <= 0 or (stop is not None and stop.is_set()):
                        break
                    # Wake now and then to notice ``stop`` (set from a signal handler).
                    cond.wait(min(left, 0.2) if stop is not None else left)
                missing = everyone - present
        finally:
            self._undeclare(subscriber)
        if not missing:
            return True
        if stop is not None and stop.is_set():
            return False
        raise ServicesMissing(missing, timeout_s)

    # --- internals ------------------------------------------------------------------------

    def _check_owner(self, name: str, fields: dict[str, str]) -> None:
        """A stack service serves and publishes only the keys the protocol table gives it
        (other nodes, e.g. tools and tests, are not held to the table)."""
        if keys.is_service_name(self.name):
            owner = keys.owner(name, **fields)
            if owner != self.name:
                raise ValueError(f"{self.name} may not serve or publish {name!r}: the "
                                 f"protocol table gives it to {owner}")

    def _check_open(self) -> None:
        if self._closed:
            raise NodeClosed(f"{self.name} is closed")

    def _publisher(self, spec: keys.KeySpec, key: str) -> zenoh.Publisher:
        """One publisher per key. RELIABLE always (Python's default is BEST_EFFORT). BLOCK
        for requests, replies and state, so a full queue back-pressures the sender instead of
        silently losing a sample the recorder must count; DROP only for periodic streams
        named in ``drop_when_congested``. Default priority for all: declarations travel at it
        too, and a higher priority could overtake the declaration of the reply subscriber."""
        with self._lock:
            self._check_open()
            publisher = self._publishers.get(key)
            if publisher is None:
                drop = spec.name in self.config.drop_when_congested
                publisher = self._session.declare_publisher(
                    key,
                    reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=(zenoh.CongestionControl.DROP if drop
                                        else zenoh.CongestionControl.BLOCK),
                )
                self._publishers[key] = publisher
            return publisher

    def _put(self, spec: keys.KeySpec, key: str, payload: bytes,
             request_id: bytes | None = None) -> None:
        """Publish and count. Requests and replies also carry their request id as the
        sample's attachment, so replies whose type lacks the field can still be matched."""
        try:
            self._publisher(spec, key).put(payload, attachment=request_id)
        except zenoh.ZError as exc:
            if self._closed:
                raise NodeClosed(f"{self.name}: closed while publishing on {key}") from exc
            raise
        self._counters.sent(key)

    def _declare_worker_subscriber(self, key: str, wire_type: type[msgspec.Struct],
                                   run: Callable[[Any], None]) -> None:
        worker = _Worker(f"{self.name}:{key}", self.config.queue_size, run)

        def on_sample(sample: zenoh.Sample) -> None:
            self._counters.received(key)
            try:
                message = codec.decode(sample.payload.to_bytes(), wire_type)
            except msgspec.DecodeError as exc:
                self._counters.bump("decode_errors")
                log.warning("%s: dropped undecodable sample on %s: %s", self.name, key, exc)
                return
            if not worker.submit(message):
                self._counters.bump("backlog_drops")
                log.warning("%s: queue of %s full; sample dropped", self.name, key)

        with self._lock:
            self._check_open()
            self._workers.append(worker)
            self._subscribers.append(self._session.declare_subscriber(key, on_sample))

    def _reply_demux(self, rep_spec: keys.KeySpec, rep_key: str) -> _ReplyDemux:
        """The demultiplexer of ``rep_key``, subscribing on first use (before the first
        request is published, so the router knows of the subscriber when the reply comes)."""
        with self._lock:
            self._check_open()
            demux = self._demuxes.get(rep_key)
            if demux is not None:
                return demux
            demux = self._demuxes[rep_key] = _ReplyDemux()
            assert rep_spec.message is not None
            reply_type = rep_spec.message
            carries_id = _carries_id(reply_type)

            def on_reply(sample: zenoh.Sample) -> None:
                self._counters.received(rep_key)
                try:
                    reply = codec.decode(sample.payload.to_bytes(), reply_type)
                except msgspec.DecodeError as exc:
                    self._counters.bump("decode_errors")
                    log.warning("%s: dropped undecodable reply on %s: %s", self.name, rep_key,
                                exc)
                    return
                request_id = (getattr(reply, "request_id", None) if carries_id
                              else _sample_request_id(sample))
                if not request_id:
                    self._counters.bump("decode_errors")
                    log.warning("%s: dropped reply without request id on %s", self.name,
                                rep_key)
                    return
                fate = demux.deliver(request_id, reply)
                if fate == "late":
                    self._counters.bump("late_replies")
                    log.info("%s: dropped late reply %r on %s", self.name, request_id, rep_key)
                elif fate == "duplicate":
                    self._counters.bump("duplicate_replies")

            self._subscribers.append(self._session.declare_subscriber(rep_key, on_reply))
            return demux
