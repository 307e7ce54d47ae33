"""The recorder node over a real router (and, where marked, an in-process network): sent ==
recorded per key, bytes as they travelled.

Readiness is always an event (a ``ready`` line, a liveliness token, a count reached); the
file on disk is polled with a deadline, never waited on with a fixed sleep."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import msgspec
import pytest

from eaog.protocol import codec, keys
from eaog.protocol import messages as m
from eaog.protocol.keys import CallPolicy
from eaog.services.recorder import Recording, open_recording
from eaog.services.recorder.node import PROGRAM, RecorderConfig, RecorderNode, run_recorder
from eaog.services.transport import INPROC, Node
from eaog.services.transport.config import transport_from_args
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

#: Run a test once over zenoh (through the test router) and once on an in-process network.
BOTH = pytest.mark.parametrize("endpoint", ["zenoh", "inproc"], indirect=True)


@pytest.fixture
def endpoint(request: pytest.FixtureRequest) -> str:
    """The test router's endpoint, or an ``inproc/`` network of this test's own."""
    if getattr(request, "param", "zenoh") == "zenoh":
        router: RouterProcess = request.getfixturevalue("router")
        return router.endpoint
    return f"{INPROC}recorder-test-{uuid.uuid4().hex}"


@dataclass
class RecorderProcess:
    process: subprocess.Popen[str]
    lines: queue.Queue[str | None]
    path: Path

    def stop(self) -> None:
        stop_process(self.process, EXIT_S)


@pytest.fixture
def recorder(router: RouterProcess, tmp_path: Path) -> Iterator[RecorderProcess]:
    """``python -m eaog.services.recorder`` on the test router, once it says ready."""
    path = tmp_path / "run.mcap"
    process = subprocess.Popen(
        [sys.executable, "-m", "eaog.services.recorder", "--connect", router.endpoint,
         "-o", str(path), "--flush-interval", "0.2"],
        stdout=subprocess.PIPE, text=True)
    assert process.stdout is not None
    rec = RecorderProcess(process, line_queue(process.stdout), path)
    try:
        line = rec.lines.get(timeout=START_S)
        assert line == f"eaog recorder ready: recording eaog/** to {path}\n", line
        yield rec
    finally:
        rec.stop()


def exchange(server: Node, client: Node, n: int) -> dict[str, list[bytes]]:
    """Publish ``n`` status messages and make ``n`` KB queries (serve + call); the payloads
    that travelled, per key, in order."""
    sent: dict[str, list[bytes]] = {}
    status_key, req_key, rep_key = (keys.PLANNER_STATUS.key(), keys.KB_QUERY.requests.key(),
                                    keys.KB_QUERY.replies.key())
    server.serve(keys.KB_QUERY,
                 lambda q: m.KbSnapshot(revision=q.min_revision, stamp=m.Stamp(q.min_revision)))
    server.declare_alive("kb")  # a liveliness token during the recording: must not appear
    client.wait_for(["kb", "recorder"], START_S)
    for i in range(n):
        status = m.PlannerStatus(m.Stamp(i), "hanoi", 1, 0, actions_executed=i)
        client.publish(keys.PLANNER_STATUS, status)
        sent.setdefault(status_key, []).append(codec.encode(status))
        query = m.KbQuery(f"q-{i:04d}", min_revision=i)
        reply = client.call(keys.KB_QUERY, query,
                            policy=CallPolicy(deadline_s=CALL_DEADLINE_S, retries=0))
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
    for message in recording.messages():
        payloads.setdefault(message.key, []).append(message.payload)
    return payloads


def wait_on_disk(path: Path, expected: dict[str, int], timeout_s: float) -> Recording:
    """Poll the live file (no footer yet: salvaged) until it holds ``expected``: proves the
    recorder's flush timer puts a quiet stack's last messages on disk."""
    deadline = time.monotonic() + timeout_s
    while True:
        recording = open_recording(path)
        counts = Counter(message.key for message in recording.messages())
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
            lambda c: c.sent.get(keys.KB_QUERY.replies.key(), 0) >= 40, timeout_s=EXIT_S)
        expected = sent_counts(server, client)
    assert expected == {key: len(payloads) for key, payloads in sent.items()}
    on_disk = wait_on_disk(recorder.path, expected, timeout_s=60)
    assert Counter(message.key for message in on_disk.messages()) == expected
    recorder.process.send_signal(signum)
    code = recorder.process.wait(EXIT_S)
    recording = open_recording(recorder.path)
    if signum == signal.SIGKILL:
        assert recording.truncated  # no footer, yet every flushed chunk is there
    else:
        assert code == 0
        assert recorder.lines.get(timeout=EXIT_S) == "eaog recorder stopped\n"
        assert not recording.truncated, recording.note
    assert by_key(recording) == sent  # sent == recorded per key, same bytes, same order
    assert not any(message.key.startswith("eaog/alive/") for message in recording.messages())
    for message in recording.messages():  # the router stamps samples: publish <= receive
        assert message.publish_time_ns <= message.log_time_ns


@BOTH
def test_run_recorder_in_a_thread_announces_and_stops(endpoint: str, tmp_path: Path) -> None:
    """In a thread: ready is called once subscribed; stop closes everything; counts returned."""
    stop = threading.Event()
    ready = threading.Event()
    result: list[dict[str, int]] = []
    path = tmp_path / "thread.mcap"

    def run() -> None:
        result.append(run_recorder(path, client_config(endpoint), stop,
                                   ready=lambda node: ready.set(), flush_interval_s=0.2))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        assert ready.wait(START_S)
        with Node(client_config(endpoint), name="watcher") as watcher:
            watcher.wait_for(["recorder"], START_S)
    finally:
        stop.set()
        thread.join(EXIT_S)
    assert not thread.is_alive()
    assert result == [{}]
    assert list(open_recording(path).messages()) == []


@BOTH
def test_throughput_on_loopback(endpoint: str, tmp_path: Path) -> None:
    """A burst of BLOCK-published messages is recorded in full, in order; prints
    messages/s."""
    n = 3000
    cfg = client_config(endpoint)
    with RecorderNode(tmp_path / "burst.mcap", cfg) as rec, Node(cfg, name="pub") as pub:
        pub.wait_for(["recorder"], START_S)
        key = keys.PLANNER_STATUS.key()
        start = time.perf_counter()
        for i in range(n):
            pub.publish(keys.PLANNER_STATUS, m.PlannerStatus(m.Stamp(i), "hanoi", 1, 0,
                                                             actions_executed=i))
        assert rec.wait_recorded(n, timeout_s=120)
        elapsed = time.perf_counter() - start
        assert rec.counts() == pub.counters().sent == {key: n}
    print(f"{endpoint}: recorded {n} messages in {elapsed:.3f} s: "
          f"{n / elapsed:.0f} messages/s")
    recording = open_recording(tmp_path / "burst.mcap")
    assert [codec.decode(msg.payload, m.PlannerStatus).actions_executed
            for msg in recording.messages()] == list(range(n))


def test_command_line(tmp_path: Path) -> None:
    config, _ = PROGRAM.prepare(["--connect", "tcp/127.0.0.1:9", "-o",
                                 str(tmp_path / "a.mcap"), "--flush-interval", "0.5",
                                 "--compression-mode", "lz4"], announce=False)
    assert config == RecorderConfig(output=tmp_path / "a.mcap", flush_interval_s=0.5,
                                    compression="lz4")
    parser = PROGRAM.parser()
    args = parser.parse_args(["--connect", "tcp/127.0.0.1:9", "-o", str(tmp_path / "a.mcap")])
    assert transport_from_args(parser, args).connect == ("tcp/127.0.0.1:9",)
    (tmp_path / "b.mcap").write_bytes(b"")
    for bad in (["-o", str(tmp_path / "b.mcap")],  # a recording is never overwritten
                ["-o", str(tmp_path / "c.mcap"), "--flush-interval", "0"]):
        with pytest.raises(SystemExit):
            PROGRAM.prepare(bad, announce=False)
    renamed, _ = PROGRAM.prepare(["-o", str(tmp_path / "b.mcap"), "--new-name-if-exists"],
                                 announce=False)
    assert renamed.output == tmp_path / "b.1.mcap"


def test_a_late_recorder_fetches_what_the_publishers_still_hold_once(
        router: RouterProcess, tmp_path: Path) -> None:
    """Published before any recorder ran: a recorder that starts later fetches it from the
    publisher's history; each that continues a recording holding part of it (``earlier``)
    records only the rest and counts the earlier files once, so the files hold each message
    once, numbered by its publisher without a gap."""
    cfg = client_config(router.endpoint)
    statuses = [m.PlannerStatus(m.Stamp(i), "hanoi", 1, 0, actions_executed=i)
                for i in range(30)]
    key = keys.PLANNER_STATUS.key()
    files = [tmp_path / "first.mcap", tmp_path / "first.1.mcap", tmp_path / "first.2.mcap"]
    with Node(cfg, name="pub") as pub:
        for status in statuses[:10]:
            pub.publish(keys.PLANNER_STATUS, status)
        with RecorderNode(files[0], cfg) as first:
            assert first.wait_recorded(10, timeout_s=CALL_DEADLINE_S)
        for status in statuses[10:20]:
            pub.publish(keys.PLANNER_STATUS, status)
        with RecorderNode(files[1], cfg, earlier=files[:1]) as second:
            assert second.wait_recorded(20, timeout_s=CALL_DEADLINE_S)
            assert second.counts() == {key: 10} and second.duplicates == 10
        for status in statuses[20:]:
            pub.publish(keys.PLANNER_STATUS, status)
        with RecorderNode(files[2], cfg, earlier=files[:2]) as third:
            assert third.wait_recorded(30, timeout_s=CALL_DEADLINE_S)
            assert third.counts() == {key: 10} and third.recorded() == 30
            stats = third._stats(m.StatsRequest("s"))
            assert stats.recorded_by_key[key] == 30
    whole = open_recording(files[0])
    assert [p.path.name for p in whole.parts] == [f.name for f in files]
    payloads = [codec.decode(msg.payload, m.PlannerStatus) for msg in whole.messages()]
    assert sorted(payloads, key=lambda s: s.actions_executed) == statuses
    publishers = {msg.publisher for msg in whole.messages()}
    assert len(publishers) == 1 and "" not in publishers
    assert sorted(msg.sequence for msg in whole.messages()) == list(range(30))
    assert whole.gaps() == []


def test_a_restarted_recorder_takes_from_the_outboxes_what_a_dead_publisher_sent_meanwhile(
        router: RouterProcess, tmp_path: Path) -> None:
    """The recorder is down while a publisher sends, and the publisher dies before the
    recorder is back (its history with it): the restarted recorder records those messages
    from the publisher's outbox in the stack's state folder, numbered as they were sent,
    so the recording is whole and proves it."""
    state = tmp_path / "state"
    state.mkdir()
    cfg = client_config(router.endpoint)
    statuses = [m.PlannerStatus(m.Stamp(i), "hanoi", 1, 0, actions_executed=i)
                for i in range(20)]
    files = [tmp_path / "run.mcap", tmp_path / "run.1.mcap"]
    with RecorderNode(files[0], cfg) as first, \
            Node(msgspec.structs.replace(cfg, state_dir=str(state)), name="pub") as pub:
        for status in statuses[:10]:
            pub.publish(keys.PLANNER_STATUS, status)
        assert first.wait_recorded(10, timeout_s=CALL_DEADLINE_S)
        first.close()
        for status in statuses[10:]:
            pub.publish(keys.PLANNER_STATUS, status)
    with RecorderNode(files[1], cfg, earlier=files[:1], outboxes=state) as second:
        assert second.from_outboxes == 10 and second.recorded() == 20
    whole = open_recording(files[0])
    payloads = [codec.decode(msg.payload, m.PlannerStatus) for msg in whole.messages()]
    assert sorted(payloads, key=lambda s: s.actions_executed) == statuses
    assert sorted(msg.sequence for msg in whole.messages()) == list(range(20))
    assert whole.gaps() == [] and len({msg.publisher for msg in whole.messages()}) == 1


def test_a_count_that_comes_up_short_is_made_up_from_the_outboxes(
        router: RouterProcess, tmp_path: Path) -> None:
    """A process killed between counting a message and putting it on the wire wrote it in
    its outbox first: when the stats fence finds the recording short of what was sent, the
    recorder takes it from there, with its publisher's number."""
    from eaog.services.transport.outbox import Outbox, Sent

    state = tmp_path / "state"
    state.mkdir()
    status = m.PlannerStatus(m.Stamp(7), "hanoi", 1, 0, actions_executed=7)
    ghost = Outbox(state, "task_planner")
    ghost.write(Sent(keys.PLANNER_STATUS.key(), 1_000, "dead/5", 0, None, codec.encode(status)))
    ghost.close()
    with RecorderNode(tmp_path / "run.mcap", client_config(router.endpoint),
                      outboxes=state) as recorder:
        stats = recorder._stats(m.StatsRequest("fence", expect_recorded=1, wait_s=0.2))
        assert stats.recorded == 1 and recorder.from_outboxes == 1
        again = recorder._stats(m.StatsRequest("fence-2", expect_recorded=1, wait_s=0.2))
        assert again.recorded == 1  # each message once
    (message,) = open_recording(tmp_path / "run.mcap").messages()
    assert (message.publisher, message.sequence) == ("dead/5", 0)
    assert codec.decode(message.payload, m.PlannerStatus) == status
