"""The simulated PR2 and the Hanoi scene in pybullet, shared by every process that keeps a
world of its own: the robot (ground truth), the motion planners and the TMP Interface (each
a mirror of the knowledge base). A physics client is always passed explicitly."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """Silence C-level output (pybullet's build banner on import, inertia warnings on load),
    so that a command's stdout stays what it promises, e.g. one JSON object."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    try:
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


with quiet():
    import pybullet  # noqa: F401  (imported here once, silently; modules below reuse it)
