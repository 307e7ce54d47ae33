"""Replay: republish a recording's payloads on their keys with the original timing.

- Publishes: every recorded key selected by ``--topics`` (default all), RELIABLE with
  congestion control BLOCK (Python's default is BEST_EFFORT, FACTS.md), one publisher per key.
- Subscribes, serves, calls: nothing.

The schedule (which messages, at which offsets) is plain data computed without zenoh
(:func:`schedule`), so ``--rate``, ``--topics`` and ``--start-offset`` are tested offline. A
cut-short recording (killed recorder) is replayed from what :func:`read_recording` salvages.

    python -m eaog.services.recorder.replay run.mcap --connect tcp/127.0.0.1:7447 --rate 2
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import msgspec
import zenoh
from mcap.exceptions import McapError

from eaog.services.program import HelpFormatter
from eaog.services.recorder.mcap_log import RecordedMessage, Recording, read_recording
from eaog.services.transport.config import (
    TransportConfig,
    add_transport_arguments,
    to_zenoh,
    transport_from_args,
)
from eaog.services.transport.signals import stop_event


class Scheduled(NamedTuple):
    """One message to publish ``offset_s`` after the replay (or loop iteration) starts."""

    offset_s: float
    key: str
    payload: bytes


def key_matches(pattern: str, key: str) -> bool:
    """Whether ``key`` is selected by ``pattern``: an exact key, or a key expression where
    ``*`` is one segment and ``**`` any number of segments (zenoh's syntax, without zenoh)."""
    def match(p: Sequence[str], k: Sequence[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])

    return match(pattern.split("/"), key.split("/"))


def schedule(
    messages: Sequence[RecordedMessage],
    rate: float = 1.0,
    topics: Iterable[str] | None = None,
    start_offset_s: float = 0.0,
) -> list[Scheduled]:
    """The messages to replay and when, as offsets from the replay's start.

    ``start_offset_s`` counts from the recording's first message (of any topic, as in
    ``ros2 bag play``); messages before it are skipped and the first kept one defines offset 0
    only if it falls exactly there, so gaps keep their length. ``rate`` divides every offset.
    Messages keep their recorded (log time) order.
    """
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate}")
    if start_offset_s < 0:
        raise ValueError(f"start offset must be >= 0, got {start_offset_s}")
    patterns = None if topics is None else tuple(topics)
    if not messages:
        return []
    origin = min(message.log_time_ns for message in messages) + round(start_offset_s * 1e9)
    ordered = sorted(messages, key=lambda message: message.log_time_ns)  # stable
    return [
        Scheduled((message.log_time_ns - origin) / 1e9 / rate, message.key, message.payload)
        for message in ordered
        if message.log_time_ns >= origin
        and (patterns is None or any(key_matches(p, message.key) for p in patterns))
    ]


def _wait_matching(publishers: dict[str, Any], timeout_s: float) -> list[str]:
    """Wait until every publisher has a subscriber (an event, not a sleep); the keys still
    unmatched after ``timeout_s``."""
    cond = threading.Condition()
    matched: set[str] = set()
    listeners = []

    def listen(key: str, publisher: Any) -> None:
        def on_status(status: Any) -> None:
            if status.matching:
                with cond:
                    matched.add(key)
                    cond.notify_all()
        listeners.append(publisher.declare_matching_listener(on_status))
        if publisher.matching_status.matching:
            with cond:
                matched.add(key)

    for key, publisher in publishers.items():
        listen(key, publisher)
    try:
        with cond:
            cond.wait_for(lambda: matched >= publishers.keys(), timeout=timeout_s)
            return sorted(publishers.keys() - matched)
    finally:
        for listener in listeners:
            listener.undeclare()


def replay(
    source: str | os.PathLike[str] | Recording,
    config: TransportConfig,
    rate: float = 1.0,
    topics: Iterable[str] | None = None,
    start_offset_s: float = 0.0,
    loop: bool = False,
    stop: threading.Event | None = None,
    *,
    wait_matching_s: float = 0.0,
) -> int:
    """Republish the recording (a file, or one already read); returns the number of
    messages published. A cut-short file replays up to its last complete chunk.

    Timing follows the recorded log times scaled by ``rate`` against a monotonic clock, and
    never catches up by bursting more than the backlog (a late message goes out at once).
    ``loop`` repeats until ``stop`` is set (so it needs ``stop``). ``wait_matching_s`` first
    waits that long for a subscriber on every key, because a sample put before the router
    knows of a subscriber is lost for it.
    """
    if loop and stop is None:
        raise ValueError("loop=True replays until stop is set: pass a stop event")
    recording = source if isinstance(source, Recording) else read_recording(source)
    plan = schedule(recording.messages, rate, topics, start_offset_s)
    if not plan:
        return 0
    stop = stop or threading.Event()
    session: Any = zenoh.open(to_zenoh(config))  # Any: close() is unannotated in the stubs
    published = 0
    try:
        publishers: dict[str, Any] = {}
        for item in plan:
            if item.key not in publishers:
                publishers[item.key] = session.declare_publisher(
                    item.key, reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=zenoh.CongestionControl.BLOCK)
        if wait_matching_s > 0:
            _wait_matching(publishers, wait_matching_s)
        while not stop.is_set():
            start = time.monotonic()
            for item in plan:
                delay = start + item.offset_s - time.monotonic()
                if (delay > 0 and stop.wait(delay)) or stop.is_set():
                    break
                publishers[item.key].put(item.payload)
                published += 1
            if not loop:
                break
        for publisher in publishers.values():
            publisher.undeclare()
    finally:
        session.close()
    return published


# --- command line ---------------------------------------------------------------------------


class ReplayArgs(msgspec.Struct, frozen=True, kw_only=True):
    """What the command line asks for, validated; the CLI only runs it."""

    path: Path
    transport: TransportConfig
    rate: float = 1.0
    topics: tuple[str, ...] | None = None
    start_offset_s: float = 0.0
    loop: bool = False
    wait_matching_s: float = 0.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``ros2 bag play``: ``--rate``, ``--topics``, ``--start-offset``, ``--loop``."""
    parser.add_argument("path", type=Path, metavar="FILE.mcap")
    add_transport_arguments(parser)
    parser.add_argument("-r", "--rate", type=float, default=1.0, help="speed factor (> 0)")
    parser.add_argument("--topics", nargs="+", metavar="KEY",
                        help="keys or key expressions (* one segment, ** any) to replay")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="SECONDS",
                        help="skip this much of the recording's start")
    parser.add_argument("-l", "--loop", action="store_true", help="repeat until interrupted")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SECONDS",
                        help="first wait up to this long for a subscriber on every key")


def parse_args(argv: Sequence[str] | None = None) -> ReplayArgs:
    """``eaog replay``'s republishing options, checked (``eaog replay --help`` lists them
    with those of ``--redecide``)."""
    parser = argparse.ArgumentParser(prog="eaog replay", formatter_class=HelpFormatter)
    add_arguments(parser)
    return options(parser, parser.parse_args(argv))


def options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> ReplayArgs:
    """What the parsed flags ask for; a bad value is a usage error."""
    if not args.rate > 0:
        parser.error("--rate must be positive")
    if args.start_offset < 0 or args.wait_for_subscribers < 0:
        parser.error("--start-offset and --wait-for-subscribers must be >= 0")
    transport = transport_from_args(parser, args)
    return ReplayArgs(path=args.path, transport=transport, rate=args.rate,
                      topics=tuple(args.topics) if args.topics else None,
                      start_offset_s=args.start_offset, loop=args.loop,
                      wait_matching_s=args.wait_for_subscribers)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m eaog.services.recorder.replay``: ``eaog replay`` without ``--redecide``."""
    return run(parse_args(argv))


def run(args: ReplayArgs) -> int:
    stop = stop_event()
    try:
        recording = read_recording(args.path)
        if recording.truncated:
            print(f"eaog replay: WARNING: {args.path} was {recording.note}; replaying its "
                  f"{len(recording.messages)} messages up to the last complete chunk",
                  file=sys.stderr, flush=True)
        count = replay(recording, args.transport, args.rate, args.topics, args.start_offset_s,
                       args.loop, stop, wait_matching_s=args.wait_matching_s)
    except (zenoh.ZError, OSError, ValueError, McapError) as exc:
        print(f"eaog replay: {exc}", file=sys.stderr, flush=True)
        return 1
    print(f"eaog replay: published {count} messages", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
