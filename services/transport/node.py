"""``Node``: the only way an eaog service talks to the others, over zenoh or in one process.

Keys come from the protocol's table (``eaog.protocol.keys``), passed as typed entries, never
as names; payloads are JSON (``codec``). The network underneath is a bus
(``transport.bus``): a zenoh session, or an in-process network for ``inproc/NAME`` endpoints.
Everything here runs the same on both.

- Publishes: topics given to :meth:`Node.publish`; the request channel of each
  :meth:`Node.call` (``…/req``); the reply channel of each :meth:`Node.serve` (``…/rep``).
- Subscribes: channels given to :meth:`Node.subscribe`; the request channel of each served
  Rpc; the reply channel of each called Rpc (one subscriber per reply key, shared by every
  call); any key expression given to :meth:`Node.subscribe_raw` (the recorder's ``eaog/**``).
- Liveliness: declares ``eaog/alive/{service}`` (:meth:`Node.declare_alive`); watches
  ``eaog/alive/*`` while in :meth:`Node.wait_for`.

Request/reply is a pair of pub/sub samples, not a zenoh query, so a recorder on ``eaog/**``
receives every request, retry and reply.

Threading model. zenoh runs each callback entity on its own thread, but through a bounded
channel: once a few hundred samples wait behind a blocked callback, the *whole link's* receive
path stalls (measured: a blocked callback on one key held back samples on every other key, and
a stalled receiver also stops reading keep-alives). So bus callbacks here only decode and
enqueue without blocking; every subscribed or served key has its own worker thread with a
bounded queue, on which user callbacks and handlers run. A slow handler delays only its own
key; when its queue is full, new samples are dropped and counted (``backlog_drops``) — for a
request that is safe because the caller retries the same id. Reply demultiplexing runs on the
bus thread (a dict lookup and an ``Event.set``), so :meth:`Node.call` may be used from
inside a handler without deadlock.

``Node`` holds the API and the state; beside it are what it raises (``errors``), the
bus-thread callbacks (``intake``), the answering of requests (``serving``), the waits on
peers' tokens (``liveliness``) and the counters, workers and reply demultiplexer
(``plumbing``).
"""

from __future__ import annotations

import logging
import os
import threading
import time
import weakref
from collections.abc import Callable, Iterable
from types import TracebackType
from typing import Any, TypeVar

import msgspec

from eaog.protocol import codec, keys
from eaog.protocol import messages as m
from eaog.protocol.keys import CallPolicy, Channel, Rpc, Topic
from eaog.services.persist import Tally
from eaog.services.transport.bus import Bus, BusClosed, Declared, Sample, open_bus
from eaog.services.transport.config import TransportConfig
from eaog.services.transport.errors import (
    CalleeGone,
    DeadlineExceeded,
    NodeClosed,
    RequestRejected,
    ServicesMissing,
)
from eaog.services.transport.intake import Intake
from eaog.services.transport.liveliness import Callees, wait_tokens
from eaog.services.transport.plumbing import CounterBook, Counters, QuietLog, ReplyDemux, Worker
from eaog.services.transport.serving import Lanes, ReplyCache, Responder

#: What callers of a node catch is exported here too, where it was defined before ``errors``.
__all__ = ["CalleeGone", "DeadlineExceeded", "Node", "NodeClosed", "RequestRejected",
           "ServicesMissing"]

log = logging.getLogger(__name__)

M = TypeVar("M", bound=msgspec.Struct)
Q = TypeVar("Q", bound=msgspec.Struct)
R = TypeVar("R", bound=msgspec.Struct)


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


def _request_id(message: msgspec.Struct) -> str:
    request_id = getattr(message, "request_id", None)
    if not isinstance(request_id, str) or not request_id:
        raise TypeError(f"{type(message).__name__} has no non-empty request_id")
    return request_id


#: The counts a node reports in its NodeStats besides sent and received: the fields the two
#: structs share, named once.
_HEALTH = tuple(f for f in m.NodeStats.__struct_fields__
                if f in Counters.__struct_fields__ and f not in ("sent", "received"))


def _check_type(channel: Channel[Any], message: msgspec.Struct) -> None:
    """mypy checks this already; kept for callers outside type checking."""
    if type(message) is not channel.message:
        raise TypeError(f"{channel.template} carries {channel.message.__name__}, "
                        f"not {type(message).__name__}")


class Node:
    """One session with typed publish/subscribe, idempotent request/reply and liveliness.
    Use as a context manager: closing undeclares everything explicitly, because a process
    that exits with zenoh callback subscribers still open hangs; a node left open anyway is
    closed by an exit hook that runs before the interpreter joins threads."""

    def __init__(self, config: TransportConfig | None = None, *, name: str = "node") -> None:
        self.config = config or TransportConfig()
        self.name = name
        self._counters = CounterBook()
        self._quiet = QuietLog(log)
        self._intake = Intake(name, self._counters, self._quiet,
                              self.config.max_payload_bytes)
        self._lock = threading.Lock()
        self._closed = False
        self._declared: list[Declared] = []
        self._tokens: list[Declared] = []
        self._workers: list[Worker] = []
        self._served: set[str] = set()
        self._demuxes: dict[str, ReplyDemux] = {}
        self._callees = Callees()
        self._tallies: list[Tally] = []
        self._sent_before = 0
        self._bus: Bus = open_bus(self.config, name)
        _OPEN_NODES.add(self)

    # --- lifecycle ------------------------------------------------------------------------

    def __enter__(self) -> Node:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare tokens (peers see us leave first), subscribers (no more callbacks), stop
        the workers, close the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        _OPEN_NODES.discard(self)
        for entity in [*self._tokens, *self._declared]:
            entity.undeclare()
        for demux in self._demuxes.values():
            demux.wake_all()
        for worker in self._workers:
            worker.stop()
        self._bus.close()
        for tally in self._tallies:
            tally.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def counters(self) -> Counters:
        """What this node has sent, received, dropped and retried so far."""
        return self._counters.snapshot()

    def sent_total(self) -> int:
        """What this node sent, and, for a service with a state folder, what the earlier
        processes of the service sent (see :meth:`declare_alive`)."""
        return self._sent_before + sum(self.counters().sent.values())

    def health(self) -> dict[str, Any]:
        """The counts of :class:`~eaog.protocol.messages.NodeStats` that say what went
        wrong (decode errors, rejected and unanswerable requests, drops, handler errors)."""
        counters = self.counters()
        return {name: getattr(counters, name) for name in _HEALTH}

    def wait_counters(self, predicate: Callable[[Counters], bool], timeout_s: float) -> bool:
        """Block until ``predicate(counters)`` holds (True) or ``timeout_s`` passes (False);
        lets tests and supervisors wait on events instead of sleeping."""
        return self._counters.wait(predicate, timeout_s)

    # --- pub/sub --------------------------------------------------------------------------

    def publish(self, topic: Topic[M], message: M, **fields: str) -> None:
        """Put ``message`` on ``topic``."""
        if not isinstance(topic, Topic):
            raise TypeError(f"{topic!r} is not a topic: requests go through call()")
        _check_type(topic, message)
        key = topic.key(**fields)
        self._check_owner(topic, fields)
        self._put(topic, key, codec.encode(message))

    def subscribe(self, channel: Channel[M], callback: Callable[[M], None],
                  **fields: str) -> None:
        """Call ``callback`` (on this key's worker thread) with each decoded message of
        ``channel`` (a topic, or either half of an Rpc: the run's client watches requests and
        replies go by). A bad payload is counted and logged, never raised into the bus."""
        key = channel.key(**fields)

        def run(message: M) -> None:
            try:
                callback(message)
            except Exception:
                self._counters.bump("handler_errors")
                log.exception("%s: callback for %s raised", self.name, key)

        replies = any(channel is rpc.replies for rpc in keys.RPCS)
        self._declare_worker_subscriber(key, channel.message, run, replies=replies)

    def subscribe_raw(self, key_expr: str, callback: Callable[[Sample], None],
                      max_bytes: int | None = None, *, recover: bool = False) -> None:
        """Call ``callback`` *on the bus thread* with every sample under ``key_expr``, bytes
        as they travelled (the recorder); over ``max_bytes``, an empty payload and its size
        in ``Sample.oversize``. It must not block: it holds up the link. ``recover``: also
        what the publishers still hold that this subscription missed (see
        ``ZenohBus``), some samples then twice."""
        def on_sample(sample: Sample) -> None:
            self._counters.received(sample.key)
            callback(sample)

        self._declare(lambda: self._bus.subscribe(key_expr, on_sample, max_bytes,
                                                  recover=recover))

    def publish_raw(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        """Put bytes as they are on any key (a replay republishing a recording; a fuzzer),
        with ``attachment`` as the sample's (callers put the request id there). A stack
        service may not: it publishes typed messages on the keys the table gives it."""
        if keys.is_service_name(self.name):
            raise ValueError(f"{self.name} is a stack service: it publishes typed messages")
        channel = keys.channel_of(key)
        self._put_raw(key, payload, droppable=channel is not None and channel.droppable,
                      attachment=attachment,
                      history=keys.HISTORY if channel is None else channel.history)

    def wait_subscribers(self, wanted: list[str], timeout_s: float) -> list[str]:
        """Wait (bounded) until every key has a subscriber; the keys still without one."""
        self._check_open()
        return self._bus.wait_matching(list(wanted), timeout_s)

    # --- request/reply --------------------------------------------------------------------

    def serve(self, rpc: Rpc[Q, R], handler: Callable[[Q], R], *,
              lanes: Callable[[Q], str] | None = None, **fields: str) -> None:
        """Answer requests of ``rpc`` with ``handler``'s reply on the reply channel.

        Idempotent per request id: a repeated id gets the cached reply again and the handler
        is not called twice (the last ``reply_cache_size`` ids). Requests are handled one at a
        time in arrival order, so a retry that arrives while the first copy is being handled
        finds the cached reply when its turn comes. ``lanes`` names each request's lane
        instead (the same for every copy of an id): one at a time within a lane, lanes at
        the same time (the TMP Interface: a lane per robot).
        """
        req_key = rpc.requests.key(**fields)
        rep_key = rpc.replies.key(**fields)
        self._check_owner(rpc.requests, fields)
        with self._lock:
            if req_key in self._served:
                raise ValueError(f"{req_key} is already served by this node")
            self._served.add(req_key)
        # Past twice the call's deadline no caller re-sends an id: its reply may go.
        cache_age_s = 2.0 * self.config.policy(rpc).deadline_s
        cache = ReplyCache(self.config.reply_cache_size, self.config.reply_cache_bytes,
                           cache_age_s)

        def send(payload: bytes, request_id: bytes) -> None:
            self._put(rpc.replies, rep_key, payload, request_id)

        responder = Responder(self.name, rpc, req_key, handler, cache, self._counters,
                              self._quiet, send)
        # A handler past twice the deadline answers no caller any more: stuck (its process
        # stops beating, and a supervisor restarts it).
        answer: Callable[[Q], None] = responder.answer
        if lanes is not None:
            answer = Lanes(f"{self.name}:{req_key}", lanes,
                           lambda lane: self._worker(f"{req_key}[{lane}]", responder.answer,
                                                     cache_age_s),
                           self._counters).submit
        self._declare_worker_subscriber(req_key, rpc.request, answer,
                                        on_invalid=responder.reject,
                                        limit_s=None if lanes is not None else cache_age_s)

    def call(self, rpc: Rpc[Q, R], request: Q, *, policy: CallPolicy | None = None,
             **fields: str) -> R:
        """Publish ``request`` and return the reply carrying its request id.

        ``policy`` (default: the config's for ``rpc``, else the table's) gives the deadline,
        split into ``retries + 1`` equal attempts; an attempt without a reply re-publishes
        the *same* request (same id), which an idempotent server answers from its cache.
        Raises :class:`DeadlineExceeded` at the deadline; a reply that arrives after it is
        dropped and counted, never handed to a later call.

        A callee that restarts meanwhile (its liveliness token gone, then back) is asked
        again at once, not when the attempt ends: the new process never heard the request
        (an attempt of a long call lasts minutes).
        """
        _check_type(rpc.requests, request)
        policy = policy or self.config.policy(rpc)
        request_id = _request_id(request)
        req_key = rpc.requests.key(**fields)
        demux = self._reply_demux(rpc.replies, rpc.replies.key(**fields))
        payload = codec.encode(request)
        attempts = policy.retries + 1
        callee = rpc.owner_of(**fields)
        self._callees.watch(self.watch_alive)

        def resend() -> None:
            """The callee restarted: the new process never heard the request."""
            self._counters.bump("restart_resends")
            log.info("%s: %s restarted; asking it again for %r", self.name, callee,
                     request_id)
            self._put(rpc.requests, req_key, payload, request_id.encode())

        start = time.monotonic()
        slot = demux.register(request_id, start + policy.deadline_s)
        gone = False
        paused = 0.0  # how long the callee was away: not counted against the deadline
        try:
            for attempt in range(attempts):
                if attempt:
                    self._counters.bump("retries")
                self._put(rpc.requests, req_key, payload, request_id.encode())
                attempt_end = start + paused + policy.deadline_s * (attempt + 1) / attempts
                waited, away = self._callees.await_reply(
                    slot.event, attempt_end, callee, policy.gone_s, lambda: self._closed,
                    resend)
                paused += away
                demux.extend(request_id, away)
                if waited is not None:
                    gone = not waited
                    break
        finally:
            reply = demux.finish(request_id)
        if reply is None:
            if self._closed:
                raise NodeClosed(f"{self.name}: closed while calling {req_key}")
            if gone:
                raise CalleeGone(req_key, request_id, callee, policy.gone_s, attempt + 1)
            raise DeadlineExceeded(req_key, request_id, policy.deadline_s, attempts)
        if isinstance(reply, m.Rejected):
            raise RequestRejected(req_key, request_id, reply.detail, reply.reason)
        assert isinstance(reply, rpc.reply)
        return reply

    # --- liveliness -----------------------------------------------------------------------

    def declare_alive(self, service: str, *, detail: str = "",
                      parameters: dict[str, int] | None = None,
                      stats: Callable[[m.StatsRequest], m.NodeStats] | None = None,
                      settle: Callable[[], None] | None = None) -> None:
        """Serve ``eaog/stats/{service}`` (this process's message counts and pid, the basis
        of ``sent == recorded``, with the ``parameters`` it runs with; ``stats`` replaces that
        answer; ``settle`` runs before the count, for a service whose work trails what it
        reacts to, so that what it sends for the mission's last messages is counted), then
        declare the token
        ``eaog/alive/{service}``. Call it last, after ``serve`` and ``subscribe``:
        declarations travel in order, so whoever sees the token can already reach the
        service's subscribers."""

        if self.config.state_dir is not None:
            self._sent_before = self.keep_sent(os.path.join(self.config.state_dir,
                                                            f"sent.{service}"))

        def own_stats(request: m.StatsRequest) -> m.NodeStats:
            if settle is not None:
                settle()
            counters = self.counters()
            by_key = dict(counters.sent)
            reply = keys.STATS.replies.key(service=service)
            by_key[reply] = by_key.get(reply, 0) + 1  # this reply
            return m.NodeStats(request_id=request.request_id, service=service,
                               pid=os.getpid(), sent=self.sent_total() + 1,
                               received=sum(counters.received.values()), detail=detail,
                               parameters=dict(parameters or {}), **self.health(),
                               sent_by_key=by_key)

        self.serve(keys.STATS, stats or own_stats, service=service)
        key = keys.ALIVE.key(service=service)
        with self._lock:
            self._check_open()
            self._tokens.append(self._bus.declare_token(key))

    def keep_sent(self, path: str | os.PathLike[str]) -> int:
        """Keep this node's count of sends in the tally file ``path``, on top of what it
        holds already, and return that (what earlier processes of the same name sent). A
        service with a state folder keeps ``sent.SERVICE`` there, so its stats count
        across its restarts. The file is rewritten on every send (one ``pwrite``), never
        behind by more than the send under way when a kill comes."""
        tally = Tally(path)
        before = tally.before
        self._tallies.append(tally)
        self._counters.keep_sent(lambda total: tally.write(before + total))
        return before

    def watch_alive(self, on_change: Callable[[str, bool], None]) -> None:
        """Call ``on_change(service, present)`` (on the bus thread: it must not block) for
        every service token present now, then at each appearance and disappearance, until
        the node closes."""
        def on_token(key: str, alive: bool) -> None:
            on_change(key.rsplit("/", 1)[-1], alive)

        self._declare(lambda: self._bus.watch_tokens(keys.ALIVE.wildcard(), on_token))

    def wait_for(self, services: Iterable[str], timeout_s: float,
                 stop: threading.Event | None = None) -> bool:
        """Return True once every named service's token is present; raise
        :class:`ServicesMissing` naming the absent ones after ``timeout_s``; return False
        early if ``stop`` is set (a process asked to stop while it waits for its peers).
        Event-driven (history + changes)."""
        wanted = {keys.ALIVE.key(service=s): s for s in services}
        self._check_open()
        missing = wait_tokens(self._bus, wanted, timeout_s, stop)
        if not missing:
            return True
        if stop is not None and stop.is_set():
            return False
        raise ServicesMissing(missing, timeout_s)

    # --- internals ------------------------------------------------------------------------

    def _check_owner(self, channel: Channel[Any], fields: dict[str, str]) -> None:
        """A stack service serves and publishes only the keys the protocol table gives it
        (other nodes, e.g. tools and tests, are not held to the table)."""
        if keys.is_service_name(self.name):
            owner = channel.owner_of(**fields)
            if owner != self.name:
                raise ValueError(f"{self.name} may not serve or publish {channel.template}: "
                                 f"the protocol table gives it to {owner}")

    def _check_open(self) -> None:
        if self._closed:
            raise NodeClosed(f"{self.name} is closed")

    def _put(self, channel: Channel[Any], key: str, payload: bytes,
             request_id: bytes | None = None) -> None:
        """Publish and count. Requests and replies also carry their request id as the
        sample's attachment, so replies whose type lacks the field can still be matched."""
        self._put_raw(key, payload, droppable=channel.droppable, attachment=request_id,
                      history=channel.history)

    def _put_raw(self, key: str, payload: bytes, *, droppable: bool,
                 attachment: bytes | None = None, history: int = keys.HISTORY) -> None:
        self._check_open()
        try:
            self._bus.put(key, payload, attachment, droppable=droppable, history=history)
        except BusClosed as exc:
            if self._closed:
                raise NodeClosed(f"{self.name}: closed while publishing on {key}") from exc
            raise
        self._counters.sent(key)

    def _declare(self, declare: Callable[[], Declared]) -> None:
        with self._lock:
            self._check_open()
            self._declared.append(declare())

    def _declare_worker_subscriber(self, key: str, wire_type: type[msgspec.Struct],
                                   run: Callable[[Any], None],
                                   on_invalid: Callable[[Sample, str], None] | None = None,
                                   limit_s: float | None = None, replies: bool = False
                                   ) -> None:
        """``replies``: the key carries an Rpc's replies, where a server's ``Rejected`` (it
        could not read the request) is a reply like any other: passed by, not an error."""
        worker = self._worker(key, run, limit_s)
        on_sample = self._intake.to_worker(key, wire_type, worker, on_invalid, replies)
        with self._lock:
            self._check_open()
            self._declared.append(self._bus.subscribe(key, on_sample,
                                                      self.config.max_payload_bytes))

    def _worker(self, name: str, run: Callable[[Any], None], limit_s: float | None) -> Worker:
        """A worker this node stops when it closes."""
        worker = Worker(f"{self.name}:{name}", self.config.queue_size, run, limit_s)
        with self._lock:
            self._check_open()
            self._workers.append(worker)
        return worker

    def _reply_demux(self, replies: Channel[Any], rep_key: str) -> ReplyDemux:
        """The demultiplexer of ``rep_key``, subscribing on first use (before the first
        request is published, so the router knows of the subscriber when the reply comes)."""
        with self._lock:
            self._check_open()
            demux = self._demuxes.get(rep_key)
            if demux is not None:
                return demux
            demux = self._demuxes[rep_key] = ReplyDemux()
            on_reply = self._intake.to_demux(rep_key, replies.message, demux)
            self._declared.append(self._bus.subscribe(rep_key, on_reply,
                                                      self.config.max_payload_bytes))
            return demux
