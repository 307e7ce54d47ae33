"""The server side of an Rpc (:meth:`~eaog.services.transport.node.Node.serve`): which
requests get an answer, the answer to each, and the replies kept for a retried id.

Apart from ``node`` because answering is a unit of its own with one rule throughout: every
request with a readable id gets exactly one reply per id (its handler's, again from the
cache for a retry, or a ``Rejected`` saying why not), and the handler runs once.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Generic, TypeVar

import msgspec

from eaog.protocol import codec
from eaog.protocol import messages as m
from eaog.protocol.keys import Rpc
from eaog.services.transport.bus import Sample
from eaog.services.transport.errors import NodeClosed
from eaog.services.transport.intake import carries_id
from eaog.services.transport.plumbing import CounterBook, QuietLog, Worker

log = logging.getLogger(__name__)

Q = TypeVar("Q", bound=msgspec.Struct)
R = TypeVar("R", bound=msgspec.Struct)

#: A request id a server answers to: what a caller makes (``{prefix}-{hex}/{what}{n}``)
#: fits easily; anything longer or with control characters is not worth an answer.
MAX_REQUEST_ID = 256


def readable_id(raw: bytes | None) -> str | None:
    """The request id in ``raw`` (an attachment, or a request's field as bytes) if a server
    answers to it, else None."""
    if raw is None or not 0 < len(raw) <= MAX_REQUEST_ID:
        return None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        return None
    return text if text.isprintable() else None


class ReplyCache:
    """The replies a server sent, by request id, so a repeated id is answered again without
    its handler: bounded in count, in bytes (camera frames are ~1 MB each) and in age."""

    def __init__(self, size: int, max_bytes: int, max_age_s: float) -> None:
        self._replies: OrderedDict[str, tuple[bytes, float]] = OrderedDict()
        self._size, self._max_bytes, self._max_age_s = size, max_bytes, max_age_s
        self._bytes = 0
        self._lock = threading.Lock()  # a key served in lanes answers on several threads

    def get(self, request_id: str) -> bytes | None:
        with self._lock:
            cached = self._replies.get(request_id)
        return None if cached is None else cached[0]

    def put(self, request_id: str, payload: bytes) -> None:
        with self._lock:
            self._put(request_id, payload)

    def _put(self, request_id: str, payload: bytes) -> None:
        now = time.monotonic()
        self._replies[request_id] = (payload, now)
        self._bytes += len(payload)
        replies = self._replies
        while len(replies) > self._size or (
                self._bytes > self._max_bytes and len(replies) > 1) or (
                len(replies) > 1 and now - next(iter(replies.values()))[1] > self._max_age_s):
            self._bytes -= len(replies.popitem(last=False)[1][0])


class Responder(Generic[Q, R]):
    """Answers the requests on one served key: :meth:`answer` on the key's worker thread,
    :meth:`reject` on the bus thread for a request that did not decode. ``send`` puts a
    reply's payload, tagged with its request id, on the reply key."""

    def __init__(self, name: str, rpc: Rpc[Q, R], req_key: str, handler: Callable[[Q], R],
                 cache: ReplyCache, counters: CounterBook, quiet: QuietLog,
                 send: Callable[[bytes, bytes], None]) -> None:
        self._name, self._req_key, self._handler = name, req_key, handler
        self._reply_type = rpc.reply
        self._carries_id = carries_id(rpc.reply)
        self._cache, self._counters, self._quiet, self._send = cache, counters, quiet, send

    def reject(self, sample: Sample, why: str) -> None:
        """Answer an unreadable request whose id can be read (the sample's attachment)."""
        request_id = readable_id(sample.attachment)
        if request_id is None:
            self._counters.bump("unanswerable_requests")
            return
        self._counters.bump("rejected_requests")
        self._send(codec.encode(m.Rejected(request_id, f"{self._req_key}: {why}")),
                   request_id.encode())

    def answer(self, request: Q) -> None:
        """Reply to ``request``: from the cache for an id answered already, else with what
        the handler returns (a ``Rejected`` if it raises; nothing if it returns a wrong
        reply, which is counted and logged)."""
        req_key, reply_type, carries = self._req_key, self._reply_type, self._carries_id
        request_id = getattr(request, "request_id", "")
        if readable_id(request_id.encode() if isinstance(request_id, str) else None) \
                is None:
            self._counters.bump("unanswerable_requests")
            self._quiet.warning(req_key, f"{self._name}: dropped a request on {req_key} "
                                "without a usable request id")
            return
        tag = request_id.encode()
        cached = self._cache.get(request_id)
        if cached is not None:
            self._counters.bump("cached_replies")
            self._send(cached, tag)
            return
        self._counters.bump("handler_calls")
        try:
            reply = self._handler(request)
        except Exception as error:
            # Answered, not dropped: a caller left without a reply re-sends until its
            # deadline, and the handler raises again each time (a mission stood still
            # for minutes on a pose the planners refused). Not cached: a retry runs it.
            self._counters.bump("handler_errors")
            log.exception("%s: handler for %s raised on %r", self._name, req_key, request_id)
            with contextlib.suppress(NodeClosed):  # closed meanwhile: no one to tell
                self._send(codec.encode(m.Rejected(
                    request_id, f"{req_key}: the handler failed: {type(error).__name__}: "
                    f"{error}"[:2000], m.FailureReason.INTERNAL_ERROR)), tag)
            return
        if (carries and isinstance(reply, reply_type)
                and not getattr(reply, "request_id", "")):
            # A reply type that is also published on its own (KbSnapshot) is stamped
            # here, so handlers need not know which request they answer.
            reply = msgspec.structs.replace(reply, request_id=request_id)
        if not isinstance(reply, reply_type) or (
                carries and getattr(reply, "request_id", None) != request_id):
            self._counters.bump("handler_errors")
            log.error("%s: handler for %s must return %s with request_id %r, got %r",
                      self._name, req_key, reply_type.__name__, request_id, reply)
            return
        payload = codec.encode(reply)
        self._cache.put(request_id, payload)
        self._send(payload, tag)


#: Lanes a key is served in at most: a lane per robot of a scene, with room to spare; a
#: request in a lane beyond these waits in the last one.
MAX_LANES = 16


class Lanes(Generic[Q]):
    """The requests of one served key in lanes (:meth:`Node.serve`'s ``lanes``): a worker
    per lane, so requests of different lanes are handled at the same time and those of one
    lane one at a time in arrival order. A retried id names the lane its first copy did,
    so it waits behind that copy and finds its cached reply: the handler still runs once."""

    def __init__(self, name: str, lane_of: Callable[[Q], str],
                 worker: Callable[[str], Worker], counters: CounterBook) -> None:
        """``worker``: a new worker for a lane's name (the node keeps it, to stop it)."""
        self._name, self._lane_of, self._worker, self._counters = name, lane_of, worker, counters
        self._workers: dict[str, Worker] = {}
        self._lock = threading.Lock()

    def submit(self, request: Q) -> None:
        """On the key's worker: hand ``request`` to its lane's worker (a lane's name that
        cannot be told, the handler's business, waits in lane "")."""
        try:
            lane = self._lane_of(request)
        except Exception:
            log.exception("%s: could not tell the lane of a request", self._name)
            lane = ""
        with self._lock:
            worker = self._workers.get(lane)
            if worker is None:
                if len(self._workers) >= MAX_LANES:
                    worker = next(reversed(self._workers.values()))
                else:
                    worker = self._workers[lane] = self._worker(lane)
        if not worker.submit(request):
            self._counters.bump("backlog_drops")
            log.warning("%s: lane %r full; request dropped", self._name, lane)
