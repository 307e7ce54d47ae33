"""Reading eaog recordings: streamed, typed, and whole even when the writer was killed.

:func:`open_recording` reads what a recording holds (channels, counts, time span, whether it
is whole) without loading its messages; :meth:`Recording.messages` and
:meth:`Recording.decoded` then stream them one at a time, so a long mission with its ~1 MB
camera frames is never in memory at once. A file without footer (a killed recorder) is
salvaged: every complete chunk is read, the incomplete tail dropped, and the recording says
so (``truncated``, ``note``); :func:`recover` rewrites it as a whole, indexed file.

Decoding goes through :class:`EaogDecoders`, an ``mcap`` ``DecoderFactory``, so the ``mcap``
library's own readers decode eaog recordings too::

    make_reader(f, decoder_factories=[EaogDecoders()]).iter_decoded_messages()
"""

from __future__ import annotations

import datetime as dt
import os
import struct
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

import msgspec
import zstandard
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from eaog.protocol import codec, keys
from eaog.services.recorder.mcap_log import (
    CONTINUES,
    LIBRARY,
    MAGIC,
    MESSAGE_ENCODING,
    METADATA_NAME,
    PUBLISHER,
    RECORDING_MODE,
    SCHEMA_ENCODING,
)

# What a cut-short or damaged tail raises inside mcap: a short read, a length field read from
# garbage, a truncated zstd frame, a chunk CRC mismatch (a ValueError).
_DAMAGE = (McapError, struct.error, ValueError, zstandard.ZstdError)


class RecordedMessage(NamedTuple):
    key: str
    log_time_ns: int
    publish_time_ns: int
    payload: bytes
    #: Who published it (zenoh ``ZID/EID``; "" in process) and its number in that
    #: publisher's sequence (for "": the recorder's count on the key).
    publisher: str = ""
    sequence: int = 0


class Gap(NamedTuple):
    """Messages of one publisher on one key that the recording does not hold: the numbers
    ``first``..``last`` of its sequence, between two it holds."""

    key: str
    publisher: str
    first: int
    last: int

    @property
    def missing(self) -> int:
        return self.last - self.first + 1


class DecodedMessage(NamedTuple):
    key: str
    channel: keys.Channel[Any]  # the key-table channel, e.g. keys.PLAN.requests
    log_time_ns: int
    message: msgspec.Struct
    #: The publisher's timestamp: the order in which things happened, also for a message
    #: a restarted recorder recovered late (its log time is when it was fetched again).
    publish_time_ns: int = 0


@dataclass(frozen=True, eq=False)
class ChannelInfo:
    """One channel of a recording, with what :func:`recover` needs to write it again."""

    topic: str
    schema_name: str  # "" for a channel without schema
    count: int
    message_encoding: str
    schema_encoding: str = ""
    schema_data: bytes = field(default=b"", repr=False)
    metadata: Mapping[str, str] = field(default_factory=dict)


#: Every protocol type by the schema name the recorder gives it.
_TYPES: dict[str, type[msgspec.Struct]] = {
    codec.schema_name(c.message): c.message for c in keys.CHANNELS}


class EaogDecoders(DecoderFactory):
    """Decodes eaog's channels (JSON, with the JSON Schema of a protocol type) into the
    protocol's messages; anything else is left to other factories. A payload that does not
    decode raises ``msgspec.DecodeError`` (never a ``RecursionError``): ``decoded`` counts it
    in ``invalid`` and goes on."""

    def decoder_for(self, message_encoding: str, schema: Schema | None
                    ) -> Callable[[bytes], Any] | None:
        if message_encoding != MESSAGE_ENCODING or schema is None \
                or schema.encoding != SCHEMA_ENCODING:
            return None
        message_type = _TYPES.get(schema.name)
        if message_type is None:
            return None
        # The type, or the ``Rejected`` a server answered an unreadable request with.
        return lambda data: codec.decode_reply(data, message_type)


@dataclass(eq=False)
class Recording:
    """An opened recording: what it holds, its messages streamed on demand. ``truncated``
    says the file was cut short (``note`` says how). ``invalid`` counts, per key, payloads
    that :meth:`decoded` met and could not decode."""

    path: Path
    channels: tuple[ChannelInfo, ...]
    start_ns: int | None
    end_ns: int | None
    truncated: bool = False
    note: str = ""
    library: str = ""
    metadata: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    invalid: Counter[str] = field(default_factory=Counter)
    #: The files of a recording that a restarted recorder continued (``run.mcap``,
    #: ``run.1.mcap``...), first to last; empty for a recording of one file. The recording
    #: is then their union: its messages are theirs, one file after the other.
    parts: tuple[Recording, ...] = ()
    _schemas: dict[str, Schema | None] = field(default_factory=dict, repr=False)
    _channels: dict[int, Channel] = field(default_factory=dict, repr=False)  # by id

    @property
    def total(self) -> int:
        return sum(c.count for c in self.channels)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Every message (or those on ``topics``), in log-time order for a whole file; a
        salvaged one yields its complete chunks in file order (the recorder's receive order)."""
        wanted = None if topics is None else set(topics)
        if wanted is not None and not wanted:
            return
        if self.parts:
            for part in self.parts:
                yield from part.messages(wanted)
            return
        with open(self.path, "rb") as f:
            if self.truncated:
                for record in _complete_records(f):
                    if isinstance(record, Message):
                        message = self._message(record)
                        if message is not None and (wanted is None or message.key in wanted):
                            yield message
                return
            reader = make_reader(f, validate_crcs=True)
            for _, channel, record in reader.iter_messages(
                    topics=None if wanted is None else sorted(wanted), log_time_order=True):
                yield _recorded(channel, record)

    def gaps(self) -> list[Gap]:
        """What is missing from each publisher's sequence on each key, in every file of the
        recording: the proof that nothing was lost (an empty list) or the name of what was.
        A publisher's numbers start at 0, so a loss before its first recorded message
        counts too; one after its last is seen only by ``sent == recorded``."""
        numbers: dict[tuple[str, str], set[int]] = {}
        for message in self.messages():
            if message.publisher:
                numbers.setdefault((message.key, message.publisher), set()).add(
                    message.sequence)
        found = []
        for (key, publisher), held in sorted(numbers.items()):
            expected = 0
            for n in sorted(held):
                if n > expected:
                    found.append(Gap(key, publisher, expected, n - 1))
                expected = n + 1
        return found

    def decoded(self, channels: Iterable[keys.Channel[Any]] | None = None
                ) -> Iterator[DecodedMessage]:
        """The messages of the key table's channels (or of ``channels``), typed through
        :class:`EaogDecoders`. Keys outside the table are passed over; a payload that does
        not decode is counted in ``invalid``, never raised."""
        wanted = None if channels is None else set(channels)
        topics = [c.topic for c in self.channels
                  if (found := keys.channel_of(c.topic)) is not None
                  and (wanted is None or found in wanted)]
        factory = EaogDecoders()
        decoders: dict[str, Callable[[bytes], Any] | None] = {}
        encodings = {c.topic: c.message_encoding for c in self.channels}
        for message in self.messages(topics):
            if message.key not in decoders:
                decoders[message.key] = factory.decoder_for(
                    encodings[message.key], self._schemas.get(message.key))
            decode = decoders[message.key]
            channel = keys.channel_of(message.key)
            if decode is None or channel is None:
                self.invalid[message.key] += 1
                continue
            try:
                value = decode(message.payload)
            except msgspec.DecodeError:  # ValidationError is a DecodeError
                self.invalid[message.key] += 1
                continue
            yield DecodedMessage(message.key, channel, message.log_time_ns, value,
                                 message.publish_time_ns)

    def _message(self, record: Message) -> RecordedMessage | None:
        channel = self._channels.get(record.channel_id)
        return None if channel is None else _recorded(channel, record)


def _recorded(channel: Channel, record: Message) -> RecordedMessage:
    publisher = channel.metadata.get(PUBLISHER, "")
    return RecordedMessage(channel.topic, record.log_time, record.publish_time,
                           bytes(record.data), publisher, record.sequence)


class _Scan:
    """What one pass over a file learns, without keeping any message."""

    def __init__(self) -> None:
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: Counter[int] = Counter()
        self.start_ns: int | None = None
        self.end_ns: int | None = None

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
                if record.channel_id not in self.channels:
                    raise McapError(f"message on unknown channel {record.channel_id}")
                self.counts[record.channel_id] += 1
                t = record.log_time
                self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
                self.end_ns = t if self.end_ns is None else max(self.end_ns, t)

    def recording(self, path: Path, truncated: bool, note: str) -> Recording:
        """Channels by key: a key's channels of several publishers are one, counts summed."""
        infos: dict[str, ChannelInfo] = {}
        schemas: dict[str, Schema | None] = {}
        for channel_id, channel in self.channels.items():
            schema = self.schemas.get(channel.schema_id)
            schemas[channel.topic] = schema
            known = infos.get(channel.topic)
            infos[channel.topic] = ChannelInfo(
                topic=channel.topic, schema_name=schema.name if schema else "",
                count=self.counts[channel_id] + (known.count if known else 0),
                message_encoding=channel.message_encoding,
                schema_encoding=schema.encoding if schema else "",
                schema_data=bytes(schema.data) if schema else b"",
                metadata={k: v for k, v in channel.metadata.items() if k != PUBLISHER})
        return Recording(path, tuple(infos.values()), self.start_ns, self.end_ns, truncated,
                         note, self.library, self.metadata, _schemas=schemas,
                         _channels=dict(self.channels))


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a recording: the file, and the files that continue it (``NAME.1.mcap``... whose
    metadata says they continue ``NAME.mcap``: a restarted recorder's), as one.

    A file without footer (killed writer) is salvaged, not refused. A whole file is
    described from its summary (counts and span without reading a message). Otherwise one
    pass keeps every complete chunk's count, drops the incomplete tail, and marks it
    ``truncated`` with a note saying what was lost. Raises McapError if the file is not
    MCAP at all.
    """
    first = _open_file(Path(path))
    following = list(_continuations(first.path))
    return _joined([first, *following]) if following else first


def continuation_files(path: Path, limit: int = 1000) -> Iterator[Path]:
    """``NAME.1.mcap``, ``NAME.2.mcap``... as long as they exist (any of them may be
    another recording that took the next free name)."""
    for n in range(1, limit + 1):
        candidate = path.with_name(f"{path.stem}.{n}{path.suffix}")
        if not candidate.exists():
            return
        yield candidate


def _continuations(path: Path) -> Iterator[Recording]:
    for candidate in continuation_files(path):
        try:
            part = _open_file(candidate)
        except (OSError, McapError):
            continue
        if part.metadata.get(METADATA_NAME, {}).get(CONTINUES) == path.name:
            yield part


def _joined(parts: list[Recording]) -> Recording:
    """One recording of several files: channels summed by key, the span of all; cut short
    if its last file is (an earlier one's tail was recovered into the next)."""
    infos: dict[str, ChannelInfo] = {}
    schemas: dict[str, Schema | None] = {}
    for part in parts:
        schemas = {**part._schemas, **schemas}
        for info in part.channels:
            known = infos.get(info.topic)
            infos[info.topic] = info if known is None else ChannelInfo(
                topic=info.topic, schema_name=known.schema_name or info.schema_name,
                count=known.count + info.count, message_encoding=known.message_encoding,
                schema_encoding=known.schema_encoding or info.schema_encoding,
                schema_data=known.schema_data or info.schema_data,
                metadata={**info.metadata, **known.metadata})
    starts = [p.start_ns for p in parts if p.start_ns is not None]
    ends = [p.end_ns for p in parts if p.end_ns is not None]
    names = ", ".join(p.path.name for p in parts[1:])
    cut = [p.path.name for p in parts[:-1] if p.truncated]
    note = f"continued in {names} by a restarted recorder" + (
        f" ({', '.join(cut)} cut short, what the publishers still held recovered)"
        if cut else "")
    if parts[-1].truncated:
        note += f"; {parts[-1].path.name}: {parts[-1].note}"
    return Recording(parts[0].path, tuple(infos.values()),
                     min(starts) if starts else None, max(ends) if ends else None,
                     parts[-1].truncated, note, parts[0].library, parts[0].metadata,
                     parts=tuple(parts), _schemas=schemas)


def _open_file(path: Path) -> Recording:
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC[: len(head)]:
            raise McapError(f"{path} is not an MCAP file")
        if len(head) < len(MAGIC):
            return Recording(path, (), None, None, True,
                             "cut short: the file ends before its header")
        f.seek(-len(MAGIC), os.SEEK_END)
        reason = "no footer (the recorder was killed or crashed before closing)"
        if f.read() == MAGIC:
            f.seek(0)
            try:
                return _from_summary(f, path)
            except _DAMAGE as exc:
                reason = f"the index could not be read ({type(exc).__name__}: {exc})"
        f.seek(0)
        return _salvage(f, path, reason)


def _from_summary(f: IO[bytes], path: Path) -> Recording:
    reader = make_reader(f, validate_crcs=True)
    scan = _Scan()
    scan.add(reader.get_header())
    summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        raise McapError("no summary statistics")
    scan.schemas.update(summary.schemas)
    scan.channels.update(summary.channels)
    for metadata in reader.iter_metadata():
        scan.add(metadata)
    stats = summary.statistics
    scan.counts.update(stats.channel_message_counts)
    if stats.message_count:
        scan.start_ns, scan.end_ns = stats.message_start_time, stats.message_end_time
    return scan.recording(path, truncated=False, note="")


def _complete_records(f: IO[bytes]) -> Iterator[object]:
    """Every record of the file up to the first damage, chunks opened (each checked by its
    CRC); the damage ends the iteration quietly."""
    try:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                yield from breakup_chunk(record, validate_crc=True)
            else:
                yield record
    except _DAMAGE:
        return


def _salvage(f: IO[bytes], path: Path, reason: str) -> Recording:
    """One sequential pass (like ``NonSeekingReader``, but keeping header and metadata)."""
    scan = _Scan()
    chunks = 0
    good_end = 0
    damage: BaseException | None = None
    try:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                inner = breakup_chunk(record, validate_crc=True)
                for item in inner:
                    scan.add(item)
                chunks += 1
            else:
                scan.add(record)
            good_end = f.tell()
    except _DAMAGE as exc:
        damage = exc
    size = os.fstat(f.fileno()).st_size
    lost = size - good_end if damage is not None else 0
    detail = f"; the last {lost} bytes were incomplete and dropped" if lost else ""
    error = f" ({type(damage).__name__}: {damage})" if damage is not None and str(damage) else ""
    note = (f"cut short: {reason}; salvaged {sum(scan.counts.values())} messages from "
            f"{chunks} complete chunk{'' if chunks == 1 else 's'}{detail}{error}")
    return scan.recording(path, truncated=True, note=note)


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> int:
    """Rewrite what :func:`open_recording` finds in ``src`` (salvaged or not) as a whole,
    indexed MCAP at ``dst``, keeping channels, schemas and metadata as recorded, messages in
    the order :meth:`Recording.messages` yields them. Returns the number of messages
    written; ``dst`` must not exist."""
    recording = open_recording(src)
    fd = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_EXCL, RECORDING_MODE)
    with os.fdopen(fd, "wb") as f:
        writer = Writer(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        writer.start(library=recording.library or LIBRARY)
        for name, values in recording.metadata.items():
            writer.add_metadata(name, dict(values))
        writer.add_metadata("eaog.recovered", {
            "source": str(recording.path), "note": recording.note or "complete file",
        })
        register = _registrar(writer, recording.channels)
        written = 0
        for message in recording.messages():
            writer.add_message(
                register(message.key, message.publisher), log_time=message.log_time_ns,
                data=message.payload, publish_time=message.publish_time_ns,
                sequence=message.sequence % 2**32,
            )
            written += 1
        writer.finish()  # type: ignore[no-untyped-call]
    return written


def _registrar(writer: Writer, channels: Iterable[ChannelInfo]) -> Callable[[str, str], int]:
    """The channel id of (key, publisher) in ``writer``, registered on first use as
    recorded (schema, encoding, metadata), so each publisher keeps its own numbering."""
    infos = {info.topic: info for info in channels}
    schema_ids: dict[tuple[str, str, bytes], int] = {}
    channel_ids: dict[tuple[str, str], int] = {}

    def register(topic: str, publisher: str) -> int:
        found = channel_ids.get((topic, publisher))
        if found is not None:
            return found
        info = infos[topic]
        schema_id = 0
        if info.schema_encoding or info.schema_name:
            schema_key = (info.schema_name, info.schema_encoding, info.schema_data)
            if schema_key not in schema_ids:
                schema_ids[schema_key] = int(writer.register_schema(*schema_key))
            schema_id = schema_ids[schema_key]
        metadata = {**info.metadata, **({PUBLISHER: publisher} if publisher else {})}
        channel_ids[(topic, publisher)] = found = writer.register_channel(
            topic, info.message_encoding, schema_id, metadata)
        return found

    return register


#: Gaps ``eaog inspect`` lists one by one.
_GAPS_LISTED = 20


def summarise(recording: Recording) -> str:
    """The text of ``eaog inspect``: what was recorded, when, and whether the file is whole."""
    lines = [f"{recording.path}: {recording.total} messages on {len(recording.channels)} "
             "channels"]
    if recording.start_ns is not None and recording.end_ns is not None:
        lines.append(f"time span: {_iso(recording.start_ns)} -> {_iso(recording.end_ns)} "
                     f"({recording.duration_s:.3f} s)")
    started = recording.metadata.get(METADATA_NAME, {}).get("started_at")
    if started:
        lines.append(f"recorded by eaog ({recording.library}), started {started}")
    if recording.parts:
        lines.append(f"{len(recording.parts)} files: {recording.note}")
        for part in recording.parts:
            state = f"cut short: {part.note}" if part.truncated else "complete"
            lines.append(f"  {part.path.name}: {part.total} messages, {state}")
    if recording.truncated and not recording.parts:
        lines.append(f"WARNING: file was {recording.note}")
        lines.append("  `recover` rewrites it as a whole, indexed file.")
    elif recording.truncated:
        lines.append(f"WARNING: its last file, {recording.parts[-1].path.name}, was cut short")
    else:
        lines.append("file is complete (summary and index present)" if not recording.parts
                     else "recording is complete (its last file has summary and index)")
    gaps = recording.gaps()
    if gaps:
        lines.append(f"MISSING: {sum(g.missing for g in gaps)} messages in "
                     f"{len(gaps)} gaps of their publishers' sequences:")
        lines += [f"  {g.key} from {g.publisher}: numbers {g.first}-{g.last}"
                  for g in gaps[:_GAPS_LISTED]]
        if len(gaps) > _GAPS_LISTED:
            lines.append(f"  ... and {len(gaps) - _GAPS_LISTED} more")
    else:
        lines.append("no gap in any publisher's sequence")
    width = max([len(c.topic) for c in recording.channels] + [5])
    lines.append(f"  {'topic':<{width}}  {'type':<16} {'count':>8}")
    for info in sorted(recording.channels, key=lambda c: c.topic):
        kind = info.schema_name or "(no schema)"
        lines.append(f"  {info.topic:<{width}}  {kind:<16} {info.count:>8}")
    lines.append(f"  {'total':<{width}}  {'':<16} {recording.total:>8}")
    return "\n".join(lines)


def _iso(ns: int) -> str:
    return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).isoformat(timespec="milliseconds")
