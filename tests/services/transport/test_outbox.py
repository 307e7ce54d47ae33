"""The outbox: what a process published, kept on disk whole record by whole record, across
a rotation and a kill, for a recorder that was down."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from eaog.services.transport import outbox
from eaog.services.transport.outbox import Outbox, Sent, read_outboxes


def _sent(n: int, size: int = 10) -> Sent:
    return Sent("eaog/kb/update/req", 1_000 + n, "abcd/3", n, b"id-%d" % n, bytes([n % 256]) * size)


def test_records_come_back_whole_in_order_across_a_rotation_and_a_cut_tail(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(outbox, "LIMIT_BYTES", 2_000)
    box = Outbox(tmp_path, "kb")
    sent = [_sent(n, 300) for n in range(12)]
    for item in sent:
        box.write(item)
    box.close()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert len(names) == 2 and names[1] == names[0] + ".old"
    back = list(read_outboxes(tmp_path))
    # The rotated file holds the older part; together they hold at least LIMIT_BYTES.
    assert back == sent[-len(back):] and len(back) >= 6
    assert list(read_outboxes(tmp_path, since_ns=1_009)) == sent[9:]
    with open(box.path, "ab") as cut:  # a record cut short by a kill: dropped
        cut.write(b"\x90\x00\x00\x00" + b"\x00" * 8 + b"\x93\xa1")
    assert list(read_outboxes(tmp_path)) == back


def test_two_outboxes_of_one_name_and_process_stay_apart(tmp_path: Path) -> None:
    first, second = Outbox(tmp_path, "robot"), Outbox(tmp_path, "robot")
    first.write(_sent(1))
    second.write(_sent(2))
    first.close()
    second.close()
    assert first.path != second.path and str(os.getpid()) in first.path.name
    assert sorted(s.sequence for s in read_outboxes(tmp_path)) == [1, 2]
