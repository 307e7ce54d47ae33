"""Deterministic protocol traffic for recorder tests, and the body of the process that the
crash tests kill (run with the spawn start method, so it shares no state with pytest)."""

from __future__ import annotations

import time
from typing import Protocol

from eaog.protocol import codec, keys
from eaog.protocol import messages as m
from eaog.services.recorder import McapRecorder


def _q(i: int, j: int) -> float:
    """A joint-like value that differs per message and per joint, without a random state."""
    return round(((i * 7919 + j * 104729) % 40000) / 10000 - 2.0, 4)


def sample(i: int) -> tuple[str, bytes]:
    """Message ``i`` of the test traffic: real protocol messages on four keys, ~250-450 B."""
    stamp = m.Stamp(1_700_000_000 + i // 1000, (i % 1000) * 1_000_000)
    request_id = f"tp-{i:07d}"
    match i % 4:
        case 0:
            pose = m.Pose(m.Vec3(_q(i, 1), _q(i, 2), _q(i, 3)), m.Quat(0.0, 0.7071, 0.0, 0.7071))
            message: m.PlanRequest | m.PlanResult | m.JointStates | m.PlannerStatus = (
                m.PlanRequest(request_id, "right_arm", [_q(i, j) for j in range(7)],
                              m.PoseGoal(pose), kb_revision=i, seed=i))
            key = keys.PLAN.requests.key(robot="pr2", agent="right_arm")
        case 1:
            trajectory = m.Trajectory([f"r_j{j}" for j in range(3)],
                                      [[_q(i, k + j) for j in range(3)] for k in range(6)])
            message = m.PlanResult(request_id, "right_arm", m.Outcome.SUCCEEDED,
                                   trajectory=trajectory, planning_s=0.008)
            key = keys.PLAN.replies.key(robot="pr2", agent="right_arm")
        case 2:
            message = m.JointStates(stamp, [f"r_joint_{j}" for j in range(7)],
                                    [_q(i, j) for j in range(7)])
            key = keys.JOINT_STATES.key(robot="pr2")
        case _:
            message = m.PlannerStatus(stamp, "hanoi", i % 7, i % 3, hyperarc=f"h{i}",
                                      outcome=m.Outcome.SUCCEEDED, actions_executed=i,
                                      detail=f"revision {i}; " + "ok " * 50)
            key = keys.PLANNER_STATUS.key()
    return key, codec.encode(message)


class Counter(Protocol):
    """A shared integer (``multiprocessing`` ``RawValue("q")``) the parent reads after a kill."""

    value: int


def record_forever(
    path: str,
    written: Counter,
    flushed: Counter,
    chunk_size: int,
    flush_interval_s: float,
    flush_every: int,
    pace_s: float,
) -> None:
    """Record ``sample(0), sample(1), …`` until killed. ``written`` counts messages handed to
    the recorder; ``flushed`` is a count known to be on disk (set after an explicit flush
    every ``flush_every`` messages; 0 disables them)."""
    with McapRecorder(path, chunk_size=chunk_size, flush_interval_s=flush_interval_s) as rec:
        i = 0
        while True:
            key, payload = sample(i)
            rec.record(key, payload, time.time_ns())
            i += 1
            written.value = i
            if flush_every and i % flush_every == 0:
                rec.flush()
                flushed.value = i
            if pace_s:
                time.sleep(pace_s)
