"""Writing eaog traffic to MCAP (reading it back: ``recording.py``).

The recorder stores each payload byte for byte as it travelled, one MCAP channel per concrete
key and publisher, with the JSON Schema of the key table's message type so Foxglove decodes
it, and the publisher's own numbering of its messages as their MCAP ``sequence`` (MCAP's
"counter assigned by publisher"): what a reader needs to prove nothing is missing. MCAP keeps
the open chunk in memory, so a killed writer loses that chunk: the recorder closes the chunk at
least every ``flush_interval_s`` (and a chunk fills at ``chunk_size``), which bounds the loss.
A killed file has no footer; ``recording.open_recording`` then salvages every complete chunk.

Nothing here imports zenoh: the node that subscribes to ``eaog/**`` calls
:meth:`McapRecorder.record` from its callbacks (any thread).
"""

from __future__ import annotations

import datetime as dt
import os
import socket
import threading
import time
from collections import Counter
from pathlib import Path
from types import TracebackType
from typing import IO, Literal, Self

import msgspec
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from eaog.protocol import codec
from eaog.protocol.keys import channel_of

Compression = Literal["zstd", "lz4", "none"]

LIBRARY = f"eaog-recorder; {LIBRARY_IDENTIFIER}"
METADATA_NAME = "eaog"
#: The metadata key a continuing file names the recording's first file by.
CONTINUES = "continues"
MESSAGE_ENCODING = "json"
#: The channel metadata naming the publisher (zenoh ``ZID/EID``) whose messages the channel
#: holds, numbered 0, 1, 2... in their MCAP ``sequence``: one channel per key and publisher.
PUBLISHER = "eaog.publisher"
#: Recordings are their user's alone (umask aside): they hold the ground truth, the camera
#: and every decision of a mission.
RECORDING_MODE = 0o600
SCHEMA_ENCODING = "jsonschema"

#: The first and last bytes of an MCAP file.
MAGIC = b"\x89MCAP0\r\n"
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
# --- writing --------------------------------------------------------------------------------


class McapRecorder:
    """Records samples to one MCAP file; thread-safe, as zenoh callbacks come from several
    threads.

    Crash safety: the chunk in progress is closed when it passes ``chunk_size`` and, checked in
    :meth:`record`, when ``flush_interval_s`` has passed since the last flush. A node whose
    traffic can pause should also call :meth:`flush_if_due` from a timer, so that the last
    messages before a quiet spell reach the file too. The file is created exclusively: an
    existing recording is never overwritten.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        chunk_size: int = 64 * 1024,
        flush_interval_s: float = 1.0,
        compression: Compression = "zstd",
        continues: str | None = None,
    ) -> None:
        """``continues``: the name of the recording's first file when this file goes on
        with it (a restarted recorder); readers then open the two as one."""
        if chunk_size <= 0 or flush_interval_s <= 0:
            raise ValueError("chunk_size and flush_interval_s must be positive")
        try:
            mode = _COMPRESSION[compression]
        except KeyError:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}") from None
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self._lock = threading.Lock()
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, RECORDING_MODE)
        self._file: IO[bytes] = os.fdopen(fd, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=mode)
            self._writer.start(library=LIBRARY)
            now = time.time_ns()
            self._writer.add_metadata(METADATA_NAME, {
                "recorder": "eaog",
                "started_at": dt.datetime.fromtimestamp(now / 1e9, dt.UTC).isoformat(),
                "started_at_ns": str(now),
                "host": socket.gethostname(),
                "pid": str(os.getpid()),
                **({CONTINUES: continues} if continues else {}),
            })
            self._writer.flush()  # type: ignore[no-untyped-call]
        except BaseException:
            self._file.close()
            raise
        self._schemas: dict[type[msgspec.Struct], int] = {}
        self._channels: dict[tuple[str, str], int] = {}  # by key and publisher
        self._counts: Counter[str] = Counter()
        self._last_flush = time.monotonic()
        self._closed = False

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def record(
        self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None,
        origin: tuple[str, int] | None = None,
    ) -> None:
        """Append one sample as it travelled. ``publish_time_ns`` defaults to the log time.
        ``origin``: its publisher and number in that publisher's sequence; the message then
        goes on the key's channel of that publisher (:data:`PUBLISHER`) with the number as
        its MCAP ``sequence``, so a reader can prove that no message is missing. Without,
        the key's own channel numbers its messages in the order they came.
        Raises RuntimeError after :meth:`close` (undeclare the subscriber first)."""
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        if not (0 <= log_time_ns < 2**64 and 0 <= publish < 2**64):
            raise ValueError(f"times must be uint64 nanoseconds, got {log_time_ns}, {publish}")
        publisher = "" if origin is None else origin[0]
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            channel_id = self._channels.get((key, publisher))
            if channel_id is None:
                channel_id = self._channels[(key, publisher)] = self._register(key, publisher)
            count = self._counts[key] + 1
            self._writer.add_message(
                channel_id, log_time=log_time_ns, data=payload, publish_time=publish,
                sequence=(count if origin is None else origin[1]) % 2**32,
            )
            self._counts[key] = count
            self._flush_if_due_locked()

    def flush_if_due(self) -> None:
        """Close the chunk in progress if ``flush_interval_s`` has passed since the last flush."""
        with self._lock:
            if not self._closed:
                self._flush_if_due_locked()

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS: it survives a SIGKILL from now on
        (not a power cut: no fsync). Small chunks compress less well, so not per message."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def close(self) -> None:
        """Write the last chunk, the summary and the index; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()  # type: ignore[no-untyped-call]
            finally:
                self._file.close()

    def counts(self) -> dict[str, int]:
        """Messages recorded so far, per key: the recorder's side of ``sent == recorded``."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return self._counts.total()

    def _flush_if_due_locked(self) -> None:
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush_locked()

    def _flush_locked(self) -> None:
        self._writer.flush()  # type: ignore[no-untyped-call]
        self._last_flush = time.monotonic()

    def _register(self, key: str, publisher: str) -> int:
        spec = channel_of(key)
        by = {PUBLISHER: publisher} if publisher else {}
        if spec is None:
            return self._writer.register_channel(key, MESSAGE_ENCODING, 0,
                                                 {"eaog.key": "", **by})
        metadata = {"eaog.key": spec.name, "eaog.pattern": spec.pattern.value, **by}
        schema_id = self._schemas.get(spec.message)
        if schema_id is None:
            data = msgspec.json.encode(codec.json_schema(spec.message))
            schema_id = int(
                self._writer.register_schema(codec.schema_name(spec.message),
                                             SCHEMA_ENCODING, data)
            )
            self._schemas[spec.message] = schema_id
        return self._writer.register_channel(key, MESSAGE_ENCODING, schema_id, metadata)
