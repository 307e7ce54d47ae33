"""The simulated PR2 and the bodies of a task's scene in pybullet, shared by every process
that keeps a world of its own: the robot (ground truth), the motion planners and the TMP
Interface (each a mirror of the knowledge base). A physics client is always passed
explicitly."""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator

_quiet_lock = threading.Lock()
_quiet_depth = 0
_saved: list[int] = []


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """Silence C-level output (pybullet's build banner on import, inertia warnings on load),
    so that a command's stdout stays what it promises, e.g. one JSON object.

    The file descriptors are the process's, shared by its threads (an in-process run loads
    several worlds at once): the first thread in redirects them, the last one out restores
    them. Whatever any thread prints meanwhile is lost too, so keep the block to loading."""
    global _quiet_depth
    with _quiet_lock:
        if _quiet_depth == 0:
            sys.stdout.flush()
            sys.stderr.flush()
            _saved[:] = [os.dup(1), os.dup(2)]
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
            os.close(null)
        _quiet_depth += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet_depth -= 1
            if _quiet_depth == 0:
                os.dup2(_saved[0], 1)
                os.dup2(_saved[1], 2)
                for fd in _saved:
                    os.close(fd)


with quiet():
    import pybullet  # noqa: F401  (imported here once, silently; modules below reuse it)
