"""What a service keeps so that a restart resumes instead of starting over.

A stack's supervisor gives each stack one empty folder (``$EAOG_STATE_DIR``, emptied at
start, removed at the stop) and each service keeps its files there: the robot its world, the
knowledge base its revision and facts, the task planner its mission journal, every node the
count of what it sent. Unset (one process, a test), nothing is kept.

Three shapes, each safe against SIGKILL at any instant:

- a *state file* (:func:`write_atomic`): the whole state, replaced atomically (temporary
  file, fsync, rename), so a reader finds the previous state or the new one;
- a *journal* (:class:`Journal`): append-only lines, each fsynced before the action it
  records goes out; a torn last line (the kill came mid-write) is ignored when read;
- a *tally* (:class:`Tally`): one number rewritten in place with ``pwrite`` on every change.
  Not fsynced: the kernel keeps the written page when the process dies, and only a machine
  crash (which ends the stack anyway) could lose it.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Final, Generic, TypeVar

import msgspec

#: The folder where a stack's services keep what a restart must resume.
STATE_DIR_ENV: Final = "EAOG_STATE_DIR"

T = TypeVar("T")


def state_dir() -> Path | None:
    """This process's state folder, or None when nothing is to be kept."""
    value = os.environ.get(STATE_DIR_ENV)
    return Path(value) if value else None


def state_file(explicit: str | None, name: str) -> str | None:
    """``explicit`` when given, else ``$EAOG_STATE_DIR/name`` when that is set, else None."""
    if explicit is not None:
        return explicit
    folder = state_dir()
    return None if folder is None else str(folder / name)


def write_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace ``path`` by ``data`` so that a kill at any instant leaves one whole version."""
    temporary = f"{os.fspath(path)}.tmp"
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(data)
        out.flush()
        os.fsync(out.fileno())
    os.replace(temporary, path)


def read_state(path: str | os.PathLike[str], kind: type[T], what: str) -> T | None:
    """The state at ``path`` (None when there is none); ValueError naming ``what`` and the
    file when it cannot be read: a restart must not silently start over."""
    try:
        with open(path, "rb") as source:
            data = source.read()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise ValueError(f"{what} {os.fspath(path)}: {exc}") from exc
    try:
        return msgspec.json.decode(data, type=kind)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise ValueError(f"{what} {os.fspath(path)}: {exc}") from exc


class Journal(Generic[T]):
    """Append-only JSON lines of ``entry`` (a tagged union of msgspec structs).

    :meth:`append` returns once the line is on disk, so a caller that journals *before* it
    acts never acts on something it would forget."""

    def __init__(self, path: str | os.PathLike[str], entry: Any) -> None:
        """``entry``: the type of every line, ``T`` (a union of tagged structs is not a
        ``type[T]`` to mypy, hence ``Any``)."""
        self.path = Path(path)
        self._entry = entry
        self._lock = threading.Lock()
        self._encoder = msgspec.json.Encoder()

    def entries(self) -> Iterator[T]:
        """Every whole line, in order; a torn or unreadable *last* line is skipped, one
        anywhere else is an error (the file was changed by someone else)."""
        try:
            lines = self.path.read_bytes().split(b"\n")
        except FileNotFoundError:
            return
        if lines and not lines[-1]:
            lines.pop()
        decoder: msgspec.json.Decoder[T] = msgspec.json.Decoder(self._entry)
        for number, line in enumerate(lines, 1):
            try:
                yield decoder.decode(line)
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                if number == len(lines):
                    return  # cut short by a kill mid-write: it never took effect
                raise ValueError(f"journal {self.path}, line {number}: {exc}") from exc

    def restart(self, entry: object) -> None:
        """Begin a new journal with ``entry`` (the old one is replaced atomically)."""
        with self._lock:
            write_atomic(self.path, self._encoder.encode(entry) + b"\n")

    def append(self, entry: object) -> None:
        line = self._encoder.encode(entry) + b"\n"
        with self._lock:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
            try:
                os.write(fd, line)
                os.fsync(fd)
            finally:
                os.close(fd)


def read_tally(path: str | os.PathLike[str]) -> int:
    """The count a :class:`Tally` wrote at ``path`` (0 when there is none)."""
    try:
        text = Path(path).read_bytes().strip()
    except OSError:
        return 0
    return int(text) if text.isdigit() else 0


class Tally:
    """A count that outlives the process: it starts from what the file says and writes each
    new value in place (a fixed-width decimal, so a rewrite never leaves a longer old tail)."""

    _WIDTH: Final = 20

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        text = os.pread(self._fd, self._WIDTH + 1, 0).strip()
        self.before = int(text) if text.isdigit() else 0

    def write(self, value: int) -> None:
        os.pwrite(self._fd, b"%*d\n" % (self._WIDTH, value), 0)

    def close(self) -> None:
        os.close(self._fd)
