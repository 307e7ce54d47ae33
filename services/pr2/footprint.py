"""Collision checks of the PR2's base pose: the whole robot, as it stands, against the world.

One pybullet client of its own (DIRECT), mirrored from the knowledge base: objects (bodies
rebuilt only when the set of shapes changes) and the arms' joints, so the footprint is the
robot as it is (arms tucked, or out holding something).
"""

from __future__ import annotations

from collections.abc import Sequence
from types import TracebackType

import pybullet as p

from eaog.protocol.messages import KbSnapshot
from eaog.services.pr2.model import Pr2, connect
from eaog.services.pr2.scene import build_bodies


class BaseChecker:
    def __init__(self, clearance_m: float) -> None:
        self.clearance_m = clearance_m
        self._client = connect()
        self._robot = Pr2(self._client, self_collision=False)
        self._bodies: dict[str, int] = {}
        self._layout: tuple[tuple[str, object], ...] = ()

    def close(self) -> None:
        p.disconnect(self._client)

    def __enter__(self) -> BaseChecker:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()

    def mirror(self, snapshot: KbSnapshot) -> None:
        layout = tuple((o.object_id, o.shape) for o in snapshot.objects if o.shape is not None)
        if layout != self._layout:
            for body in self._bodies.values():
                p.removeBody(body, physicsClientId=self._client)
            self._bodies = build_bodies(self._client, snapshot.objects)
            self._layout = layout
        for obj in snapshot.objects:
            if obj.object_id in self._bodies:
                q, t = obj.pose.orientation, obj.pose.position
                p.resetBasePositionAndOrientation(
                    self._bodies[obj.object_id], (t.x, t.y, t.z), (q.x, q.y, q.z, q.w),
                    physicsClientId=self._client)
        joints = dict(zip(snapshot.robot.joint_names, snapshot.robot.joint_positions,
                          strict=True))
        self._robot.set_joint_positions(joints)

    def in_the_way(self, pose: Sequence[float]) -> str | None:
        """The first object the robot at ``(x, y, yaw)`` comes within the clearance of."""
        self._robot.set_base(pose)
        for object_id, body in self._bodies.items():
            if p.getClosestPoints(self._robot.body, body, self.clearance_m,
                                  physicsClientId=self._client):
                return object_id
        return None
