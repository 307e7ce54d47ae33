"""One arm as a serial chain read from the URDF, for inverse kinematics of many starts at once.

pybullet's ``calculateInverseKinematics`` builds the Jacobian of the whole PR2 (30 movable
joints) at every iteration and runs 100 of them per start: 3.8 ms a start, and IK was half
of the TMP Interface's time in a Hanoi mission (py-spy, N=5). The arm is seven revolute
joints from the torso to the tool frame, so the same damped least squares on that chain
alone, vectorised over every start of a solve, costs about as much for twenty starts as
pybullet does for one. Answers are still verified by pybullet's forward kinematics before
they count (``ArmIK``), so a chain read wrong can only make IK fail, never mislead it.

Frames follow the URDF: a link's frame sits at its parent joint, so a chain is the joints'
origins and axes from the ``root`` link (here ``torso_lift_link``) down to the tool link.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

#: A joint value or an array of them.
Angles = TypeVar("Angles", float, np.ndarray)

#: Damping of the least squares (m or rad): large enough to cross singularities (the PR2's
#: wrist, a straight elbow) without stalling, small enough to converge in tens of steps.
DAMPING = 0.05
#: The largest change of any joint in one step (rad): keeps a far start from overshooting.
MAX_STEP_RAD = 0.4
#: A start has converged when the tool is this close to the target (m and rad).
CONVERGED_M = 1e-5
CONVERGED_RAD = 1e-4
#: A start whose error has not shrunk by ``STALL_FACTOR`` in this many steps is given up:
#: a target out of reach (most IK calls of a mission are: a grasp angle on the far side of
#: a ring) stalls within a few steps, and ran all 100 steps before (28 ms a failed solve).
STALL_STEPS = 8
STALL_FACTOR = 0.95


@dataclass(frozen=True)
class ArmChain:
    """The revolute joints between ``root`` and ``tool``: ``origins[i]`` places joint ``i``
    in the frame of the joint before it (fixed joints folded in), ``axes[i]`` is its axis in
    its own frame, and ``tail`` places the tool frame after the last joint."""

    root: str
    tool: str
    joints: tuple[str, ...]
    origins: np.ndarray  # (n, 4, 4)
    axes: np.ndarray  # (n, 3), unit
    tail: np.ndarray  # (4, 4)
    _skew: np.ndarray = field(init=False, repr=False)  # each axis's cross-product matrix
    _skew2: np.ndarray = field(init=False, repr=False)  # ...and its square
    _turned: tuple[bool, ...] = field(init=False, repr=False)  # origins that rotate

    def __post_init__(self) -> None:
        k = np.zeros((len(self.axes), 3, 3))
        x, y, z = self.axes[:, 0], self.axes[:, 1], self.axes[:, 2]
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -z, y, -x
        k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = z, -y, x
        object.__setattr__(self, "_skew", k)
        object.__setattr__(self, "_skew2", k @ k)
        object.__setattr__(self, "_turned", tuple(not np.allclose(o[:3, :3], np.eye(3))
                                                  for o in self.origins))

    @classmethod
    def from_urdf(cls, urdf: Path, root: str, tool: str) -> ArmChain:
        """Walk from ``tool`` up to ``root``; every joint on the way must be revolute,
        continuous or fixed (what an arm of the PR2 is)."""
        by_child = {_link(j, "child"): j for j in ET.parse(urdf).getroot().findall("joint")}
        path: list[ET.Element] = []
        link = tool
        for _ in range(len(by_child) + 1):
            if link == root:
                break
            joint = by_child.get(link)
            if joint is None:
                raise ValueError(f"{urdf.name}: no chain of joints from {root} to {tool}")
            path.append(joint)
            link = _link(joint, "parent")
        else:
            raise ValueError(f"{urdf.name}: the joints above {tool} form a loop")
        names: list[str] = []
        origins: list[np.ndarray] = []
        axes: list[np.ndarray] = []
        pending = np.eye(4)  # fixed joints since the last revolute one
        for joint in reversed(path):
            pending = pending @ _origin(joint)
            kind = joint.get("type")
            if kind == "fixed":
                continue
            if kind not in ("revolute", "continuous"):
                raise ValueError(f"{urdf.name}: joint {joint.get('name')} is {kind}; an arm "
                                 "chain takes revolute, continuous and fixed joints")
            axis_element = joint.find("axis")
            axis = np.array([float(v) for v in (axis_element.get("xyz", "1 0 0")
                                                 if axis_element is not None else "1 0 0"
                                                 ).split()])
            names.append(str(joint.get("name")))
            origins.append(pending)
            axes.append(axis / np.linalg.norm(axis))
            pending = np.eye(4)
        return cls(root, tool, tuple(names), np.array(origins), np.array(axes), pending)

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For starts ``q`` (B, n): each joint's axis (B, n, 3) and position (B, n, 3), and
        the tool's rotation (B, 3, 3) and position (B, 3), in the root's frame."""
        batch, n = q.shape
        s, c = np.sin(q)[:, :, None, None], np.cos(q)[:, :, None, None]
        turns = np.eye(3) + s * self._skew + (1.0 - c) * self._skew2  # Rodrigues (B, n, 3, 3)
        axes = np.empty((batch, n, 3))
        places = np.empty((batch, n, 3))
        rotation = np.broadcast_to(np.eye(3), (batch, 3, 3))
        position = np.zeros((batch, 3))
        for i in range(n):
            position = position + rotation @ self.origins[i, :3, 3]
            if self._turned[i]:
                rotation = rotation @ self.origins[i, :3, :3]
            places[:, i] = position
            axes[:, i] = rotation @ self.axes[i]
            rotation = rotation @ turns[:, i]
        return axes, places, rotation @ self.tail[:3, :3], position + rotation @ self.tail[:3, 3]

    def solve(self, starts: np.ndarray, target: np.ndarray, lower: np.ndarray,
              upper: np.ndarray, continuous: np.ndarray, iterations: int = 100,
              enough: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Damped least squares from every start (B, n) at once toward ``target`` (4, 4, in
        the root's frame), bounded joints held within ``lower``/``upper`` and continuous
        ones wrapped to +-pi, until ``enough`` starts (default all) have converged, every
        other one has stalled, or ``iterations`` steps are spent. Returns the configurations,
        which of them converged, which are still going (neither converged nor stalled: call
        again with those to go on), and the steps taken."""
        q = np.array(starts, dtype=float)
        converged = np.zeros(len(q), dtype=bool)
        enough = len(q) if enough is None else enough
        goal_p, goal_r = target[:3, 3], target[:3, :3]
        damping = DAMPING ** 2 * np.eye(6)
        rows = np.arange(len(q))
        best = np.full(len(q), np.inf)  # each start's smallest error so far...
        since = np.zeros(len(q), dtype=int)  # ...and the steps since it last shrank
        for step_no in range(iterations):
            axes, places, tool_r, tool_p = self.frames(q[rows])
            dp = goal_p - tool_p
            dr = _rotation_vector(goal_r @ np.swapaxes(tool_r, 1, 2))
            dp2, dr2 = np.einsum("bi,bi->b", dp, dp), np.einsum("bi,bi->b", dr, dr)
            done = (dp2 < CONVERGED_M ** 2) & (dr2 < CONVERGED_RAD ** 2)
            converged[rows[done]] = True
            if np.count_nonzero(converged) >= enough:
                return q, converged, _going(len(q), rows[~done]), step_no
            error_norm = dp2 + dr2
            shrank = error_norm < STALL_FACTOR ** 2 * best[rows]
            best[rows] = np.where(shrank, error_norm, best[rows])
            since[rows] = np.where(shrank, 0, since[rows] + 1)
            keep = ~done & (since[rows] <= STALL_STEPS)
            if not keep.any():
                return q, converged, _going(len(q), rows[keep]), step_no
            rows, axes, places, tool_p = rows[keep], axes[keep], places[keep], tool_p[keep]
            error = np.concatenate([dp[keep], dr[keep]], axis=1)  # (b, 6)
            jacobian = np.concatenate([_cross(axes, tool_p[:, None, :] - places), axes],
                                      axis=2)  # (b, n, 6): one row per joint
            jjt = np.einsum("bni,bnj->bij", jacobian, jacobian) + damping
            step = np.einsum("bni,bi->bn", jacobian, np.linalg.solve(jjt, error[:, :, None]
                                                                     )[:, :, 0])
            largest = np.max(np.abs(step), axis=1, keepdims=True)
            step *= np.minimum(1.0, MAX_STEP_RAD / np.maximum(largest, 1e-12))
            moved = q[rows] + step
            q[rows] = np.where(continuous, half_turn(moved), np.clip(moved, lower, upper))
        return q, converged, _going(len(q), rows), iterations


def half_turn(angle: Angles) -> Angles:
    """Angles (a number or an array) moved by whole turns into [-pi, pi): what a continuous
    joint's value, or the difference of two, is worth."""
    turned: Angles = (angle + math.pi) % (2 * math.pi) - math.pi
    return turned


def _going(size: int, rows: np.ndarray) -> np.ndarray:
    out = np.zeros(size, dtype=bool)
    out[rows] = True
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products over the last axis (numpy's ``cross`` is several times slower)."""
    out = np.empty_like(a)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _link(joint: ET.Element, end: str) -> str:
    """The name of the joint's ``parent`` or ``child`` link."""
    element = joint.find(end)
    name = element.get("link") if element is not None else None
    if name is None:
        raise ValueError(f"joint {joint.get('name')} has no {end} link")
    return name


def _origin(joint: ET.Element) -> np.ndarray:
    origin = joint.find("origin")
    xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None
                              else "0 0 0").split()]
    roll, pitch, yaw = (float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None
                                           else "0 0 0").split())
    out = np.eye(4)
    out[:3, :3] = _rpy(roll, pitch, yaw)
    out[:3, 3] = xyz
    return out


def _rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF's fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _rotation_vector(r: np.ndarray) -> np.ndarray:
    """The rotation vectors (axis times angle) of rotations ``r`` (B, 3, 3)."""
    skew = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                     r[:, 1, 0] - r[:, 0, 1]], axis=1)
    cos = np.clip((np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    sin = np.sqrt(np.maximum(1.0 - cos ** 2, 0.0))
    # Near 0 the ratio angle / (2 sin) tends to 1/2; near pi the skew part vanishes and the
    # step still turns the tool (the diagonal's sign would be needed for its exact axis).
    scale = np.where(sin > 1e-6, angle / (2.0 * np.maximum(sin, 1e-12)), 0.5)
    vectors: np.ndarray = skew * scale[:, None]
    return vectors
