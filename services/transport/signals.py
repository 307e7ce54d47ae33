"""How every eaog process is asked to stop: SIGINT or SIGTERM, then a clean close."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType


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
