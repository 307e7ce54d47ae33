"""The heartbeat: touched while the process works, still once a piece of work is past its
limit, nothing at all without ``$EAOG_HEARTBEAT``."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from eaog.services.transport import heartbeat
from eaog.services.transport.plumbing import Worker

BOUND_S = 20.0


def _touched_after(path: Path, moment: float, timeout_s: float = BOUND_S) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.exists() and path.stat().st_mtime > moment:
            return True
        time.sleep(0.05)
    return False


def test_a_worker_past_its_limit_stops_the_beat_and_says_why(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    beat = tmp_path / "svc.heartbeat"
    monkeypatch.setenv(heartbeat.HEARTBEAT_ENV, str(beat))
    release = threading.Event()
    worker = Worker("svc:eaog/x/req", 4, lambda item: release.wait(BOUND_S), limit_s=0.3)
    end = heartbeat.start_beating("svc")
    try:
        assert _touched_after(beat, time.time() - 1)
        assert worker.overdue() is None
        worker.submit("stuck")
        end_by = time.monotonic() + BOUND_S
        while worker.overdue() is None and time.monotonic() < end_by:
            time.sleep(0.05)
        why = worker.overdue()
        assert why is not None and "svc:eaog/x/req busy with one item" in why
        time.sleep(2 * heartbeat.BEAT_S)  # a beat under way when it went overdue lands
        still_since = time.time()
        time.sleep(4 * heartbeat.BEAT_S)
        assert not _touched_after(beat, still_since, timeout_s=0.1)
        assert (still := heartbeat.still_for(beat)) is not None and still >= 1.5
        assert "eaog svc: hung (svc:eaog/x/req busy" in capsys.readouterr().err
        release.set()  # the item ends: the beat comes back
        assert _touched_after(beat, time.time())
    finally:
        release.set()
        end()
        worker.stop()


def test_nothing_beats_without_the_variable(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(heartbeat.HEARTBEAT_ENV, raising=False)
    end = heartbeat.start_beating("svc")
    end()
    assert list(tmp_path.iterdir()) == []
    assert heartbeat.still_for(tmp_path / "none") is None
