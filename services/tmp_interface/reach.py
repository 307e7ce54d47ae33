"""What every arm skill asks of the robot's geometry: where a tool is, and a collision-free
IK solution for a tool pose, in the world as a hyper-arc leaves it (``PlanState``).

One kinematics client (no collisions: IK and forward kinematics) and one collision world
per arm, mirrored from the KB's objects and set to the planned state before every solve.
The base stands where the state says, so arms reach from wherever a drive left them.
The clients hold state between calls, so each call holds a lock: the next hyper-arc is
grounded in a thread of its own while the robot executes the current one. Forward
kinematics has a client of its own, so that following the executed motions never waits for
an IK solve of the next hyper-arc.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence

import numpy as np
import pybullet as p

from eaog.graphs.robot import RobotModel
from eaog.protocol.messages import FailureReason, KbSnapshot
from eaog.services.failure import Refused
from eaog.services.pr2.collision import ArmChecker
from eaog.services.pr2.grasp import rotate
from eaog.services.pr2.ik import ArmIK
from eaog.services.pr2.model import RobotBody, connect, finger_positions
from eaog.services.tmp_interface.state import (
    Held,
    PlanState,
    Transform,
    other_held,
)


class Reach:
    """IK and forward kinematics of every arm of ``model`` in collision worlds mirrored from
    the KB; the body stands at ``pose`` (where the scene puts the robot: a holonomic base
    then drives from there)."""

    def __init__(self, model: RobotModel, snapshot: KbSnapshot, *, seed: int,
                 ik_restarts: int, tolerance_m: float, transit_clearance_m: float,
                 pose: Sequence[float] = (0.0, 0.0, 0.0), robot_id: str | None = None) -> None:
        """``robot_id``: the robot's id in the scene (default its model's name)."""
        self.model = model
        self.robot_id = robot_id or model.name
        #: Where the base stands at the start (a fixed base: always).
        self.stand = tuple(float(v) for v in pose)
        self.ik_restarts = ik_restarts
        self.tolerance_m = tolerance_m
        self.transit_clearance_m = transit_clearance_m
        self._client = connect()
        self._kin = RobotBody(self._client, model, self_collision=False, pose=self.stand)
        self._fk_client = connect()
        self._fk = RobotBody(self._fk_client, model, self_collision=False, pose=self.stand)
        self._fk_lock = threading.Lock()
        arms = model.arm_agents
        self._ik = {a: ArmIK(self._kin, a, seed=seed + i) for i, a in enumerate(arms)}
        self.joint_names = {a: self._kin.arm_joint_names(a) for a in arms}
        #: Where each arm's shoulder (its first joint) is in the base's frame, at home:
        #: candidates are tried nearest first.
        self._shoulder = {a: _in_base(self._fk, self._fk.arm_joints(a)[0]) for a in arms}
        self._layout: tuple[object, ...] = ()
        self._checkers: dict[str, ArmChecker] = {}
        #: Answers of solves by question (which holds all the solve depends on): grounding
        #: ahead of planning, grounding the next hyper-arc while the robot executes and
        #: grounding in the decided order ask the same questions. Two generations are
        #: kept (``forget``): the hyper-arc's, and those grounded for it during the last.
        self._answers: dict[str, list[float] | Refused] = {}
        self._older: dict[str, list[float] | Refused] = {}
        self._lock = threading.RLock()
        self.mirror(snapshot)

    def close(self) -> None:
        for checker in self._checkers.values():
            checker.close()
        p.disconnect(self._client)
        p.disconnect(self._fk_client)

    def forget(self) -> None:
        """Start a new generation of answers, dropping the one before the last (answers are
        kept to the hyper-arc after the one that asked, so memory stays bounded)."""
        with self._lock:
            self._older, self._answers = self._answers, {}

    def mirror(self, snapshot: KbSnapshot) -> None:
        """Rebuild the collision worlds when the KB's objects (not just their poses) changed,
        e.g. an obstacle newly known; the answers found in the old ones go with them."""
        layout = tuple((o.object_id, o.shape) for o in snapshot.objects if o.shape is not None)
        with self._lock:
            if layout == self._layout:
                return
            for checker in self._checkers.values():
                checker.close()
            self._checkers = {a: ArmChecker(self.model, a, snapshot.objects,
                                            tolerance=self.tolerance_m)
                              for a in self.model.arm_agents}
            self._layout = layout
            self._answers, self._older = {}, {}

    def tool(self, agent: str, q: Sequence[float], base: Sequence[float]) -> Transform:
        """The tool pose of ``agent``'s arm at ``q`` with the base at ``base``."""
        with self._fk_lock:
            if self._fk.base_joints:
                self._fk.set_base(base)
            self._fk.set_arm(agent, q)
            return self._fk.tool_pose(agent)

    def shoulder(self, agent: str, base: Sequence[float]) -> tuple[float, float, float]:
        """Where ``agent``'s shoulder is in the world with the base at ``base``."""
        x, y, yaw = base
        dx, dy, dz = rotate((0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
                            self._shoulder[agent])
        return x + dx, y + dy, dz

    def side(self, agent: str) -> float:
        """The side of the base ``agent``'s shoulder is on: -1 right, +1 left, 0 in the
        middle (within 1 cm of the base's centre line)."""
        y = self._shoulder[agent][1]
        return 0.0 if abs(y) < 0.01 else math.copysign(1.0, y)

    def reach_cost(self, agent: str, position: Sequence[float], base: Sequence[float]
                   ) -> float:
        """Squared distance from the shoulder: nearer targets are easier to reach."""
        sx, sy, sz = self.shoulder(agent, base)
        return (position[0] - sx) ** 2 + (position[1] - sy) ** 2 + (position[2] - sz) ** 2

    def _sync(self, agent: str, state: PlanState, holding: Held | None, gap: float | None
              ) -> tuple[ArmChecker, dict[str, float]]:
        """Make ``agent``'s checker show ``state``, with ``holding`` in its hand; returns it
        and the joints it assumed for the rest of the robot."""
        checker = self._checkers[agent]
        checker.detach()
        checker.set_other_held(other_held(state, agent))
        joints, poses = state.overrides(agent, self.model)
        if gap is not None:
            joints.update(finger_positions(self.model, agent, gap))
        checker.set_joints(joints)
        for oid, pose in poses.items():
            checker.set_object_pose(oid, pose)
        if holding is not None:
            checker.attach_with_transform(holding.object_id, holding.tool_t_object)
        return checker, joints

    def free(self, agent: str, q: Sequence[float], state: PlanState,
             gap: float | None = None) -> bool:
        """Whether ``agent``'s arm at ``q`` (fingers at ``gap``) collides with nothing in
        ``state`` (e.g. a hand opening around an object it has just set down)."""
        with self._lock:
            checker, _ = self._sync(agent, state, None, gap)
            ok = checker.valid(q)
            checker.detach()
            return ok

    def solve(self, agent: str, target: Transform, state: PlanState,
              seeds: Sequence[Sequence[float]] = (), holding: Held | None = None,
              gap: float | None = None, transit: bool = False) -> list[float]:
        """A collision-free configuration of ``agent``'s arm putting its tool at ``target``
        in ``state`` (holding ``holding``, fingers at ``gap``); raises NO_IK. The same
        question (target, seeds, what the checker would see) is answered once."""
        joints_then, poses_then = state.overrides(agent, self.model)
        question = repr((agent, target, [list(s) for s in seeds], holding, gap, transit,
                         sorted(joints_then.items()), sorted(poses_then.items()),
                         other_held(state, agent)))
        with self._lock:
            known = self._answers.get(question, self._older.get(question))
            if known is None:
                try:
                    known = self._solve(agent, target, state, seeds, holding, gap, transit)
                except Refused as refused:
                    known = refused
            self._answers[question] = known
        if isinstance(known, Refused):
            raise known
        return list(known)

    def _solve(self, agent: str, target: Transform, state: PlanState,
               seeds: Sequence[Sequence[float]], holding: Held | None, gap: float | None,
               transit: bool) -> list[float]:
        checker, joints = self._sync(agent, state, holding, gap)
        checker.clearance = self.transit_clearance_m if transit else 0.0
        self._kin.set_joint_positions(joints)
        # A free-space goal is chosen for its room to move; the end of a contact move (a
        # descent, a lift, a withdrawal) is the answer nearest where the move starts.
        near = list(seeds[0]) if seeds and not transit else None
        q = self._ik[agent].solve(target[0], target[1], seeds=[list(s) for s in seeds],
                                  restarts=self.ik_restarts, check=checker.valid, best_of=3,
                                  near=near)
        why = "" if q is not None else self._why_not(agent, target, seeds, checker)
        checker.detach()
        checker.clearance = 0.0
        if q is None:
            raise Refused(FailureReason.NO_IK, f"{agent}: no collision-free IK solution "
                             f"at {np.round(target[0], 3).tolist()}{why}")
        return q

    def _why_not(self, agent: str, target: Transform, seeds: Sequence[Sequence[float]],
                 checker: ArmChecker) -> str:
        """Why no collision-free solution was found, for the refusal: out of reach, or what
        the arm hits where it does reach (a sample pushed against a wall is told apart from
        one pushed out of the arm's reach). Asked only once a question failed."""
        q = self._ik[agent].solve(target[0], target[1], seeds=[list(s) for s in seeds],
                                  restarts=self.ik_restarts)
        if q is None:
            return ": none even ignoring collisions (out of reach)"
        pairs = checker.colliding_pairs(q)
        if not pairs:
            return f": reached only within {checker.clearance * 100:.0f} cm of something"
        hits = ", ".join(f"{a} / {b} ({-d * 1000:.0f} mm)" for a, b, d in pairs[:2])
        return f": where it reaches, {hits}"


def _in_base(robot: RobotBody, link: int) -> tuple[float, float, float]:
    """Where ``link`` is in the frame of ``robot``'s base, as the body stands now."""
    (x, y, z), _ = robot.link_pose(link)
    bx, by, yaw = robot.base
    dx, dy = x - bx, y - by
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * dx + s * dy, -s * dx + c * dy, z)
