"""Replay: the schedule (rate, topics, start offset) offline, then over a real router the same
sequence in order with at least the recorded timing, from whole and cut-short files."""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from eaog.protocol import keys
from eaog.services.recorder import McapRecorder, RecordedMessage, open_recording
from eaog.services.recorder.node import run_recorder
from eaog.services.recorder.replay import parse_args, replay, schedule
from eaog.services.transport import to_zenoh
from tests.services.recorder.traffic import sample
from tests.support import RouterProcess, client_config

T0 = 1_700_000_000_000_000_000
GAP_S = 0.05  # between recorded messages: 20 messages span 0.95 s
START_S = 30.0
JOIN_S = 60.0

# --- the schedule, without a network -------------------------------------------------------


def messages(n: int, gap_s: float = GAP_S) -> list[RecordedMessage]:
    out = []
    for i in range(n):
        key, payload = sample(i)
        t = T0 + round(i * gap_s * 1e9)
        out.append(RecordedMessage(key, t, t, payload))
    return out


def plan(recorded: list[RecordedMessage], **kwargs: Any) -> list[Any]:
    return list(schedule(recorded, **kwargs))


def test_schedule_keeps_order_and_offsets() -> None:
    recorded = messages(8)
    got = plan(recorded)
    assert [(p.key, p.payload) for p in got] == [(r.key, r.payload) for r in recorded]
    assert [p.offset_s for p in got] == pytest.approx([i * GAP_S for i in range(8)])
    # Offsets count from the recording's first message, whichever topics are kept.
    later = plan(recorded[3:], first_ns=recorded[0].log_time_ns)
    assert [p.offset_s for p in later] == pytest.approx([i * GAP_S for i in range(3, 8)])


def test_schedule_rate_scales_offsets() -> None:
    assert [p.offset_s for p in plan(messages(5), rate=2.0)] == pytest.approx(
        [i * GAP_S / 2 for i in range(5)])
    assert [p.offset_s for p in plan(messages(5), rate=0.5)] == pytest.approx(
        [i * GAP_S * 2 for i in range(5)])
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError):
            schedule(messages(2), rate=bad)  # refused at once, before any message is read


def test_schedule_topics_select_keys_and_keep_gaps() -> None:
    recorded = messages(8)  # keys cycle plan_req, plan_rep, joint_states, planner_status
    got = plan(recorded, topics=["eaog/robot/pr2/joint_states"])
    assert [p.key for p in got] == ["eaog/robot/pr2/joint_states"] * 2
    assert [p.offset_s for p in got] == pytest.approx([2 * GAP_S, 6 * GAP_S])
    got = plan(recorded, topics=["eaog/mp/*/*/plan/**", "eaog/tp/*"])
    assert {p.key for p in got} == {"eaog/mp/pr2/right_arm/plan/req",
                                    "eaog/mp/pr2/right_arm/plan/rep", "eaog/tp/status"}
    assert len(got) == 6
    assert plan(recorded, topics=["eaog/nothing"]) == []


def test_schedule_start_offset_skips_the_start() -> None:
    got = plan(messages(10), start_offset_s=3.5 * GAP_S)
    assert [p.payload for p in got] == [r.payload for r in messages(10)[4:]]
    assert [p.offset_s for p in got] == pytest.approx([(i - 3.5) * GAP_S for i in range(4, 10)])
    assert plan(messages(10), start_offset_s=10.0) == []
    with pytest.raises(ValueError):
        schedule(messages(2), start_offset_s=-1.0)


def test_topics_match_like_zenoh() -> None:
    assert keys.includes("eaog/**", "eaog/a/b")
    assert keys.includes("eaog/**/rep", "eaog/rep")
    assert keys.includes("eaog/*/b", "eaog/a/b")
    assert not keys.includes("eaog/*", "eaog/a/b")
    assert not keys.includes("eaog/a", "eaog/a/b")


def test_parse_args() -> None:
    args = parse_args(["run.mcap", "--connect", "tcp/127.0.0.1:9", "--rate", "2",
                       "--topics", "eaog/tp/status", "eaog/kb/**", "--start-offset", "1.5",
                       "--loop"])
    assert (args.rate, args.topics, args.start_offset_s, args.loop) == (
        2.0, ("eaog/tp/status", "eaog/kb/**"), 1.5, True)
    assert args.transport.connect == ("tcp/127.0.0.1:9",)
    for bad in (["f", "--rate", "0"], ["f", "--start-offset", "-1"]):
        with pytest.raises(SystemExit):
            parse_args(bad)


def test_loop_needs_a_stop_event(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        replay(tmp_path / "none.mcap", client_config("tcp/127.0.0.1:9"), loop=True)


# --- over a real router --------------------------------------------------------------------


def write_recording(path: Path, recorded: list[RecordedMessage]) -> None:
    with McapRecorder(path) as rec:
        for message in recorded:
            rec.record(message.key, message.payload, message.log_time_ns)


class Sink:
    """A fresh raw subscriber on ``eaog/**``: what arrives, when (monotonic), in order."""

    def __init__(self, endpoint: str, want: int) -> None:
        self.arrivals: list[tuple[str, bytes, float]] = []
        self.want = want
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._session: Any = zenoh.open(to_zenoh(client_config(endpoint)))
        self._sub: Any = self._session.declare_subscriber("eaog/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.arrivals.append((str(sample.key_expr), sample.payload.to_bytes(),
                                  time.monotonic()))
            if len(self.arrivals) >= self.want:
                self.done.set()

    def received(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return [(key, payload) for key, payload, _ in self.arrivals]

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()


@pytest.fixture
def sink_factory(router: RouterProcess) -> Iterator[Any]:
    sinks: list[Sink] = []

    def make(want: int) -> Sink:
        sinks.append(sink := Sink(router.endpoint, want))
        return sink

    try:
        yield make
    finally:
        for sink in sinks:
            sink.close()


@pytest.mark.integration
@pytest.mark.parametrize("rate", [1.0, 4.0])
def test_replay_sends_the_sequence_in_order_with_timing(
        router: RouterProcess, sink_factory: Any, tmp_path: Path, rate: float) -> None:
    recorded = messages(20)
    path = tmp_path / "run.mcap"
    write_recording(path, recorded)
    sink = sink_factory(len(recorded))
    start = time.monotonic()
    count = replay(path, client_config(router.endpoint), rate=rate, wait_matching_s=START_S)
    assert count == len(recorded)
    assert sink.done.wait(JOIN_S)
    assert sink.received() == [(r.key, r.payload) for r in recorded]
    span_s = (recorded[-1].log_time_ns - recorded[0].log_time_ns) / 1e9
    # Lower bounds only (a shared machine is never early, but may be late).
    assert sink.arrivals[-1][2] - start >= span_s / rate
    assert time.monotonic() - start >= span_s / rate


@pytest.mark.integration
def test_replay_of_a_cut_short_file_publishes_what_was_salvaged(
        router: RouterProcess, sink_factory: Any, tmp_path: Path) -> None:
    recorded = messages(30, gap_s=0.002)
    live, cut = tmp_path / "live.mcap", tmp_path / "cut.mcap"
    with McapRecorder(live) as rec:
        for message in recorded[:18]:
            rec.record(message.key, message.payload, message.log_time_ns)
        rec.flush()
        shutil.copyfile(live, cut)  # what a SIGKILL leaves: flushed chunks, no footer
        for message in recorded[18:]:
            rec.record(message.key, message.payload, message.log_time_ns)
    assert open_recording(cut).truncated
    sink = sink_factory(18)
    assert replay(cut, client_config(router.endpoint), wait_matching_s=START_S) == 18
    assert sink.done.wait(JOIN_S)
    assert sink.received() == [(r.key, r.payload) for r in recorded[:18]]


@pytest.mark.integration
def test_replay_loops_until_stopped(router: RouterProcess, sink_factory: Any,
                                    tmp_path: Path) -> None:
    recorded = messages(6, gap_s=0.01)
    path = tmp_path / "run.mcap"
    write_recording(path, recorded)
    sink = sink_factory(2 * len(recorded) + 1)
    stop = threading.Event()
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(replay(
        path, client_config(router.endpoint), rate=2.0, loop=True, stop=stop,
        wait_matching_s=START_S)), daemon=True)
    thread.start()
    try:
        assert sink.done.wait(JOIN_S)
    finally:
        stop.set()
        thread.join(JOIN_S)
    assert not thread.is_alive()
    assert result and result[0] >= 2 * len(recorded) + 1
    once = [(r.key, r.payload) for r in recorded]
    assert sink.received()[: 2 * len(once)] == once + once


@pytest.mark.integration
def test_replayed_run_recorded_again_is_the_same(router: RouterProcess, tmp_path: Path) -> None:
    """Replay → recorder node: the second recording holds the same keys and bytes, in order,
    with topic selection and start offset applied."""
    recorded = messages(24, gap_s=0.01)
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    write_recording(first, recorded)
    topics = ["eaog/mp/**"]
    expected = [(p.key, p.payload)
                for p in schedule(recorded, topics=topics, start_offset_s=0.055)]
    assert len(expected) == 8  # plan_req/plan_rep are i % 4 in (0, 1); i < 6 skipped
    cfg = client_config(router.endpoint)
    stop, ready = threading.Event(), threading.Event()
    nodes: list[Any] = []

    def on_ready(node: Any) -> None:
        nodes.append(node)
        ready.set()

    thread = threading.Thread(target=lambda: run_recorder(
        second, cfg, stop, ready=on_ready, flush_interval_s=0.2), daemon=True)
    thread.start()
    try:
        assert ready.wait(START_S)
        sent = replay(first, cfg, rate=2.0, topics=topics, start_offset_s=0.055,
                      wait_matching_s=START_S)
        assert sent == len(expected)
        assert nodes[0].wait_recorded(sent, timeout_s=JOIN_S)
    finally:
        stop.set()
        thread.join(JOIN_S)
    assert not thread.is_alive()
    again = open_recording(second)
    assert not again.truncated
    assert [(r.key, r.payload) for r in again.messages()] == expected


@pytest.mark.integration
def test_replay_command_line(router: RouterProcess, sink_factory: Any, tmp_path: Path) -> None:
    recorded = messages(8, gap_s=0.01)
    path = tmp_path / "run.mcap"
    write_recording(path, recorded)
    sink = sink_factory(4)
    done = subprocess.run(
        [sys.executable, "-m", "eaog.services.recorder.replay", str(path), "--connect",
         router.endpoint, "--topics", "eaog/mp/**", "--wait-for-subscribers", str(START_S)],
        capture_output=True, text=True, timeout=JOIN_S)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "eaog replay: published 4 messages\n"
    assert sink.done.wait(JOIN_S)
    assert sink.received() == [(r.key, r.payload) for r in recorded if "/mp/" in r.key]
