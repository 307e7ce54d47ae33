"""What a process published, on its own disk, for a recorder that was down when it did.

A recorder that restarts fetches what it missed from the publishers' histories (zenoh's
advanced publishers). That history lives in the publishing process: one killed while the
recorder was down took what it had published meanwhile with it (measured in `eaog bench
chaos`: 26 messages of a TMP Interface killed 0.4 s after the recorder). So each process
with a state folder (every service of a stack) also appends each sample it publishes to an
*outbox* file there, and a restarted recorder reads the outboxes of the stack's processes,
the dead ones' included, for what its files lack (the transactional outbox of databases:
what was sent is written down by the sender).

One file per bus (``outbox.NAME.PID.N``), append-only records of one ``write`` each (a
header of length and timestamp, then msgpack); past ``LIMIT_BYTES`` it becomes ``….old``
and a new one starts, so a file never holds less than that much of the latest traffic, and
at most twice that. A record cut by a kill is the last and is dropped on reading.
"""

from __future__ import annotations

import os
import struct
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Final

import msgspec

#: Bytes one outbox file holds before it rotates: tens of seconds of a stack's busiest
#: publisher (the robot's ~1 MB camera frames), where a recorder's restart takes seconds.
LIMIT_BYTES: Final = 32 * 1024 * 1024
PREFIX: Final = "outbox."
#: A record's header: the length of what follows, and its timestamp (read without it).
_HEADER = struct.Struct("<IQ")
_count = iter(range(1 << 62))
_count_lock = threading.Lock()


class Sent(msgspec.Struct, array_like=True, frozen=True):
    """One published sample, as the recorder would have received it."""

    key: str
    #: The publisher's timestamp (what a recorder tells copies apart by), in nanoseconds
    #: as the bus gives them (``Sample.timestamp_ns``).
    timestamp_ns: int
    publisher: str
    sequence: int
    attachment: bytes | None
    payload: bytes


class Outbox:
    """The appending side; thread-safe (each key's puts are already one at a time)."""

    def __init__(self, folder: str | os.PathLike[str], name: str) -> None:
        with _count_lock:
            n = next(_count)
        self.path = Path(folder) / f"{PREFIX}{name}.{os.getpid()}.{n}"
        self._lock = threading.Lock()
        self._encoder = msgspec.msgpack.Encoder()
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_TRUNC,
                           0o600)
        self._size = 0

    def write(self, sent: Sent) -> None:
        record = self._encoder.encode(sent)
        with self._lock:
            if self._fd < 0:
                return
            if self._size + len(record) > LIMIT_BYTES and self._size:
                os.close(self._fd)
                os.replace(self.path, self.path.with_name(self.path.name + ".old"))
                self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
                self._size = 0
            os.write(self._fd, _HEADER.pack(len(record), sent.timestamp_ns) + record)
            self._size += _HEADER.size + len(record)

    def close(self) -> None:
        """Stop appending; the file stays (a recorder may still need it)."""
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1


def read_outboxes(folder: str | os.PathLike[str], since_ns: int = 0) -> Iterator[Sent]:
    """Every whole record of every outbox in ``folder`` published at ``since_ns`` or
    later, file by file (older part first); payloads of older records are skipped unread."""
    decoder = msgspec.msgpack.Decoder(Sent)
    files = sorted(Path(folder).glob(f"{PREFIX}*"), key=lambda p: (
        p.name.removesuffix(".old"), not p.name.endswith(".old")))
    for path in files:
        try:
            source = path.open("rb")
        except OSError:
            continue
        with source:
            while len(header := source.read(_HEADER.size)) == _HEADER.size:
                length, timestamp_ns = _HEADER.unpack(header)
                if timestamp_ns < since_ns:
                    source.seek(length, os.SEEK_CUR)
                    continue
                record = source.read(length)
                if len(record) < length:
                    break  # cut by a kill
                try:
                    yield decoder.decode(record)
                except msgspec.DecodeError:
                    break
