"""The recorder's node: binds :class:`McapRecorder` to zenoh, recording every sample on ``eaog/**``.

- Subscribes: ``eaog/**`` with one raw subscriber (not :class:`Node`, which decodes per key):
  each payload is stored byte for byte as received. Requests and replies travel as ``…/req``
  and ``…/rep`` samples, so they are recorded too (DESIGN.md §3).
- Serves: ``stats_req`` -> ``stats_rep`` for ``eaog/stats/recorder`` (``StatsRequest`` ->
  ``NodeStats`` with ``recorded``): after waiting (bounded) until it has recorded what the
  asker says was sent, so ``sent == recorded`` is checked once the last messages arrived.
  Its replies are recorded too (the session's own samples reach its ``eaog/**`` subscriber).
- Publishes, calls: nothing else.
- Liveliness: declares ``eaog/alive/recorder`` once subscribed, so a supervisor can start the
  other services only after recording has begun. Liveliness tokens are not samples and are
  never recorded (a sample on an ``alive`` key is skipped and counted, defensively).

Log time is the receive time; publish time is the sample's zenoh timestamp (the router stamps
samples), else the receive time.

    python -m eaog.services.recorder.node --connect tcp/127.0.0.1:7447 -o run.mcap

Runs until SIGINT or SIGTERM; prints a ``ready`` line once subscribed and a ``stopped`` line
with the count after the file is closed.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import queue
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Final

import msgspec
import zenoh

from eaog.protocol import codec, keys
from eaog.protocol.messages import NodeStats, StatsRequest
from eaog.services.recorder.mcap_log import Compression, McapRecorder, match_key
from eaog.services.transport.config import (
    TransportConfig,
    add_transport_arguments,
    to_zenoh,
    transport_from_args,
)
from eaog.services.transport.signals import stop_event

log = logging.getLogger(__name__)

RECORDER_SERVICE: Final = "recorder"
#: Longest a stats request may make the recorder wait for the messages it expects.
_STATS_WAIT_MAX_S: Final = 30.0
#: Everything the stack sends: one subscriber sees all keys of the table and any others.
RECORD_KEY: Final = f"{keys.ROOT}/**"


def _publish_time_ns(sample: zenoh.Sample) -> int | None:
    """The sample's zenoh timestamp in Unix nanoseconds, if it carries one."""
    stamp = sample.timestamp
    if stamp is None:
        return None
    nanos: int = stamp.get_time_as_ntp64().as_nanos()
    return nanos if 0 <= nanos < 2**64 else None


def _at_least(total: int) -> Callable[[dict[str, int]], bool]:
    return lambda counts: sum(counts.values()) >= total


class RecorderNode:
    """An open recording: session, subscriber on ``eaog/**``, MCAP file and liveliness token.

    A class rather than only :func:`run_recorder` so tests and benchmarks can read the counts
    while it runs. Records on zenoh's callback thread: ``McapRecorder.record`` only appends to
    the in-memory chunk (a flush compresses at most one chunk), so it never blocks the link.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        config: TransportConfig,
        *,
        chunk_size: int = 64 * 1024,
        flush_interval_s: float = 1.0,
        compression: Compression = "zstd",
    ) -> None:
        self.recorder = McapRecorder(path, chunk_size=chunk_size,
                                     flush_interval_s=flush_interval_s, compression=compression)
        self._cond = threading.Condition()
        self._skipped = 0
        self._late = 0
        self._closed = False
        self._path = str(path)
        self._replies = 0  # stats replies sent (the recorder's own messages)
        self._stats_queue: queue.Queue[StatsRequest | None] = queue.Queue(maxsize=64)
        try:
            # Any: zenoh's stubs leave close() and undeclare() unannotated.
            session: Any = zenoh.open(to_zenoh(config))
        except BaseException:
            self.recorder.close()
            raise
        self._session = session
        try:
            self._subscriber: Any = session.declare_subscriber(RECORD_KEY, self._on_sample)
            self._stats_reply: Any = session.declare_publisher(
                keys.key("stats_rep", service=RECORDER_SERVICE),
                reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK)
            self._stats_worker = threading.Thread(target=self._serve_stats,
                                                  name="recorder-stats", daemon=True)
            self._stats_worker.start()
            self._stats_subscriber: Any = session.declare_subscriber(
                keys.key("stats_req", service=RECORDER_SERVICE), self._on_stats)
            # Declared after the subscriber: declarations travel in order, so whoever sees the
            # token knows the router already routes eaog/** to us.
            self._token: Any = session.liveliness().declare_token(
                keys.key("alive", service=RECORDER_SERVICE))
        except BaseException:
            session.close()
            self.recorder.close()
            raise

    def __enter__(self) -> RecorderNode:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        received = time.time_ns()
        key = str(sample.key_expr)
        spec = match_key(key)
        if sample.kind != zenoh.SampleKind.PUT or (
                spec is not None and spec.pattern is keys.Pattern.LIVELINESS):
            with self._cond:
                self._skipped += 1
            return
        try:
            self.recorder.record(key, sample.payload.to_bytes(), received,
                                 _publish_time_ns(sample))
        except RuntimeError:  # a callback already running when close() closed the file
            with self._cond:
                self._late += 1
            return
        with self._cond:
            self._cond.notify_all()

    def _on_stats(self, sample: zenoh.Sample) -> None:
        """On zenoh's thread: decode and hand over (waiting here would stall the link)."""
        try:
            request = codec.decode(sample.payload.to_bytes(), StatsRequest)
        except msgspec.DecodeError as exc:
            log.warning("recorder: undecodable stats request: %s", exc)
            return
        with contextlib.suppress(queue.Full):
            self._stats_queue.put_nowait(request)

    def _serve_stats(self) -> None:
        while (request := self._stats_queue.get()) is not None:
            own = self._replies
            wait_s = min(max(request.wait_s, 0.0), _STATS_WAIT_MAX_S)
            self.wait_counts(_at_least(request.expect_recorded + own), wait_s)
            reply = NodeStats(request_id=request.request_id, service=RECORDER_SERVICE,
                              pid=os.getpid(), sent=own, received=0,
                              recorded=sum(self.counts().values()), detail=self._path)
            try:
                self._stats_reply.put(codec.encode(reply),
                                      attachment=request.request_id.encode())
            except zenoh.ZError as exc:  # closing
                log.info("recorder: stats reply not sent: %s", exc)
                return
            self._replies += 1

    def counts(self) -> dict[str, int]:
        """Messages recorded so far, per key: the recorder's side of ``sent == recorded``."""
        return self.recorder.counts()

    @property
    def skipped(self) -> int:
        """Samples not recorded: deletes and samples on liveliness keys."""
        with self._cond:
            return self._skipped

    def wait_counts(self, predicate: Callable[[dict[str, int]], bool], timeout_s: float) -> bool:
        """Block until ``predicate(counts)`` holds (True) or ``timeout_s`` passes (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self.counts()), timeout=timeout_s)

    def flush_if_due(self) -> None:
        """Close the chunk in progress if due: called from a timer so that the last messages
        before a quiet spell reach the disk too (a killed recorder loses only the open chunk)."""
        self.recorder.flush_if_due()

    def close(self) -> None:
        """Token first (peers see recording end), then the subscriber (no more callbacks), the
        session (explicitly: an open session hangs the exit, FACTS.md), and last the file.
        Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            with contextlib.suppress(zenoh.ZError):
                self._stats_subscriber.undeclare()
            with contextlib.suppress(queue.Full):
                self._stats_queue.put_nowait(None)
            self._stats_worker.join(timeout=1.0)  # daemon: one mid-wait is abandoned
            for entity in (self._token, self._subscriber, self._stats_reply):
                with contextlib.suppress(zenoh.ZError):  # already gone with a lost session
                    entity.undeclare()
            self._session.close()
        finally:
            self.recorder.close()


def run_recorder(
    path: str | os.PathLike[str],
    config: TransportConfig,
    stop: threading.Event,
    *,
    ready: Callable[[RecorderNode], None] | None = None,
    chunk_size: int = 64 * 1024,
    flush_interval_s: float = 1.0,
    compression: Compression = "zstd",
) -> dict[str, int]:
    """Record ``eaog/**`` to ``path`` until ``stop`` is set; returns the counts per key.

    ``ready`` is called once subscribed and the token is declared. The calling thread is the
    flush timer (every half interval), so a quiet stack still gets its last chunk on disk.
    """
    with RecorderNode(path, config, chunk_size=chunk_size, flush_interval_s=flush_interval_s,
                      compression=compression) as node:
        if ready is not None:
            ready(node)
        while not stop.wait(timeout=flush_interval_s / 2):
            node.flush_if_due()
        counts = node.counts()
    return counts


# --- command line ---------------------------------------------------------------------------


def next_free_name(path: Path, limit: int = 1000) -> Path:
    """``run.mcap`` -> ``run.1.mcap``, ``run.2.mcap``...: the first that does not exist."""
    for n in range(1, limit + 1):
        candidate = path.with_name(f"{path.stem}.{n}{path.suffix}")
        if not candidate.exists():
            return candidate
    raise FileExistsError(f"{path}: {limit} numbered recordings exist already")


class RecorderArgs(msgspec.Struct, frozen=True, kw_only=True):
    """What the command line asks for, validated; the CLI only runs it."""

    output: Path
    transport: TransportConfig
    chunk_size: int = 64 * 1024
    flush_interval_s: float = 1.0
    compression: Compression = "zstd"


def parse_args(argv: Sequence[str] | None = None) -> RecorderArgs:
    """Flags in the spirit of ``ros2 bag record`` (``-o``, ``--compression-mode``), plus the
    transport flags of the router (``--connect``, ``--config``)."""
    parser = argparse.ArgumentParser(prog="python -m eaog.services.recorder.node",
                                     description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="FILE.mcap",
                        help="recording to create (never overwritten)")
    add_transport_arguments(parser)
    parser.add_argument("--compression-mode", choices=("zstd", "lz4", "none"), default="zstd")
    parser.add_argument("--chunk-size", type=int, default=64 * 1024, metavar="BYTES")
    parser.add_argument("--flush-interval", type=float, default=1.0, metavar="SECONDS",
                        help="close the open chunk at least this often (bounds crash loss)")
    parser.add_argument("--new-name-if-exists", action="store_true",
                        help="if FILE exists, record to FILE's stem + .1.mcap, .2.mcap, ... "
                        "(a supervisor restarting a killed recorder keeps the cut file)")
    args = parser.parse_args(argv)
    transport = transport_from_args(parser, args)
    if args.chunk_size <= 0 or args.flush_interval <= 0:
        parser.error("--chunk-size and --flush-interval must be positive")
    if args.output.exists() and args.new_name_if_exists:
        args.output = next_free_name(args.output)
    if args.output.exists():
        parser.error(f"{args.output} exists; a recording is never overwritten")
    try:
        args.output.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"cannot create the folder of {args.output}: {exc}")
    return RecorderArgs(output=args.output, transport=transport, chunk_size=args.chunk_size,
                        flush_interval_s=args.flush_interval,
                        compression=args.compression_mode)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    stop = stop_event()

    def announce(node: RecorderNode) -> None:
        print(f"eaog recorder ready: recording {RECORD_KEY} to {args.output}", flush=True)

    try:
        counts = run_recorder(args.output, args.transport, stop, ready=announce,
                              chunk_size=args.chunk_size, flush_interval_s=args.flush_interval_s,
                              compression=args.compression)
    except (zenoh.ZError, OSError) as exc:
        print(f"eaog recorder: cannot record: {exc}", file=sys.stderr, flush=True)
        return 1
    print(f"eaog recorder stopped: {sum(counts.values())} messages on {len(counts)} keys",
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
