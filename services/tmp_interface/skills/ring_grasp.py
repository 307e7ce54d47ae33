"""The ring grasp family: where a parallel gripper's tool frame goes to pinch a ring's wall
(a Hanoi disk), pure geometry (no IK, no physics client), for any gripper the robot file
describes (its ``fingertip_reach``).

A rim grasp is top-down (the tool's x axis points down) with the fingers closing radially
across the ring wall at polar angle ``theta`` around the ring's centre: the two fingertips
sit on either side of the wall, so the ring comes up with the hand and never touches the
rod. The tool point is at mid-wall, ``GRASP_DZ`` above the ring's mid-plane; a thin ring is
held higher, so that the fingertips (the gripper's ``fingertip_reach`` below the tool frame)
stay ``TIP_CLEARANCE`` above the ring below it. Candidate angles are the centres of the
ring's flat segments, where the fingers meet two parallel faces.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from eaog.services.pr2.grasp import PREGRASP_DZ, Pose, opening_for_wall
from eaog.services.pr2.ik import topdown_quat

#: Tool frame height above the ring's mid-plane when pinching the wall (m)...
GRASP_DZ = 0.005
#: ...and the room the fingertips (reaching the gripper's ``fingertip_reach`` below the tool
#: frame) keep above the bottom of a thin ring (the top of the ring below) (m).
TIP_CLEARANCE = 0.002


def rim_grasp(center: Sequence[float], disk_outer: float, hole: float, theta: float,
              dz: float = 0.0, clear: tuple[float, float] | None = None) -> Pose:
    """Tool pose pinching the wall of the ring centred at ``center`` (its mid-plane) at polar
    angle ``theta``; ``dz`` raises it (pre-grasp, lift); ``clear``, the ring's thickness and
    the gripper's fingertip reach, raises it enough for the fingertips to clear what is
    below the ring."""
    cx, cy, cz = (float(v) for v in center)
    mid = 0.5 * (hole + disk_outer)
    above = GRASP_DZ if clear is None else max(
        GRASP_DZ, clear[1] + TIP_CLEARANCE - clear[0] / 2)
    position = (cx + mid * math.cos(theta), cy + mid * math.sin(theta), cz + above + dz)
    return position, topdown_quat(theta - math.pi / 2)


def pregrasp(center: Sequence[float], disk_outer: float, hole: float, theta: float) -> Pose:
    return rim_grasp(center, disk_outer, hole, theta, PREGRASP_DZ)


def candidate_thetas(segments: int = 12) -> tuple[float, ...]:
    """Polar angles of the ring segments' centres, in (-pi, pi]."""
    return tuple(math.remainder(2 * math.pi * k / segments, 2 * math.pi)
                 for k in range(segments))


def thetas_toward(center: Sequence[float], point: Sequence[float],
                  segments: int = 12) -> tuple[float, ...]:
    """The candidate angles sorted by how directly they face ``point`` (x, y), e.g. an arm's
    shoulder: the facing side of a ring is the easiest to reach and the least in the way."""
    facing = math.atan2(point[1] - center[1], point[0] - center[0])
    return tuple(sorted(candidate_thetas(segments),
                        key=lambda t: abs(math.remainder(t - facing, 2 * math.pi))))


def wall_width(disk_outer: float, hole: float) -> float:
    return disk_outer - hole


def closed_gap(disk_outer: float, hole: float) -> float:
    """The fingertip gap when pinching the wall."""
    return wall_width(disk_outer, hole)


def open_gap(disk_outer: float, hole: float, max_gap: float) -> float:
    """The fingertip gap for approaching and releasing the ring's wall, with a gripper
    that opens ``max_gap`` at most."""
    return opening_for_wall(wall_width(disk_outer, hole), max_gap)
