"""Pose arithmetic of the grasp module: what every plan request's object poses come from."""

from __future__ import annotations

import math

import pytest

from eaog.services.pr2.grasp import compose, unit
from eaog.services.pr2.scene import pose_from


def test_a_pose_slightly_off_unit_becomes_a_rotation_the_protocol_accepts() -> None:
    """A half turn about z whose norm drifted to 1 + 1.5e-6 made a component of
    -1.0000015: the motion planners refused the plan request it was in (Hanoi N=3 under a
    3 cm push, seed 5) and the mission stood still. Poses are scaled to norm 1 on the way
    into a message, and products of rotations come out unit."""
    drifted = (0.0, 0.0, -1.0000015, 0.0)
    message = pose_from((0.5, 0.0, 0.6), drifted)
    assert message.orientation.z == pytest.approx(-1.0, abs=1e-15)
    assert message.orientation.z >= -1.0
    turned = compose(((0.0, 0.0, 0.0), drifted), ((0.0, 0.0, 0.0), (0.0, 0.0, 0.6, 0.8)))
    assert math.sqrt(sum(c * c for c in turned[1])) == pytest.approx(1.0, abs=1e-15)


def test_a_zero_quaternion_is_refused() -> None:
    with pytest.raises(ValueError, match="zero quaternion"):
        unit((0.0, 0.0, 0.0, 0.0))
