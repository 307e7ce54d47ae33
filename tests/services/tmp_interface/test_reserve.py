"""Space claims between two robots (``reserve``): boxes around a real PR2's links along
planned motions (forward kinematics in pybullet), a claim that waits for a moving robot's
hyper-arc to end, and one refused where a robot stands."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from eaog.protocol.messages import FailureReason, Trajectory
from eaog.services.failure import Refused
from eaog.services.tmp_interface.reserve import (
    Reservations,
    Sweeper,
    merged,
    overlap,
    segments_meet,
)
from eaog.services.tmp_interface.state import Motion
from tests.pr2 import BASE_JOINTS
from tests.support import PR2_MODEL


@pytest.fixture(scope="module")
def sweeper() -> Iterator[Sweeper]:
    s = Sweeper(PR2_MODEL)
    yield s
    s.close()


def _drive(*points: tuple[float, float, float]) -> Motion:
    return Motion("base", list(points[-1]), "drive",
                  trajectory=Trajectory(list(BASE_JOINTS), [list(q) for q in points]))


def _at(x: float, y: float) -> dict[str, float]:
    return dict(zip(BASE_JOINTS, (x, y, 0.0), strict=True))


def test_a_drive_sweeps_the_floor_between_its_ends(sweeper: Sweeper) -> None:
    boxes = sweeper.sweep(_at(0.0, 0.0), [_drive((0.0, 0.0, 0.0), (2.0, 0.0, 0.0))])
    assert len(boxes) % sweeper.links == 0 and len(boxes) >= 2 * sweeper.links
    # A PR2 standing halfway is in the way; one 1.5 m aside is not.
    assert overlap(boxes, sweeper.standing(_at(1.0, 0.0)))
    assert not overlap(boxes, sweeper.standing(_at(1.0, 1.5)))
    # Merged over samples, the boxes still cover every sample's.
    coarse = merged(boxes, sweeper.links)
    assert len(coarse) < len(boxes)
    assert coarse[:, :3].min() <= boxes[:, :3].min() and coarse[:, 3:].max() >= boxes[:, 3:].max()
    # What the hands hold grows their boxes of a sweep (and only theirs); what a standing
    # robot holds is a box of its own.
    held = sweeper.sweep(_at(0.0, 0.0), [_drive((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))], 0.15)
    bare = sweeper.sweep(_at(0.0, 0.0), [_drive((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))])
    grown = np.any(held != bare, axis=1)
    assert 0 < grown.sum() < len(held) / 2
    assert np.all(held[grown, :3] < bare[grown, :3]) and np.all(held[grown, 3:] > bare[grown, 3:])
    load = sweeper.standing(_at(0.0, 0.0), [((0.6, 0.0, 1.0), (0.07, 0.07, 0.25))])
    assert len(load) == sweeper.links + 1 and load[-1, 0] < 0.6 < load[-1, 3]


def test_a_claim_waits_for_a_moving_robot_and_is_refused_where_one_stands(
        sweeper: Sweeper) -> None:
    reservations = Reservations(wait_s=30.0)
    across = sweeper.sweep(_at(0.0, 0.0), [_drive((0.0, 0.0, 0.0), (2.0, 0.0, 0.0))])
    aside = sweeper.sweep(_at(1.0, 2.0), [_drive((1.0, 2.0, 0.0), (1.0, 1.8, 0.0))])
    crossing = sweeper.sweep(_at(1.0, 1.5), [_drive((1.0, 1.5, 0.0), (1.0, -1.5, 0.0))])
    standing_b = {"b": lambda: sweeper.standing(_at(1.0, 2.0))}
    assert reservations.claim("a", across, sweeper.links, standing_b) == 0.0
    # b's small drive far from a's goes at once, beside a's.
    assert reservations.claim("b", aside, sweeper.links, {"a": lambda: np.empty((0, 6))}) == 0
    reservations.release("b")
    # b's drive across a's path waits until a's hyper-arc has ended, and says how long.
    done = threading.Event()
    began = time.monotonic()
    waited: list[float] = []

    def claim_b() -> None:
        waited.append(reservations.claim("b", crossing, sweeper.links,
                                         {"a": lambda: sweeper.standing(_at(2.0, 0.0))}))
        done.set()
    waiter = threading.Thread(target=claim_b)
    waiter.start()
    assert not done.wait(0.5)
    reservations.release("a")
    assert done.wait(10.0) and time.monotonic() - began >= 0.5
    waiter.join(10.0)
    assert reservations.waits == 1
    assert 0.5 <= waited[0] <= time.monotonic() - began
    reservations.release("b")
    # a, standing at its goal: b's crossing passes 2 m from it; a drive back through where b
    # stands now is refused, naming b.
    back = sweeper.sweep(_at(2.0, 0.0), [_drive((2.0, 0.0, 0.0), (0.0, 0.0, 0.0))])
    with pytest.raises(Refused) as refused:
        reservations.claim("a", back, sweeper.links,
                           {"b": lambda: sweeper.standing(_at(1.0, 0.0))})
    assert refused.value.reason is FailureReason.NO_ROOM and refused.value.in_the_way == ("b",)


def test_a_claim_shrinks_as_its_motions_end_and_lets_a_waiting_robot_in(
        sweeper: Sweeper) -> None:
    """a drives across b's path, then far from it: once the first drive has ended, a's claim
    is where it stands and its second drive only, and b's crossing goes before a's
    hyper-arc ends (a claim only ever shrinks: b was let into none of what a still holds)."""
    reservations = Reservations(wait_s=30.0)
    first, second = (_drive((0.0, 0.0, 0.0), (2.0, 0.0, 0.0)),
                     _drive((2.0, 0.0, 0.0), (3.0, 0.0, 0.0)))
    steps = sweeper.sweeps(_at(0.0, 0.0), [first, second])
    assert len(steps) == 2 and all(len(b) % sweeper.links == 0 and len(b) for b in steps)
    reservations.claim("a", np.concatenate(steps), sweeper.links, {})
    crossing = sweeper.sweep(_at(1.0, 1.5), [_drive((1.0, 1.5, 0.0), (1.0, -1.5, 0.0))])
    done = threading.Event()
    waiter = threading.Thread(target=lambda: (
        reservations.claim("b", crossing, sweeper.links, {}), done.set()))
    waiter.start()
    assert not done.wait(0.5)  # a's first drive crosses b's path
    here = steps[0][-sweeper.links:]  # a at (2, 0), 1.5 m past b's path, and beyond
    assert not overlap(crossing, np.concatenate([here, steps[1]]))
    reservations.shrink("a", np.concatenate([here, steps[1]]))
    assert done.wait(10.0)
    waiter.join(10.0)
    assert reservations.waits == 1


def test_a_claim_still_blocked_after_its_wait_is_refused(sweeper: Sweeper) -> None:
    reservations = Reservations(wait_s=0.2)
    drive = sweeper.sweep(_at(0.0, 0.0), [_drive((0.0, 0.0, 0.0), (2.0, 0.0, 0.0))])
    reservations.claim("a", drive, sweeper.links, {})
    with pytest.raises(Refused, match="a still moving") as refused:
        reservations.claim("b", drive, sweeper.links, {})
    assert refused.value.in_the_way == ("a",)


def test_two_moving_robots_meet_link_by_link_as_every_box_against_every_box(
        sweeper: Sweeper) -> None:
    """Between two moving robots the check goes segment by segment, then link by link
    within the segments that overlap: the answer of every box against every box, for
    robots driving side by side 1.4 m apart (apart; a PR2 with its arms at home is 1.2 m
    wide), 0.9 m apart, and across each other."""
    def drive(y: float, x1: float = 0.6, y1: float | None = None) -> np.ndarray:
        end = (x1, y if y1 is None else y1, 0.0)
        return sweeper.sweep(_at(0.0, y), [_drive((0.0, y, 0.0), end)])

    a = drive(0.0)
    for b, meet in ((drive(1.4), False), (drive(0.9), True), (drive(1.4, 0.3, -1.0), True)):
        assert segments_meet(a, sweeper.links, b, sweeper.links) is overlap(a, b) is meet
