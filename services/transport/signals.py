"""How every eaog process is asked to stop: SIGINT or SIGTERM, then a clean close."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType
from typing import NoReturn

from eaog.services.transport import heartbeat


def on_stop_signals(callback: Callable[[], None]) -> None:
    """Call ``callback`` on SIGINT or SIGTERM (from the main thread's signal handler, so it
    must only set flags or events)."""

    def handle(signum: int, frame: FrameType | None) -> None:
        callback()

    signal.signal(signal.SIGINT, handle)
    signal.signal(signal.SIGTERM, handle)


def stop_event() -> threading.Event:
    """An event that SIGINT or SIGTERM sets."""
    event = threading.Event()
    on_stop_signals(event.set)
    return event


def run_until_stopped(name: str, body: Callable[[threading.Event], object]) -> int:
    """Run a service's ``body(stop)`` until SIGINT or SIGTERM sets ``stop``. The exit status
    every service shares: 0 after a clean stop, 1 with the reason on stderr when its router
    or the peers it needs cannot be reached in time, or a file it must write cannot be."""
    stop = stop_event()
    end_beating = heartbeat.start_beating(name)
    try:
        body(stop)
    except OSError as exc:  # ConnectionError and TimeoutError among them
        print(f"eaog {name}: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        end_beating()
    print(f"eaog {name} stopped", flush=True)
    return 0


def exit_now(code: int) -> NoReturn:
    """End a service's process with ``code`` once its work is closed, without the
    interpreter's finalization: that stops each daemon thread that still wants the GIL by
    unwinding its stack, and one of zenoh's, calling into Python at that moment, aborts the
    process through its Rust frames (seen at a stack's stop: ``FATAL: exception not
    rethrown``, SIGABRT, after a restart). What must reach the disk is closed by then
    (sessions, recordings, state files); the output is flushed here."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # a closed pipe: nothing more to say
            stream.flush()
    os._exit(code)
