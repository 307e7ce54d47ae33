"""The chaos bench's parts: the faults it draws, the schedule that does them to real
processes by signal, and how it tells a clean end of a stack from one that left something."""

from __future__ import annotations

import math
import random
import subprocess
import time
from pathlib import Path

import pytest

from eaog.deploy.bench import chaos, faults, robustness
from eaog.deploy.bench.faults import FaultStep


def test_faults_are_drawn_by_kind_in_turn_within_the_missions_span() -> None:
    """Kinds in turn, one or two recorder kills on top, moments inside the span, holds of
    1-60 s, delays of 0-1 s, processes of the task's stack only; the same seed, the same
    draws."""
    span = 10.0
    processes = set(faults.targets_of("habitat", {"samples": 2, "glassware": 1}))
    plans = [chaos._plan(i, random.Random("x"), "habitat", {"samples": 2, "glassware": 1},
                         span) for i in range(8)]
    assert [kind for kind, _, _ in plans] == [*chaos.KINDS, *chaos.KINDS]
    for kind, steps, delay in plans:
        recorder = [s for s in steps if s.target == chaos.RECORDER]
        assert 1 <= len(recorder) <= 2 and all(s.kind == "kill" for s in recorder)
        assert all(0 < s.at_s < span and s.target in processes for s in steps)
        others = [s for s in steps if s.target != chaos.RECORDER]
        if kind == "delay":
            assert not others and delay is not None
            assert delay[0] in processes and 0.0 <= delay[1] <= 1.0
        else:
            assert delay is None and len(others) == 1
        if kind == "stop":
            assert 1.0 <= others[0].hold_s <= 60.0
        if kind == "router":
            assert others[0].target == "router" and others[0].kind == "kill"
    again = chaos._plan(1, random.Random("x"), "hanoi", {"disks": 4}, span)
    assert again == chaos._plan(1, random.Random("x"), "hanoi", {"disks": 4}, span)


def _state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]


def test_the_schedule_signals_each_process_at_its_moment_and_resumes_a_stopped_one() -> None:
    """A step waits for its decision, its moment and its process's latest pid; a SIGSTOP
    is undone by SIGCONT after its hold; steps not yet due when the mission ends are not
    done."""
    sleepers = [subprocess.Popen(["sleep", "60"]) for _ in range(3)]
    try:
        steps = [FaultStep("kill", "a", after=2, at_s=0.2),
                 FaultStep("stop", "b", after=1, at_s=0.0, hold_s=0.6),
                 FaultStep("kill", "c", after=1, at_s=30.0)]
        schedule = faults._Schedule(steps)
        schedule.started("a", 999_999_999)  # an earlier process of a, since restarted
        schedule.started("a", sleepers[0].pid)
        schedule.started("b", sleepers[1].pid)
        schedule.started("c", sleepers[2].pid)
        schedule.decided()
        end = time.monotonic() + 10
        while _state(sleepers[1].pid) != "T" and time.monotonic() < end:
            time.sleep(0.02)
        assert _state(sleepers[1].pid) == "T" and sleepers[0].poll() is None  # a: decision 2
        schedule.decided()
        assert sleepers[0].wait(10) == -9
        while _state(sleepers[1].pid) == "T" and time.monotonic() < end:
            time.sleep(0.02)
        assert _state(sleepers[1].pid) in "SR"
        schedule.end()
        assert schedule.done == [steps[1], steps[0]] and sleepers[2].poll() is None
    finally:
        for sleeper in sleepers:
            sleeper.kill()
            sleeper.wait()


def test_a_stack_end_is_clean_only_when_every_process_exited_0_and_none_is_left() -> None:
    lines = {"[supervisor] robot stopped (exited with code 0)": None,
             "[supervisor] device_heater stopped (was killed by SIGABRT)": "was killed by "
             "SIGABRT",
             "[supervisor] viewer (pid 12) still running 5 s after SIGINT": None}
    for line, how in lines.items():
        found = faults._ENDED.search(line)
        assert found is not None and found.group(2) in (how, faults._CLEAN_END)
    leader = subprocess.Popen(["sleep", "60"], start_new_session=True)
    try:
        left = faults._left_behind(leader.pid)
        assert len(left) == 1 and left[0].startswith(f"{leader.pid} sleep 60")
    finally:
        leader.kill()
        leader.wait()
    assert faults._left_behind(leader.pid) == []


@pytest.mark.parametrize("lost", [0, 3])
def test_a_mission_is_clean_only_with_nothing_lost(lost: int) -> None:
    figures = faults.MissionFigures("kill", "recorder", True, True, 10.0, 8.0, 1, 0, 0, 100,
                                    100 - lost)
    row = chaos.ChaosRow(0, "hanoi", "kill", "kill recorder", "", figures, 8.0, lost,
                         False, False, 0.0)
    assert chaos._clean(row) == (lost == 0)


def test_the_world_moves_in_the_missions_of_one_kind(tmp_path: Path) -> None:
    """``--move``: besides the slips, a push of one of each task's movable objects after one
    of its first looks, the same plan for a mission and its control; without it, none."""
    from eaog.services.disturb import Move, Slip, load_plan

    plans = chaos._disturbances(tmp_path, 7, 0.05)
    assert set(plans) == {(t, n) for t, _ in chaos.TASKS for n in ("slips", "move 5 cm")}
    for (task, name), path in plans.items():
        plan = load_plan(path)
        assert plan is not None
        (disturbance,) = plan.disturbance
        if name == "slips":
            assert isinstance(disturbance, Slip) and disturbance.p == chaos.SLIP_P
            continue
        assert isinstance(disturbance, Move), disturbance
        assert math.hypot(disturbance.dx, disturbance.dy) == pytest.approx(0.05)
        assert 1 <= disturbance.after <= chaos.MOVE_LOOKS
        params = dict(chaos.TASKS)[task]
        assert disturbance.object in robustness.movable_objects(task, params)
    assert {n for _, n in chaos._disturbances(tmp_path, 7, 0.0)} == {"slips"}
