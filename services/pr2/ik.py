"""Inverse kinematics for one PR2 arm with pybullet's damped least squares.

pybullet's IK moves every joint of the body; damping every DOF but the arm's seven with 1e6
keeps the torso, the head, the other arm and the fingers where they are. It also ignores
joint limits and answers with a configuration whatever the residual, so every answer is
wrapped (continuous joints to +-pi), checked against the limits and verified by forward
kinematics before it counts. Random restarts make up for the local solver.

Targets are given in the world frame. Given ``currentPositions``, pybullet takes the target
in the base's frame instead (measured: a world target with the base moved to (1, 1, 90°) is
never reached; the same target in the base frame is, to 1 um), so ``solve`` converts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pybullet as p

from eaog.services.pr2.model import Pr2

Vec3T = tuple[float, float, float]
QuatT = tuple[float, float, float, float]

_ARM_DAMPING = 0.1
_FROZEN_DAMPING = 1e6
_LIMIT_SLACK = 1e-6


def topdown_quat(yaw: float) -> QuatT:
    """The tool orientation whose x axis (the approach direction) points straight down and
    whose fingers close along the horizontal direction ``yaw + pi/2``: a pitch of +pi/2
    followed by a yaw about the world z axis (x, y, z, w)."""
    half = 0.5 * yaw
    s, c = math.sin(math.pi / 4), math.cos(math.pi / 4)
    return (-math.sin(half) * s, math.cos(half) * s, math.sin(half) * c, math.cos(half) * c)


def quat_angle(a: Sequence[float], b: Sequence[float]) -> float:
    """The rotation angle (rad) between two unit quaternions."""
    dot = abs(float(np.dot(a, b)))
    return 2.0 * math.acos(min(1.0, dot))


class ArmIK:
    """IK for ``agent``'s arm on ``robot``, in the robot's own client.

    The other joints are read from the client at every call, so the answer fits the robot as
    it stands there (torso height, the other arm). The arm is put back as it was after each
    call. ``calls`` and ``attempts`` (IK runs, one per seed or restart) count the work done.
    """

    def __init__(self, robot: Pr2, agent: str, seed: int = 0) -> None:
        self.robot = robot
        self.agent = agent
        self.calls = 0
        self.attempts = 0
        self._arm = robot.arm_joints(agent)
        self._tool = robot.tool_link(agent)
        self._index = [robot.movable.index(j) for j in self._arm]
        self._lower, self._upper = robot.limits(agent)
        self._continuous = [robot.is_continuous(j) for j in self._arm]
        self._damping = [_ARM_DAMPING if j in self._arm else _FROZEN_DAMPING
                         for j in robot.movable]
        self._rng = np.random.default_rng(seed)

    @property
    def limits(self) -> tuple[list[float], list[float]]:
        return [float(v) for v in self._lower], [float(v) for v in self._upper]

    def limit_margin(self, q: Sequence[float]) -> float:
        """Smallest distance to a joint limit, as a fraction of the joint's range, over the
        bounded joints (0 = at a limit, 0.5 = centred): solutions near a limit leave no room
        for the moves that follow (a descent, a lift)."""
        margins = [min(v - lo, hi - v) / (hi - lo)
                   for v, lo, hi, cont in zip(q, self._lower, self._upper, self._continuous,
                                              strict=True) if not cont]
        return min(margins) if margins else 0.5

    def fk(self, q: Sequence[float]) -> tuple[Vec3T, QuatT]:
        """The tool pose at ``q`` (leaves the arm at ``q``)."""
        self.robot.set_arm(self.agent, q)
        return self.robot.tool_pose(self.agent)

    def solve(self, position: Sequence[float], quaternion: Sequence[float],
              seeds: Sequence[Sequence[float]] = (), restarts: int = 20,
              check: Callable[[list[float]], bool] | None = None, best_of: int = 1,
              pos_tol: float = 0.01, ang_tol: float = 0.05,
              iterations: int = 100) -> list[float] | None:
        """A joint configuration putting the tool at ``position``/``quaternion``, or None.

        ``seeds`` are tried first, then ``restarts`` uniform random starts. A solution must be
        within the limits, within ``pos_tol`` (m) and ``ang_tol`` (rad) by FK, and pass
        ``check`` (e.g. collision-free). With ``best_of`` > 1 up to that many solutions are
        collected and the one farthest from the joint limits is returned.
        """
        self.calls += 1
        client, body = self.robot.client, self.robot.body
        current = [float(s[0]) for s in p.getJointStates(body, self.robot.movable,
                                                           physicsClientId=client)]
        saved = [current[i] for i in self._index]
        target_pos = [float(v) for v in position]
        target_quat = [float(v) for v in quaternion]
        base_pos, base_quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
        inv_pos, inv_quat = p.invertTransform(base_pos, base_quat)
        local_pos, local_quat = p.multiplyTransforms(inv_pos, inv_quat, target_pos, target_quat)
        starts: list[Sequence[float] | None] = [*seeds, *([None] * restarts)]
        found: list[list[float]] = []
        try:
            for start in starts:
                self.attempts += 1
                if start is None:
                    start = self._rng.uniform(self._lower, self._upper).tolist()
                guess = list(current)
                for i, v in zip(self._index, start, strict=True):
                    guess[i] = float(v)
                answer = p.calculateInverseKinematics(
                    body, self._tool, local_pos, local_quat, jointDamping=self._damping,
                    currentPositions=guess, maxNumIterations=iterations,
                    residualThreshold=1e-6, physicsClientId=client)
                q = self._admissible([float(answer[i]) for i in self._index])
                if q is None:
                    continue
                reached_pos, reached_quat = self.fk(q)
                if (math.dist(reached_pos, target_pos) > pos_tol
                        or quat_angle(reached_quat, target_quat) > ang_tol):
                    continue
                if check is not None and not check(q):
                    continue
                found.append(q)
                if len(found) >= best_of:
                    break
        finally:
            self.robot.set_arm(self.agent, saved)
        return max(found, key=self.limit_margin) if found else None

    def _admissible(self, q: list[float]) -> list[float] | None:
        """``q`` with continuous joints wrapped to +-pi, or None if a joint is out of range."""
        out = []
        for v, lo, hi, cont in zip(q, self._lower, self._upper, self._continuous, strict=True):
            if cont:
                v = (v + math.pi) % (2 * math.pi) - math.pi
            elif not lo - _LIMIT_SLACK <= v <= hi + _LIMIT_SLACK:
                return None
            out.append(min(max(v, float(lo)), float(hi)))
        return out
