"""A supervised process's heartbeat: a file it touches every half second while it runs Python
and none of its work is past its limit, so the supervisor tells a hung process from a busy
one in seconds, not after its session's 20 s lease.

Busy is not hung: planning for a minute still beats, because OMPL's ``solve`` calls the
Python validity checker, and CPython hands the GIL to the beating thread between bytecodes
(measured: a 4 s ``solve`` let a 0.1 s beat through with 0.11 s at most between beats).
Hung is either:

- the process runs no Python at all (stopped by a signal, frozen by a cgroup, a C call that
  never returns holding the GIL): no thread touches the file;
- one piece of its work has run past its limit (a request handler past twice the caller's
  deadline, when no caller waits for its answer any more: stuck on a lock, waiting for
  what never comes): the beat stops on purpose, and says why on stderr.

The supervisor names the file in ``$EAOG_HEARTBEAT`` (nothing beats without it: a process
run by hand is never judged); it kills a ready child whose file it has seen touched and that
has been still for ``SILENT_S``, and restarts it like any crash.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Final, Protocol

HEARTBEAT_ENV: Final = "EAOG_HEARTBEAT"
#: How often the file is touched.
BEAT_S: Final = 0.5
#: How long a file may be still before its process counts as hung: six beats, so a loaded
#: 2-core machine that delays a thread a second or two is not taken for a hang.
SILENT_S: Final = 3.0


class Progress(Protocol):
    def overdue(self) -> str | None:
        """What is past its limit (for the log), or None."""
        ...


_watched: weakref.WeakSet[Progress] = weakref.WeakSet()
_watched_lock = threading.Lock()


def watch(progress: Progress) -> None:
    """Count ``progress`` in the beat of this process while it lives (a Node's workers)."""
    with _watched_lock:
        _watched.add(progress)


def _overdue() -> str | None:
    with _watched_lock:
        found = [why for p in list(_watched) if (why := p.overdue()) is not None]
    return "; ".join(found) if found else None


def start_beating(name: str) -> Callable[[], None]:
    """Beat into ``$EAOG_HEARTBEAT`` on a thread of its own until the returned function is
    called; nothing when the variable is unset."""
    where = os.environ.get(HEARTBEAT_ENV)
    if not where:
        return lambda: None
    path = Path(where)
    stop = threading.Event()

    def beat() -> None:
        silent_for: str | None = None
        while not stop.wait(BEAT_S):
            why = _overdue()
            if why is not None:
                if why != silent_for:
                    print(f"eaog {name}: hung ({why}); the heartbeat stops", file=sys.stderr,
                          flush=True)
                silent_for = why
                continue
            silent_for = None
            try:
                path.touch()
            except OSError:  # its folder went (the stack is being taken down)
                return

    thread = threading.Thread(target=beat, name="heartbeat", daemon=True)
    try:
        path.touch()
    except OSError:
        return lambda: None
    thread.start()

    def end() -> None:
        stop.set()
        thread.join(2 * BEAT_S)

    return end


def still_for(path: Path, now: float | None = None) -> float | None:
    """Seconds since ``path`` was last touched (wall clock, as file times are); None when it
    was never touched."""
    try:
        touched = path.stat().st_mtime
    except OSError:
        return None
    return max(0.0, (time.time() if now is None else now) - touched)
