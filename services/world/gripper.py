"""The simulated hands: what each arm holds and how, and what holding does to the physics.

A grasp needs the tool frame within ``GRASP_REACH_M`` of the object's surface; the object is
then rigidly attached to the tool frame (carried wherever the tool goes), given a mass,
because Bullet computes no contacts between two static bodies (measured: a massless ring
pushed into the table reports none), and its contacts with the hand that holds it are
filtered out as the grasp itself. Apart from the simulator, which decides when a hand
closes or opens, moves the fingers and answers the request.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import pybullet as p

from eaog.protocol.messages import CylinderShape, ObjectState, RingShape, Shape
from eaog.services.pr2.grasp import grip_width, opening_for_wall
from eaog.services.pr2.model import BASE_AGENT, RobotBody, max_gripper_gap
from eaog.services.world.contact import Contact, Contacts

#: A grasp needs the object's surface this close to the tool frame (m).
GRASP_REACH_M = 0.02

_Transform = tuple[tuple[float, float, float], tuple[float, float, float, float]]


@dataclass(frozen=True)
class Grip:
    """What a hand holds, and where in its tool frame."""

    object_id: str
    tool_to_object: _Transform


def distance_to_shape(point: Sequence[float], shape: Shape) -> float:
    """Distance (m) from a point in the object's frame to the solid (0 inside)."""
    x, y, z = point
    if isinstance(shape, RingShape):
        r = math.hypot(x, y)
        dr = max(shape.inner_radius - r, 0.0, r - shape.outer_radius)
        return math.hypot(dr, max(abs(z) - shape.thickness / 2, 0.0))
    if isinstance(shape, CylinderShape):
        dr = max(math.hypot(x, y) - shape.radius, 0.0)
        return math.hypot(dr, max(abs(z) - shape.height / 2, 0.0))
    he = shape.half_extents
    return math.dist((0.0, 0.0, 0.0), [max(abs(v) - h, 0.0)
                                       for v, h in zip(point, (he.x, he.y, he.z), strict=True)])


class Grippers:
    """The robot's hands in one physics client: the grips, in grasp order (a handover
    briefly has both arms on one object)."""

    def __init__(self, client: int, robot: RobotBody, bodies: Mapping[str, int],
                 objects: Mapping[str, ObjectState], contacts: Contacts) -> None:
        """``contacts``: what judges whether the fingers, opening, hit anything."""
        self.client = client
        self.robot = robot
        self._bodies = bodies
        self._objects = objects
        self._contacts = contacts
        #: What each arm holds, in grasp order.
        self.grips: dict[str, Grip] = {}

    def holding(self, agent: str) -> str | None:
        grip = self.grips.get(agent)
        return grip.object_id if grip else None

    def held(self, oid: str) -> bool:
        """Whether any hand holds ``oid``."""
        return any(g.object_id == oid for g in self.grips.values())

    def held_bodies(self, agent: str) -> set[int]:
        """The bodies that move with ``agent``: its arm's load, for the base every load."""
        carriers = self.grips if agent == BASE_AGENT else (agent,)
        return {self._bodies[self.grips[a].object_id] for a in carriers if a in self.grips}

    def open_gap(self, oid: str) -> float:
        """Approach and release opening for ``oid``: its width plus the clearance. One opening
        for every object would not do: at the widest wall's, the inner fingertip of a hand on
        the smallest ring of a 5-disk tower hits the rod."""
        shape = self._objects[oid].shape
        assert shape is not None
        return opening_for_wall(grip_width(shape), max_gripper_gap(self.robot.model))

    def set_fingers(self, agent: str, gap: float) -> Contact | None:
        """Move the fingers to ``gap``, or leave them where they were if that collides."""
        fingers = self.robot.finger_joints(agent)
        before = [s[0] for s in p.getJointStates(self.robot.body, fingers,
                                                 physicsClientId=self.client)]
        self.robot.set_gripper_gap(agent, gap)
        hit = self._contacts.collision(agent, self.held_bodies(agent))
        if hit is not None:
            self.robot.set_joints(fingers, before)
        return hit

    def preshape(self, agent: str, oid: str, gap: float | None = None) -> Contact | None:
        """Open the fingers for ``oid`` (to ``gap`` if the request says how wide) before
        approaching it, as a grasp controller does."""
        return self.set_fingers(agent, self.open_gap(oid) if gap is None else gap)

    def grasp(self, agent: str, oid: str, slips: Callable[[str], bool]) -> str | None:
        """Close ``agent``'s hand on ``oid`` and hold it where it is in the tool frame; why
        it does not hold, if it does not: out of reach, or it slipped (``slips``: asked only
        of a grasp in reach, as a disturbance plan counts grasps)."""
        body = self._bodies[oid]
        shape = self._objects[oid].shape
        assert shape is not None
        tool = self.robot.tool_pose(agent)
        obj = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        inv_pos, inv_orn = p.invertTransform(*obj)
        local, _ = p.multiplyTransforms(inv_pos, inv_orn, *tool)
        gap = distance_to_shape(local, shape)
        if gap > GRASP_REACH_M:
            return (f"{oid} is {gap * 1e3:.0f} mm from the {agent} tool frame "
                    f"(a grasp needs {GRASP_REACH_M * 1e3:.0f} mm)")
        if slips(oid):
            return (f"the grasp of {oid} slipped: the fingers closed on nothing "
                    "(a disturbance) and stay open")
        inv_pos, inv_orn = p.invertTransform(*tool)
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, *obj)
        self.grips[agent] = Grip(oid, (tuple(rel_pos), tuple(rel_orn)))
        self.robot.set_gripper_gap(agent, grip_width(shape))
        self._hold(agent, body)
        return None

    def let_go(self, agent: str) -> None:
        """``agent`` no longer holds what it held; the object is static again unless the
        other hand still holds it (a handover)."""
        grip = self.grips.pop(agent)
        body = self._bodies[grip.object_id]
        self.allow_gripper(agent, body, allow=True)
        if all(g.object_id != grip.object_id for g in self.grips.values()):
            p.changeDynamics(body, -1, mass=0.0, physicsClientId=self.client)

    def carry(self, agent: str) -> None:
        """Put what ``agent`` holds where its tool is now."""
        grip = self.grips.get(agent)
        if grip is not None:
            tool = self.robot.tool_pose(agent)
            pos, orn = p.multiplyTransforms(*tool, *grip.tool_to_object)
            p.resetBasePositionAndOrientation(self._bodies[grip.object_id], pos, orn,
                                              physicsClientId=self.client)

    def clear(self) -> None:
        """Every hand empty, its contacts with what it held filtered no longer (the bodies'
        masses are the caller's to reset)."""
        for agent, grip in list(self.grips.items()):
            self.allow_gripper(agent, self._bodies[grip.object_id], allow=True)
        self.grips.clear()

    def restore(self, grips: Iterable[tuple[str, str, tuple[float, float, float],
                                            tuple[float, float, float, float]]]) -> None:
        """Hold again what a saved state says each hand held, and how (ValueError naming a
        hand or object this world has not)."""
        for agent, oid, rel_pos, rel_orn in grips:
            if agent not in self.robot.model.arm_agents or oid not in self._bodies:
                raise ValueError(f"a state of another world: {agent} holds {oid!r}")
            self.grips[agent] = Grip(oid, (rel_pos, rel_orn))
            self._hold(agent, self._bodies[oid])

    def allow_gripper(self, agent: str, body: int, allow: bool) -> None:
        """Contacts of a held object with the hand that holds it are the grasp, not a hit."""
        for link in self.robot.gripper_links(agent):
            p.setCollisionFilterPair(self.robot.body, body, link, -1, int(allow),
                                     physicsClientId=self.client)

    def _hold(self, agent: str, body: int) -> None:
        self.allow_gripper(agent, body, allow=False)
        # Held, the object must collide with static bodies too (Bullet skips static pairs).
        p.changeDynamics(body, -1, mass=0.1, physicsClientId=self.client)
