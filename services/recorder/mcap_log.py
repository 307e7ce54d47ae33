"""Writing eaog traffic to MCAP, and reading it back even when the writer was killed.

The recorder stores each payload byte for byte as it travelled, one MCAP channel per concrete
key, with the JSON Schema of the key table's message type so Foxglove decodes it. MCAP keeps
the open chunk in memory, so a killed writer loses that chunk: the recorder closes the chunk at
least every ``flush_interval_s`` (and a chunk fills at ``chunk_size``), which bounds the loss.
A killed file has no footer; :func:`read_recording` then salvages every complete chunk and
:func:`recover` rewrites them as a normal, indexed file.

Nothing here imports zenoh: the node that subscribes to ``eaog/**`` calls
:meth:`McapRecorder.record` from its callbacks (any thread).
"""

from __future__ import annotations

import datetime as dt
import os
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Literal, NamedTuple, Self

import msgspec
import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from eaog.protocol import codec, keys
from eaog.protocol.keys import channel_of

Compression = Literal["zstd", "lz4", "none"]

LIBRARY = f"eaog-recorder; {LIBRARY_IDENTIFIER}"
METADATA_NAME = "eaog"
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

_MAGIC = b"\x89MCAP0\r\n"
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
# What a cut-short or damaged tail raises inside mcap: a short read, a length field read from
# garbage, a truncated zstd frame, a chunk CRC mismatch (a ValueError).
_DAMAGE = (McapError, struct.error, ValueError, zstandard.ZstdError)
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
    ) -> None:
        if chunk_size <= 0 or flush_interval_s <= 0:
            raise ValueError("chunk_size and flush_interval_s must be positive")
        try:
            mode = _COMPRESSION[compression]
        except KeyError:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}") from None
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self._lock = threading.Lock()
        self._file: IO[bytes] = open(self.path, "xb")  # noqa: SIM115 (closed in close())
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
            })
            self._writer.flush()  # type: ignore[no-untyped-call]
        except BaseException:
            self._file.close()
            raise
        self._schemas: dict[type[msgspec.Struct], int] = {}
        self._channels: dict[str, int] = {}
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
        self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Append one sample as it travelled. ``publish_time_ns`` defaults to the log time.
        Raises RuntimeError after :meth:`close` (undeclare the subscriber first)."""
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        if not (0 <= log_time_ns < 2**64 and 0 <= publish < 2**64):
            raise ValueError(f"times must be uint64 nanoseconds, got {log_time_ns}, {publish}")
        with self._lock:
            if self._closed:
                raise RuntimeError(f"recorder for {self.path} is closed")
            channel_id = self._channels.get(key)
            if channel_id is None:
                channel_id = self._channels[key] = self._register(key)
            sequence = self._counts[key] + 1
            self._writer.add_message(
                channel_id, log_time=log_time_ns, data=payload, publish_time=publish,
                sequence=sequence % 2**32,
            )
            self._counts[key] = sequence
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

    def _register(self, key: str) -> int:
        spec = channel_of(key)
        if spec is None:
            return self._writer.register_channel(key, MESSAGE_ENCODING, 0, {"eaog.key": ""})
        metadata = {"eaog.key": spec.name, "eaog.pattern": spec.pattern.value}
        schema_id = self._schemas.get(spec.message)
        if schema_id is None:
            data = msgspec.json.encode(codec.json_schema(spec.message))
            schema_id = int(
                self._writer.register_schema(
                    getattr(spec.message, "schema_name", spec.message.__name__),
                    SCHEMA_ENCODING, data)
            )
            self._schemas[spec.message] = schema_id
        return self._writer.register_channel(key, MESSAGE_ENCODING, schema_id, metadata)


# --- reading --------------------------------------------------------------------------------


class RecordedMessage(NamedTuple):
    key: str
    log_time_ns: int
    publish_time_ns: int
    payload: bytes


@dataclass(frozen=True, eq=False)
class ChannelInfo:
    """One channel of a recording, with what :func:`recover` needs to write it again."""

    topic: str
    schema_name: str  # "" for a channel without schema
    count: int
    message_encoding: str = MESSAGE_ENCODING
    schema_encoding: str = ""
    schema_data: bytes = field(default=b"", repr=False)
    metadata: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Recording:
    """A whole recording in memory; ``truncated`` says the file was cut short (see ``note``)."""

    path: Path
    channels: tuple[ChannelInfo, ...]
    messages: tuple[RecordedMessage, ...]
    truncated: bool = False
    note: str = ""
    library: str = ""
    metadata: Mapping[str, Mapping[str, str]] = field(default_factory=dict)

    @property
    def start_ns(self) -> int | None:
        return self.messages[0].log_time_ns if self.messages else None

    @property
    def end_ns(self) -> int | None:
        return self.messages[-1].log_time_ns if self.messages else None

    @property
    def duration_s(self) -> float:
        if not self.messages:
            return 0.0
        return (self.messages[-1].log_time_ns - self.messages[0].log_time_ns) / 1e9


class _Parts:
    """What a pass over a file collects, before it becomes a :class:`Recording`."""

    def __init__(self) -> None:
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: list[RecordedMessage] = []

    def add(self, record: object) -> None:
        match record:
            case Header():
                self.library = record.library
            case Metadata():
                self.metadata[record.name] = dict(record.metadata)
            case Schema():
                self.schemas[record.id] = record
            case Channel():
                self.channels[record.id] = record
            case Message():
                channel = self.channels.get(record.channel_id)
                if channel is None:
                    raise McapError(f"message on unknown channel {record.channel_id}")
                self.messages.append(RecordedMessage(
                    channel.topic, record.log_time, record.publish_time, bytes(record.data)))

    def recording(self, path: Path, truncated: bool, note: str) -> Recording:
        self.messages.sort(key=lambda message: message.log_time_ns)  # stable: file order kept
        counts = Counter(message.key for message in self.messages)
        infos = []
        for channel in self.channels.values():
            schema = self.schemas.get(channel.schema_id)
            infos.append(ChannelInfo(
                topic=channel.topic,
                schema_name=schema.name if schema else "",
                count=counts[channel.topic],
                message_encoding=channel.message_encoding,
                schema_encoding=schema.encoding if schema else "",
                schema_data=bytes(schema.data) if schema else b"",
                metadata=dict(channel.metadata),
            ))
        return Recording(path, tuple(infos), tuple(self.messages), truncated, note,
                         self.library, self.metadata)


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a recording; a file without footer (killed writer) is salvaged, not refused.

    A normal file is read through its index. Otherwise every complete chunk is kept, the
    incomplete tail dropped, and the result marked ``truncated`` with a note saying what was
    lost. Raises McapError if the file is not MCAP at all.
    """
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(len(_MAGIC))
        if head != _MAGIC[: len(head)]:
            raise McapError(f"{path} is not an MCAP file")
        if len(head) < len(_MAGIC):
            return Recording(path, (), (), True, "cut short: the file ends before its header")
        f.seek(-len(_MAGIC), os.SEEK_END)
        reason = "no footer (the recorder was killed or crashed before closing)"
        if f.read() == _MAGIC:
            f.seek(0)
            try:
                return _read_indexed(f, path)
            except _DAMAGE as exc:
                reason = f"the index could not be read ({type(exc).__name__}: {exc})"
        f.seek(0)
        return _salvage(f, path, reason)


def _read_indexed(f: IO[bytes], path: Path) -> Recording:
    reader = make_reader(f, validate_crcs=True)
    parts = _Parts()
    parts.add(reader.get_header())
    summary = reader.get_summary()
    if summary is not None:
        parts.schemas.update(summary.schemas)
        parts.channels.update(summary.channels)
    for metadata in reader.iter_metadata():
        parts.add(metadata)
    for schema, channel, message in reader.iter_messages(log_time_order=True):
        if schema is not None:
            parts.schemas.setdefault(schema.id, schema)
        parts.channels.setdefault(channel.id, channel)
        parts.add(message)
    return parts.recording(path, truncated=False, note="")


def _salvage(f: IO[bytes], path: Path, reason: str) -> Recording:
    """One sequential pass (like ``NonSeekingReader``, which allows only one query per stream,
    but also keeping header and metadata); chunks are split here so each is checked by CRC."""
    parts = _Parts()
    chunks = 0
    good_end = 0
    damage: BaseException | None = None
    try:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                inner = breakup_chunk(record, validate_crc=True)
                for item in inner:
                    parts.add(item)
                chunks += 1
            else:
                parts.add(record)
            good_end = f.tell()
    except _DAMAGE as exc:
        damage = exc
    size = os.fstat(f.fileno()).st_size
    lost = size - good_end if damage is not None else 0
    detail = f"; the last {lost} bytes were incomplete and dropped" if lost else ""
    error = f" ({type(damage).__name__}: {damage})" if damage is not None and str(damage) else ""
    note = (f"cut short: {reason}; salvaged {len(parts.messages)} messages from {chunks} "
            f"complete chunk{'' if chunks == 1 else 's'}{detail}{error}")
    return parts.recording(path, truncated=True, note=note)


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> int:
    """Rewrite what :func:`read_recording` finds in ``src`` (salvaged or not) as a whole, indexed
    MCAP at ``dst``, keeping channels, schemas and metadata as recorded. Returns the number of
    messages written; ``dst`` must not exist."""
    recording = read_recording(src)
    with open(dst, "xb") as f:
        writer = Writer(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        writer.start(library=recording.library or LIBRARY)
        for name, values in recording.metadata.items():
            writer.add_metadata(name, dict(values))
        writer.add_metadata("eaog.recovered", {
            "source": str(recording.path), "note": recording.note or "complete file",
        })
        channel_ids = _register_all(writer, recording.channels)
        sequence: Counter[str] = Counter()
        for message in recording.messages:
            sequence[message.key] += 1
            writer.add_message(
                channel_ids[message.key], log_time=message.log_time_ns, data=message.payload,
                publish_time=message.publish_time_ns, sequence=sequence[message.key] % 2**32,
            )
        writer.finish()  # type: ignore[no-untyped-call]
    return len(recording.messages)


def _register_all(writer: Writer, channels: Iterable[ChannelInfo]) -> dict[str, int]:
    schema_ids: dict[tuple[str, str, bytes], int] = {}
    channel_ids: dict[str, int] = {}
    for info in channels:
        schema_id = 0
        if info.schema_encoding or info.schema_name:
            schema_key = (info.schema_name, info.schema_encoding, info.schema_data)
            if schema_key not in schema_ids:
                schema_ids[schema_key] = int(writer.register_schema(*schema_key))
            schema_id = schema_ids[schema_key]
        channel_ids[info.topic] = writer.register_channel(
            info.topic, info.message_encoding, schema_id, dict(info.metadata))
    return channel_ids


# --- using a recording ----------------------------------------------------------------------


def summarise(recording: Recording) -> str:
    """The text of ``eaog inspect``: what was recorded, when, and whether the file is whole."""
    total = len(recording.messages)
    lines = [f"{recording.path}: {total} messages on {len(recording.channels)} channels"]
    if recording.start_ns is not None and recording.end_ns is not None:
        lines.append(f"time span: {_iso(recording.start_ns)} -> {_iso(recording.end_ns)} "
                     f"({recording.duration_s:.3f} s)")
    started = recording.metadata.get(METADATA_NAME, {}).get("started_at")
    if started:
        lines.append(f"recorded by eaog ({recording.library}), started {started}")
    if recording.truncated:
        lines.append(f"WARNING: file was {recording.note}")
        lines.append("  `recover` rewrites it as a whole, indexed file.")
    else:
        lines.append("file is complete (summary and index present)")
    width = max([len(c.topic) for c in recording.channels] + [5])
    lines.append(f"  {'topic':<{width}}  {'type':<16} {'count':>8}")
    for info in sorted(recording.channels, key=lambda c: c.topic):
        kind = info.schema_name or "(no schema)"
        lines.append(f"  {info.topic:<{width}}  {kind:<16} {info.count:>8}")
    lines.append(f"  {'total':<{width}}  {'':<16} {total:>8}")
    return "\n".join(lines)


def _iso(ns: int) -> str:
    return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).isoformat(timespec="milliseconds")


class DecodedMessage(NamedTuple):
    key: str
    channel: keys.Channel[Any]  # the key-table channel, e.g. keys.PLAN.requests
    log_time_ns: int
    message: msgspec.Struct


@dataclass(frozen=True, eq=False)
class DecodedRecording:
    """Typed messages, plus how many could not be typed: keys outside the table (or with no
    message type) in ``skipped``, payloads that failed to decode in ``invalid``."""

    messages: tuple[DecodedMessage, ...]
    skipped: Mapping[str, int]
    invalid: Mapping[str, int]


def decode_messages(recording: Recording) -> DecodedRecording:
    """Decode every payload with the message type the key table gives its key (the basis of
    rebuilding mission metrics offline). Nothing raises on a bad payload: it is counted."""
    decoded: list[DecodedMessage] = []
    skipped: Counter[str] = Counter()
    invalid: Counter[str] = Counter()
    for message in recording.messages:
        spec = channel_of(message.key)
        if spec is None:
            skipped[message.key] += 1
            continue
        try:
            value = codec.decode(message.payload, spec.message)
        except msgspec.DecodeError:  # ValidationError is a DecodeError
            invalid[message.key] += 1
            continue
        decoded.append(DecodedMessage(message.key, spec, message.log_time_ns, value))
    return DecodedRecording(tuple(decoded), dict(skipped), dict(invalid))
