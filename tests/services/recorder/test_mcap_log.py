"""The MCAP recorder: exact bytes per key with schemas, counts, and kill -9 crash safety."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from eaog.protocol import codec, keys
from eaog.protocol import messages as m
from eaog.services.recorder import (
    EaogDecoders,
    McapRecorder,
    open_recording,
    recover,
    summarise,
)
from tests.services.recorder.traffic import Counter, record_forever, sample

START_TIMEOUT_S = 30.0  # a spawned interpreter importing eaog on a loaded 2-core machine


def real_messages() -> list[tuple[keys.Channel[Any], str,
                                   m.PlanRequest | m.PlanResult | m.KbQuery | m.Detections]]:
    """Messages as they travel: the channel, the concrete key, the message."""
    pose = m.Pose(m.Vec3(0.6, -0.45, 0.8))
    return [
        (keys.PLAN.requests, keys.PLAN.requests.key(robot="pr2", agent="right_arm"),
         m.PlanRequest("r1", "right_arm", [0.0] * 7, m.PoseGoal(pose), seed=3)),
        (keys.PLAN.requests, keys.PLAN.requests.key(robot="pr2", agent="left_arm"),
         m.PlanRequest("r2", "left_arm", [0.1] * 7, m.JointGoal([0.2] * 7))),
        (keys.PLAN.replies, keys.PLAN.replies.key(robot="pr2", agent="right_arm"),
         m.PlanResult("r1", "right_arm", m.Outcome.INFEASIBLE, m.FailureReason.NO_IK)),
        (keys.KB_QUERY.requests, keys.KB_QUERY.requests.key(), m.KbQuery("q1", min_revision=4)),
        (keys.KB_DETECT.requests, keys.KB_DETECT.requests.key(),
         m.Detections(m.Stamp(5, 6), "head", [m.Detection("disk1", "ring", pose,
                                                            m.Vec3(0.1, 0.1, 0.02), 0.004)])),
    ]


def test_round_trip_keeps_bytes_and_gives_each_key_a_typed_channel(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    sent = [(key, codec.encode(msg)) for _, key, msg in real_messages()]
    with McapRecorder(path) as rec:
        for t, (key, payload) in enumerate(sent):
            rec.record(key, payload, log_time_ns=1_000 + t, publish_time_ns=500 + t)
    recording = open_recording(path)

    assert not recording.truncated
    assert [(msg.key, msg.payload) for msg in list(recording.messages())] == sent
    assert [(msg.log_time_ns, msg.publish_time_ns) for msg in list(recording.messages())] == [
        (1_000 + t, 500 + t) for t in range(len(sent))]
    by_topic = {info.topic: info for info in recording.channels}
    assert set(by_topic) == {key for key, _ in sent}
    for channel, key, msg in real_messages():
        info = by_topic[key]
        assert (info.schema_name, info.count) == (type(msg).__name__, 1)
        # Each MCAP channel names its key-table channel.
        assert dict(info.metadata) == {"eaog.key": channel.name,
                                       "eaog.pattern": channel.pattern.value}
        assert (info.message_encoding, info.schema_encoding) == ("json", "jsonschema")
        schema = json.loads(info.schema_data)
        assert schema["type"] == "object" and "properties" in schema
    decoded = list(recording.decoded())
    assert [(d.key, d.channel, d.message) for d in decoded] == [
        (key, channel, msg) for channel, key, msg in real_messages()]
    assert [d.log_time_ns for d in decoded] == [1_000 + t for t in range(len(sent))]
    assert recording.invalid == {}
    assert (recording.total, recording.start_ns, recording.end_ns) == (
        len(sent), 1_000, 1_000 + len(sent) - 1)  # from the summary, no message read


def test_file_opens_with_plain_mcap_reader_and_schemas_are_shared(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        for t, (_, key, msg) in enumerate(real_messages()):
            rec.record(key, codec.encode(msg), t)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(real_messages())
        # Two plan_req keys, one PlanRequest schema.
        assert sorted(s.name for s in summary.schemas.values()) == [
            "Detections", "KbQuery", "PlanRequest", "PlanResult"]
        assert "eaog-recorder" in reader.get_header().library
        metadata = {md.name: md.metadata for md in reader.iter_metadata()}
    assert metadata["eaog"]["recorder"] == "eaog" and metadata["eaog"]["started_at_ns"]
    # Its user's only, whatever the umask lets others have.
    old = os.umask(0o002)
    try:
        with McapRecorder(tmp_path / "open.mcap"):
            pass
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o600
    assert (tmp_path / "open.mcap").stat().st_mode & 0o777 == 0o600


def test_key_outside_the_table_is_recorded_without_schema(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        rec.record("eaog/experimental/thing", b'{"free": "form"}', 10)
        rec.record("eaog/experimental/thing", b"not even json", 11)
        rec.record(keys.KB_QUERY.requests.key(), codec.encode(m.KbQuery("q")), 12)
    recording = open_recording(path)
    info = next(c for c in recording.channels if c.topic == "eaog/experimental/thing")
    assert (info.schema_name, info.schema_data, info.count) == ("", b"", 2)
    assert [msg.payload for msg in list(recording.messages())][:2] == [b'{"free": "form"}',
                                                              b"not even json"]
    decoded = list(recording.decoded())  # keys outside the table are passed over
    assert recording.invalid == {}
    assert [(d.key, d.channel) for d in decoded] == [
        ("eaog/kb/query/req", keys.KB_QUERY.requests)]
    with open(path, "rb") as f:
        channels = make_reader(f).get_summary().channels.values()  # type: ignore[union-attr]
        assert {c.topic: c.schema_id for c in channels}["eaog/experimental/thing"] == 0
    assert "(no schema)" in summarise(recording)


def test_undecodable_payload_on_a_known_key_is_counted_not_raised(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        rec.record(keys.KB_QUERY.requests.key(), b'{"type": "kb_query"}', 1)  # no request_id
    recording = open_recording(path)
    assert list(recording.decoded()) == []
    assert recording.invalid == {"eaog/kb/query/req": 1}


def test_counts_equal_sent_from_several_threads(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    per_thread = 2_000
    thread_keys = [keys.STATS.replies.key(service=f"svc{n}") for n in range(4)]
    payload = codec.encode(m.NodeStats("s-1", "svc", pid=1, sent=2, received=3))
    with McapRecorder(path, chunk_size=8 * 1024) as rec:
        def send(key: str) -> None:
            for _ in range(per_thread):
                rec.record(key, payload, time.time_ns())

        threads = [threading.Thread(target=send, args=(key,)) for key in thread_keys]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60)
        assert rec.counts() == dict.fromkeys(thread_keys, per_thread)
        assert rec.total == 4 * per_thread
    recording = open_recording(path)
    assert {c.topic: c.count for c in recording.channels} == dict.fromkeys(thread_keys,
                                                                          per_thread)
    times = [msg.log_time_ns for msg in list(recording.messages())]
    assert times == sorted(times)


def test_misuse_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path)
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        rec.record("eaog/x", b"{}", 1)
    with pytest.raises(FileExistsError):
        McapRecorder(path)
    with McapRecorder(tmp_path / "b.mcap") as other, pytest.raises(ValueError, match="uint64"):
        other.record("eaog/x", b"{}", -1)
    (tmp_path / "not.mcap").write_bytes(b"hello world, not mcap")
    with pytest.raises(Exception, match="not an MCAP file"):
        open_recording(tmp_path / "not.mcap")


def test_salvage_at_every_cut_point_returns_a_prefix(tmp_path: Path) -> None:
    """Whatever byte a crash stops the file at, reading gives a prefix and never raises."""
    path = tmp_path / "full.mcap"
    sent = [sample(i) for i in range(120)]
    with McapRecorder(path, chunk_size=2 * 1024) as rec:
        for t, (key, payload) in enumerate(sent):
            rec.record(key, payload, t)
    data = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    seen_counts = set()
    for cut in range(0, len(data) - 1, 53):
        cut_path.write_bytes(data[:cut])
        recording = open_recording(cut_path)
        assert recording.truncated and "cut short" in recording.note
        got = [(msg.key, msg.payload) for msg in list(recording.messages())]
        assert got == sent[: len(got)]
        seen_counts.add(len(got))
    assert len(seen_counts) > 10 and max(seen_counts) >= 100


# --- kill -9 --------------------------------------------------------------------------------


@pytest.fixture
def spawn() -> Iterator[Callable[..., tuple[BaseProcess, Counter, Counter]]]:
    """Start ``record_forever`` in a spawned process; the fixture kills what is left."""
    ctx = mp.get_context("spawn")
    started: list[BaseProcess] = []

    def start(path: Path, **kwargs: Any) -> tuple[BaseProcess, Counter, Counter]:
        written, flushed = ctx.RawValue("q", 0), ctx.RawValue("q", 0)
        proc = ctx.Process(target=record_forever, args=(str(path), written, flushed),
                           kwargs=kwargs, daemon=True)
        proc.start()
        started.append(proc)
        return proc, written, flushed

    yield start
    for proc in started:
        if proc.is_alive():
            proc.kill()
        proc.join(timeout=10)
        proc.close()


def wait_for_size(path: Path, proc: BaseProcess, size: int) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while not (path.exists() and path.stat().st_size > size):
        assert proc.is_alive(), f"recording process exited with {proc.exitcode}"
        assert time.monotonic() < deadline, f"{path} did not grow past {size} bytes"
        time.sleep(0.02)


def wait_for_more(written: Counter, proc: BaseProcess, more: int) -> None:
    """Let ``more`` messages pass after the file grew, so the kill lands between flushes (the
    file grows exactly when a chunk is written: killing then would lose nothing)."""
    target = written.value + more
    deadline = time.monotonic() + START_TIMEOUT_S
    while written.value < target:
        assert proc.is_alive(), f"recording process exited with {proc.exitcode}"
        assert time.monotonic() < deadline, f"fewer than {more} more messages were written"
        time.sleep(0.005)


def kill(proc: BaseProcess) -> None:
    assert proc.pid is not None
    os.kill(proc.pid, signal.SIGKILL)
    proc.join(timeout=10)
    assert proc.exitcode == -signal.SIGKILL


def test_kill_9_leaves_a_readable_prefix_and_recover_makes_it_whole(
    tmp_path: Path, spawn: Callable[..., tuple[BaseProcess, Counter, Counter]]
) -> None:
    path = tmp_path / "killed.mcap"
    proc, written, flushed = spawn(path, chunk_size=64 * 1024, flush_interval_s=1.0,
                                   flush_every=500, pace_s=0.0)
    wait_for_size(path, proc, 160 * 1024)  # well past a few compressed 64 KiB chunks
    wait_for_more(written, proc, 250)
    kill(proc)
    n_written, n_flushed = written.value, flushed.value

    recording = open_recording(path)
    assert recording.truncated
    assert "cut short" in recording.note and "cut short" in summarise(recording)
    got = [(msg.key, msg.payload) for msg in list(recording.messages())]
    assert n_flushed <= len(got) <= n_written + 1  # +1: killed between record and count
    assert got == [sample(i) for i in range(len(got))]
    times = [msg.log_time_ns for msg in list(recording.messages())]
    assert times == sorted(times)
    print(f"written {n_written}, flushed {n_flushed}, salvaged {len(got)}")

    fixed = tmp_path / "fixed.mcap"
    assert recover(path, fixed) == len(got)
    with open(fixed, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(got)
    again = open_recording(fixed)
    assert not again.truncated
    assert list(again.messages()) == list(recording.messages())
    assert {c.topic: c.schema_name for c in again.channels} == {
        c.topic: c.schema_name for c in recording.channels}
    assert "eaog.recovered" in again.metadata and "cut short" not in summarise(again)


def test_kill_9_loses_at_most_about_one_flush_interval(
    tmp_path: Path, spawn: Callable[..., tuple[BaseProcess, Counter, Counter]]
) -> None:
    """Chunks too big to fill by size: only the timer in record() puts messages on disk, and
    each time it does, it writes every message recorded before."""
    path = tmp_path / "killed.mcap"
    interval_s, chunk_size = 0.1, 8 * 1024 * 1024
    proc, written, _ = spawn(path, chunk_size=chunk_size, flush_interval_s=interval_s,
                             flush_every=0, pace_s=0.001)
    wait_for_size(path, proc, 24 * 1024)
    # The file grows again only by a later timer flush, which holds all of these.
    recorded_before, size_then = written.value, path.stat().st_size
    wait_for_size(path, proc, size_then)
    wait_for_more(written, proc, 50)  # about half an interval at ~1 kHz
    killed_at = time.time_ns()
    kill(proc)

    recording = open_recording(path)
    assert recording.truncated and recording.end_ns is not None
    assert written.value * 500 < chunk_size  # so no chunk was closed by size
    got = [(msg.key, msg.payload) for msg in list(recording.messages())]
    assert got == [sample(i) for i in range(len(got))]
    newest_age_s = (killed_at - recording.end_ns) / 1e9
    print(f"written {written.value}, salvaged {len(got)}, newest {newest_age_s:.3f} s old")
    assert len(got) >= recorded_before


def test_the_mcap_librarys_own_reader_decodes_eaog_recordings(tmp_path: Path) -> None:
    """EaogDecoders is an mcap DecoderFactory: iter_decoded_messages gives protocol types;
    a channel outside the table is left to other factories (none here: mcap says so)."""
    from mcap.exceptions import DecoderNotFoundError

    path = tmp_path / "run.mcap"
    sent = [(keys.KB_QUERY.requests.key(), m.KbQuery("q1", min_revision=4)),
            (keys.PLANNER_STATUS.key(), m.PlannerStatus(m.Stamp(1), "hanoi", 1, 0))]
    with McapRecorder(path) as rec:
        for t, (key, message) in enumerate(sent):
            rec.record(key, codec.encode(message), 10 + t)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[EaogDecoders()])
        got = [(c.topic, value) for _, c, _, value in reader.iter_decoded_messages()]
    assert got == sent
    with McapRecorder(tmp_path / "other.mcap") as rec:
        rec.record("eaog/experimental/thing", b"{}", 1)
    with open(tmp_path / "other.mcap", "rb") as f, pytest.raises(DecoderNotFoundError):
        list(make_reader(f, decoder_factories=[EaogDecoders()]).iter_decoded_messages())


def test_messages_stream_and_filter_by_topic_and_channel(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with McapRecorder(path) as rec:
        for t in range(50):
            rec.record(keys.KB_QUERY.requests.key(), codec.encode(m.KbQuery(f"q{t}")), 10 + t)
            rec.record(keys.PLANNER_STATUS.key(),
                       codec.encode(m.PlannerStatus(m.Stamp(t), "hanoi", 1, 0)), 10 + t)
    recording = open_recording(path)
    stream = recording.messages([keys.PLANNER_STATUS.key()])
    first = next(stream)  # a generator: one message at a time
    assert first.key == keys.PLANNER_STATUS.key() and len(list(stream)) == 49
    queries = [d.message for d in recording.decoded([keys.KB_QUERY.requests])]
    assert [q.request_id for q in queries] == [f"q{t}" for t in range(50)]
    assert list(recording.messages([])) == []


def test_gaps_in_a_publishers_sequence_are_named_and_survive_recover(tmp_path: Path) -> None:
    """Each publisher's messages go on a channel of their own, numbered as it numbered them:
    a reader names what is missing (before the first too), per key and publisher, and a
    recovered file keeps channels and numbers as they were."""
    key = keys.PLANNER_STATUS.key()
    other = keys.KB_SNAPSHOT.key()
    path = tmp_path / "gaps.mcap"
    with McapRecorder(path) as rec:
        for n in (0, 1, 2, 5, 6):
            rec.record(key, b"{}", 10 + n, origin=("aaaa/1", n))
        for n in (2, 3):
            rec.record(key, b"{}", 30 + n, origin=("bbbb/7", n))
        rec.record(other, b"{}", 40, origin=("aaaa/2", 0))
        rec.record(other, b"{}", 41)  # in process: no publisher, nothing to prove
    recording = open_recording(path)
    assert [(c.topic, c.count) for c in sorted(recording.channels, key=lambda c: c.topic)] \
        == [(other, 2), (key, 7)]
    gaps = recording.gaps()
    assert [(g.publisher, g.first, g.last, g.missing) for g in gaps] == [
        ("aaaa/1", 3, 4, 2), ("bbbb/7", 0, 1, 2)]
    text = summarise(recording)
    assert "MISSING: 4 messages in 2 gaps" in text and "aaaa/1: numbers 3-4" in text
    again = tmp_path / "again.mcap"
    assert recover(path, again) == 9
    assert open_recording(again).gaps() == gaps
    assert sorted((msg.publisher, msg.sequence) for msg in open_recording(again).messages()) \
        == sorted((msg.publisher, msg.sequence) for msg in recording.messages())
