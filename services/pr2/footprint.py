"""Collision checks of a robot's base pose: the whole robot, as it stands, against the world.

One pybullet client of its own (DIRECT), mirrored from the knowledge base: objects (bodies
rebuilt only when the set of shapes changes) and the arms' joints, so the footprint is the
robot as it is (arms tucked, or out holding something). A planning request may say how the
world differs from the KB when the drive starts (``scenario``): arm joints, object poses,
and objects the hands carry, which move with the base and must keep clear of the world
too (their contact with the hand holding them is the grasp, not a collision).

A check asks the exact distance (``getClosestPoints``) only of the objects that can be that
close: those whose bounding box comes within the robot's reach (the farthest any of its
links, or what it carries, extends from the base's centre) plus the clearance. Measured on
the Habitat lab: 0.28 ms a check against every object, most of it those calls.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from types import TracebackType

import pybullet as p

from eaog.graphs.robot import RobotModel
from eaog.protocol.messages import KbSnapshot, Pose
from eaog.services.pr2.model import RobotBody, connect
from eaog.services.pr2.others import OtherRobot, OtherRobots
from eaog.services.pr2.scene import build_bodies, pose_tuple

_Transform = tuple[tuple[float, float, float], tuple[float, float, float, float]]
#: How ``BaseChecker.in_the_way`` names another robot: ``robot ID:LINK``.
OTHER_ROBOT = "robot "


class BaseChecker:
    def __init__(self, model: RobotModel, clearance_m: float,
                 others: Mapping[str, OtherRobot] | None = None) -> None:
        """``others``: the world's other robots, which the robot keeps ``clearance_m`` from
        as it keeps it from objects (``mirror`` places them as the KB measured them)."""
        self.clearance_m = clearance_m
        self._client = connect()
        self._robot = RobotBody(self._client, model, self_collision=False)
        self._others = OtherRobots(self._client, others or {})
        self._bodies: dict[str, int] = {}
        self._layout: tuple[tuple[str, object], ...] = ()
        #: Bodies carried with the base, and their poses in the base's frame.
        self._carried: dict[int, _Transform] = {}
        #: The broad phase: how far the robot reaches from its centre, and each object's
        #: box on the floor plane (centre, half sizes); None until the world next changes.
        self._broad: tuple[float, dict[int, tuple[float, float, float, float]]] | None = None

    def close(self) -> None:
        p.disconnect(self._client)

    def __enter__(self) -> BaseChecker:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()

    def mirror(self, snapshot: KbSnapshot, robot: str) -> None:
        """The KB's objects, and robot ``robot``'s joints as it stands."""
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
        self._robot.set_joint_positions(snapshot.joints(robot))
        self._others.place({rid: snapshot.joints(rid) for rid in self._others.bodies})
        self._broad = None

    def has_joint(self, name: str) -> bool:
        return self._robot.has_joint(name)

    def unknown(self, object_ids: Sequence[str]) -> list[str]:
        return sorted(o for o in object_ids if o not in self._bodies)

    @contextmanager
    def scenario(self, joints: Mapping[str, float], poses: Mapping[str, Pose],
                 carried: Mapping[str, Pose]) -> Iterator[None]:
        """The world as a drive starts in it (see the module docstring), restored on exit."""
        client = self._client
        touched = {*poses, *carried}
        saved_poses = {oid: p.getBasePositionAndOrientation(self._bodies[oid],
                                                            physicsClientId=client)
                       for oid in touched}
        saved_joints = self._robot.get_joint_positions(
            [n for n in joints if self._robot.has_joint(n)])
        try:
            for oid, pose in poses.items():
                position, orientation = pose_tuple(pose)
                p.resetBasePositionAndOrientation(self._bodies[oid], position, orientation,
                                                  physicsClientId=client)
            self._robot.set_joint_positions(joints)
            self._carried = {self._bodies[oid]: pose_tuple(pose) for oid, pose in carried.items()}
            self._broad = None
            yield
        finally:
            self._carried = {}
            self._broad = None
            self._robot.set_joint_positions(saved_joints)
            for oid, (position, orientation) in saved_poses.items():
                p.resetBasePositionAndOrientation(self._bodies[oid], position, orientation,
                                                  physicsClientId=client)

    def _broad_phase(self) -> tuple[float, dict[int, tuple[float, float, float, float]]]:
        """The robot's reach (with its arms and loads as they are now) and the objects'
        boxes, measured once per world (see the module docstring)."""
        if self._broad is not None:
            return self._broad
        client, robot = self._client, self._robot
        saved = robot.base
        robot.set_base((0.0, 0.0, 0.0))
        reach = 0.0
        for link in range(-1, robot.num_joints):
            lo, hi = p.getAABB(robot.body, link, physicsClientId=client)
            reach = max(reach, *(math.hypot(x, y) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])))
        for (x, y, _), _ in self._carried.values():
            reach = max(reach, math.hypot(x, y) + 0.15)  # a held object is smaller than 15 cm
        robot.set_base(saved)
        boxes = {}
        for body in self._bodies.values():
            if body in self._carried:
                continue
            lo, hi = p.getAABB(body, -1, physicsClientId=client)
            boxes[body] = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (hi[0] - lo[0]) / 2,
                           (hi[1] - lo[1]) / 2)
        self._broad = (reach, boxes)
        return self._broad

    def in_the_way(self, pose: Sequence[float]) -> str | None:
        """The first object the robot at ``(x, y, yaw)``, or what it carries, comes within
        the clearance of."""
        client = self._client
        reach, boxes = self._broad_phase()
        self._robot.set_base(pose)
        if self._carried:
            x, y, yaw = pose
            base = ((x, y, 0.0), p.getQuaternionFromEuler((0.0, 0.0, yaw)))
            for body, (position, orientation) in self._carried.items():
                p.resetBasePositionAndOrientation(
                    body, *p.multiplyTransforms(*base, position, orientation),
                    physicsClientId=client)
        near = reach + self.clearance_m
        for object_id, body in self._bodies.items():
            if body in self._carried:
                continue
            cx, cy, hx, hy = boxes[body]
            if max(abs(pose[0] - cx) - hx, 0.0) ** 2 + max(abs(pose[1] - cy) - hy, 0.0) ** 2 \
                    > near * near:
                continue
            if p.getClosestPoints(self._robot.body, body, self.clearance_m,
                                  physicsClientId=client):
                return object_id
            for held in self._carried:
                if p.getClosestPoints(held, body, self.clearance_m, physicsClientId=client):
                    return f"{object_id} (with a carried object)"
        if self._others.bodies:
            other = self._others.near(self._robot.body, self.clearance_m,
                                      around=(pose[0], pose[1], reach))
            if other is not None:
                return f"{OTHER_ROBOT}{other}"
            for held in self._carried:  # within the reach, which counts what is carried
                other = self._others.near(held, self.clearance_m,
                                          around=(pose[0], pose[1], reach))
                if other is not None:
                    return f"{OTHER_ROBOT}{other} (with a carried object)"
        return None
