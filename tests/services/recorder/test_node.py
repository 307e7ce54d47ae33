"""The recorder node over a real router: sent == recorded per key, bytes as they travelled.

Readiness is always an event (a ``ready`` line, a liveliness token, a count reached); the
file on disk is polled with a deadline, never waited on with a fixed sleep."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from eaog.protocol import codec, keys
from eaog.protocol import messages as m
from eaog.services.recorder import Recording, read_recording
from eaog.services.recorder.node import RecorderNode, parse_args, run_recorder
from eaog.services.transport import Node
from tests.support import (
    RouterProcess,
    client_config,
    line_queue,
    stop_process,
)

pytestmark = pytest.mark.integration

START_S = 30.0  # a spawned interpreter importing eaog on a loaded 2-core machine
EXIT_S = 30.0
CALL_DEADLINE_S = 30.0



@dataclass
class RecorderProcess:
    process: subprocess.Popen[str]
    lines: queue.Queue[str | None]
    path: Path

    def stop(self) -> None:
        stop_process(self.process, EXIT_S)


@pytest.fixture
def recorder(router: RouterProcess, tmp_path: Path) -> Iterator[RecorderProcess]:
    """``python -m eaog.services.recorder.node`` on the test router, once it says ready."""
    path = tmp_path / "run.mcap"
    process = subprocess.Popen(
        [sys.executable, "-m", "eaog.services.recorder.node", "--connect", router.endpoint,
         "-o", str(path), "--flush-interval", "0.2"],
        stdout=subprocess.PIPE, text=True)
    assert process.stdout is not None
    rec = RecorderProcess(process, line_queue(process.stdout), path)
    try:
        line = rec.lines.get(timeout=START_S)
        assert line is not None and line.startswith("eaog recorder ready"), line
        yield rec
    finally:
        rec.stop()


def exchange(server: Node, client: Node, n: int) -> dict[str, list[bytes]]:
    """Publish ``n`` status messages and make ``n`` KB queries (serve + call); the payloads
    that travelled, per key, in order."""
    sent: dict[str, list[bytes]] = {}
    status_key, req_key, rep_key = (keys.key("planner_status"), keys.key("kb_query_req"),
                                    keys.key("kb_query_rep"))
    server.serve("kb_query_req",
                 lambda q: m.KbSnapshot(revision=q.min_revision, stamp=m.Stamp(q.min_revision)))
    server.declare_alive("kb")  # a liveliness token during the recording: must not appear
    client.wait_for(["kb", "recorder"], START_S)
    for i in range(n):
        status = m.PlannerStatus(m.Stamp(i), "hanoi", 1, 0, actions_executed=i)
        client.publish("planner_status", status)
        sent.setdefault(status_key, []).append(codec.encode(status))
        query = m.KbQuery(f"q-{i:04d}", min_revision=i)
        reply = client.call("kb_query_req", query, m.KbSnapshot, deadline_s=CALL_DEADLINE_S,
                            retries=0)
        assert reply.revision == i
        sent.setdefault(req_key, []).append(codec.encode(query))
        sent.setdefault(rep_key, []).append(codec.encode(reply))
    return sent


def sent_counts(*nodes: Node) -> dict[str, int]:
    total: Counter[str] = Counter()
    for node in nodes:
        total.update(node.counters().sent)
    return dict(total)


def by_key(recording: Recording) -> dict[str, list[bytes]]:
    payloads: dict[str, list[bytes]] = {}
    for message in recording.messages:
        payloads.setdefault(message.key, []).append(message.payload)
    return payloads


def wait_on_disk(path: Path, expected: dict[str, int], timeout_s: float) -> Recording:
    """Poll the live file (no footer yet: salvaged) until it holds ``expected``: proves the
    recorder's flush timer puts a quiet stack's last messages on disk."""
    deadline = time.monotonic() + timeout_s
    while True:
        recording = read_recording(path)
        counts = Counter(message.key for message in recording.messages)
        if counts == expected or time.monotonic() > deadline:
            return recording
        time.sleep(0.05)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL],
                         ids=["INT", "TERM", "KILL"])
def test_cli_records_every_sample_byte_for_byte(router: RouterProcess, recorder: RecorderProcess,
                                                signum: signal.Signals) -> None:
    cfg = client_config(router.endpoint)
    with Node(cfg, name="server") as server, Node(cfg, name="client") as client:
        sent = exchange(server, client, 40)
        # The server counts a reply just after its put returns, which can be after the client
        # got it: wait for its counter rather than read it at once.
        assert server.wait_counters(
            lambda c: c.sent.get(keys.key("kb_query_rep"), 0) >= 40, timeout_s=EXIT_S)
        expected = sent_counts(server, client)
    assert expected == {key: len(payloads) for key, payloads in sent.items()}
    on_disk = wait_on_disk(recorder.path, expected, timeout_s=60)
    assert Counter(message.key for message in on_disk.messages) == expected
    recorder.process.send_signal(signum)
    code = recorder.process.wait(EXIT_S)
    recording = read_recording(recorder.path)
    if signum == signal.SIGKILL:
        assert recording.truncated  # no footer, yet every flushed chunk is there
    else:
        assert code == 0
        assert recorder.lines.get(timeout=EXIT_S) == (
            f"eaog recorder stopped: {sum(expected.values())} messages on 3 keys\n")
        assert not recording.truncated, recording.note
    assert by_key(recording) == sent  # sent == recorded per key, same bytes, same order
    assert not any(message.key.startswith("eaog/alive/") for message in recording.messages)
    for message in recording.messages:  # the router stamps samples: publish <= receive
        assert message.publish_time_ns <= message.log_time_ns


def test_run_recorder_in_a_thread_announces_and_stops(router: RouterProcess,
                                                       tmp_path: Path) -> None:
    """In a thread: ready is called once subscribed; stop closes everything; counts returned."""
    stop = threading.Event()
    ready = threading.Event()
    result: list[dict[str, int]] = []
    path = tmp_path / "thread.mcap"

    def run() -> None:
        result.append(run_recorder(path, client_config(router.endpoint), stop,
                                   ready=lambda node: ready.set(), flush_interval_s=0.2))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        assert ready.wait(START_S)
        with Node(client_config(router.endpoint), name="watcher") as watcher:
            watcher.wait_for(["recorder"], START_S)
    finally:
        stop.set()
        thread.join(EXIT_S)
    assert not thread.is_alive()
    assert result == [{}]
    assert read_recording(path).messages == ()


def test_throughput_on_loopback(router: RouterProcess, tmp_path: Path) -> None:
    """A burst of BLOCK-published messages is recorded in full; prints messages/s."""
    n = 3000
    cfg = client_config(router.endpoint)
    with RecorderNode(tmp_path / "burst.mcap", cfg) as rec, Node(cfg, name="pub") as pub:
        pub.wait_for(["recorder"], START_S)
        key = keys.key("planner_status")
        start = time.perf_counter()
        for i in range(n):
            pub.publish("planner_status", m.PlannerStatus(m.Stamp(i), "hanoi", 1, 0,
                                                          actions_executed=i))
        assert rec.wait_counts(lambda counts: counts.get(key, 0) >= n, timeout_s=120)
        elapsed = time.perf_counter() - start
        assert rec.counts() == pub.counters().sent == {key: n}
    print(f"recorded {n} messages in {elapsed:.3f} s: {n / elapsed:.0f} messages/s")
    recording = read_recording(tmp_path / "burst.mcap")
    assert [codec.decode(msg.payload, m.PlannerStatus).actions_executed
            for msg in recording.messages] == list(range(n))


def test_parse_args(tmp_path: Path) -> None:
    args = parse_args(["--connect", "tcp/127.0.0.1:9", "-o", str(tmp_path / "a.mcap"),
                       "--flush-interval", "0.5", "--compression-mode", "lz4"])
    assert args.transport.connect == ("tcp/127.0.0.1:9",)
    assert (args.flush_interval_s, args.compression) == (0.5, "lz4")
    (tmp_path / "b.mcap").write_bytes(b"")
    for bad in (["-o", str(tmp_path / "b.mcap")],
                ["-o", str(tmp_path / "c.mcap"), "--flush-interval", "0"]):
        with pytest.raises(SystemExit):
            parse_args(bad)
