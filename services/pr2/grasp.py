"""How a parallel gripper closes on an object (the gap across each shape, the opening with a
margin), and rigid transforms: what the simulator and the skills share. The grasp families
themselves (a ring's rim, a box's or a cylinder's top) live with the skills that use them
(``tmp_interface/skills``), for any gripper the robot file describes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from eaog.protocol.messages import BoxShape, CylinderShape, RingShape, Shape
from eaog.services.pr2.ik import QuatT, Vec3T

#: Pre-grasp (and post-release) tool height above the grasp (m): the fingers clear the object.
PREGRASP_DZ = 0.10
#: Extra opening beyond the wall width when approaching or releasing (m).
OPEN_MARGIN = 0.01

Pose = tuple[Vec3T, QuatT]


def grip_width(shape: Shape) -> float:
    """The fingertip gap that closes on an object: a ring is pinched across its wall, a
    cylinder across its diameter, a box across its narrower side."""
    if isinstance(shape, RingShape):
        return shape.outer_radius - shape.inner_radius
    if isinstance(shape, CylinderShape):
        return 2 * shape.radius
    assert isinstance(shape, BoxShape)
    return 2 * min(shape.half_extents.x, shape.half_extents.y)


def fits_gripper(shape: Shape, max_gap: float) -> bool:
    """A gripper that opens ``max_gap`` (m) opens across ``shape`` where the fingers close,
    with ``OPEN_MARGIN`` to spare (what the object skill picks, and what ``eaog run``
    checks before a start)."""
    return grip_width(shape) + OPEN_MARGIN <= max_gap


def opening_for_wall(wall: float, max_gap: float) -> float:
    """The wall plus a margin, within what the gripper can do (``max_gap``, m)."""
    return min(wall + OPEN_MARGIN, max_gap)


# --- rigid transforms (x, y, z), (x, y, z, w) -------------------------------------------------


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> QuatT:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def rotate(q: Sequence[float], v: Sequence[float]) -> Vec3T:
    x, y, z, _ = quat_multiply(quat_multiply(q, (v[0], v[1], v[2], 0.0)),
                               (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def compose(a: Pose, b: Pose) -> Pose:
    """``a * b``: the pose ``b`` given in frame ``a``, expressed where ``a`` is given."""
    r = rotate(a[1], b[0])
    return (a[0][0] + r[0], a[0][1] + r[1], a[0][2] + r[2]), unit(quat_multiply(a[1], b[1]))


def unit(q: Sequence[float]) -> QuatT:
    """``q`` scaled to norm 1: products of unit quaternions drift off it in the last bits,
    and over a mission's grasps and placements far enough (a component of -1.0000015) for
    the protocol to refuse the pose (``Quat`` components lie in [-1, 1])."""
    norm = math.sqrt(sum(c * c for c in q))
    if norm == 0.0:
        raise ValueError("a zero quaternion is no rotation")
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


def invert(a: Pose) -> Pose:
    q_inv = (-a[1][0], -a[1][1], -a[1][2], a[1][3])
    r = rotate(q_inv, a[0])
    return (-r[0], -r[1], -r[2]), q_inv


def object_in_tool(tool: Pose, obj: Pose) -> Pose:
    """The object's pose in the tool frame (what ``AttachedObject.grasp`` carries)."""
    return compose(invert(tool), obj)
