"""Collision checking for one robot arm in its own pybullet DIRECT client, mirrored from a
knowledge-base snapshot (never from the simulator's ground truth).

Why it is built this way (measured in the geometry prototype):
- one ``performCollisionDetection`` + ``getContactPoints`` per configuration is the fastest
  correct check (~36 us): the SRDF's link pairs are filtered out, and collision groups keep
  pybullet from testing pairs that cannot change while this arm moves. The links that move
  with the arm, and an object the arm holds, are group 1 (mask 3: they meet everything);
  the rest of the robot and every obstacle are group 2 (mask 1: they meet only group 1).
- a contact counts only if it penetrates more than ``tolerance`` (1 mm), so touching (a ring
  resting on the one below, fingertips on a wall) is not a collision.
- a held object follows the tool (``resetBasePositionAndOrientation`` at tool * T) and its
  pairs with the holding gripper's links are filtered. During a handover another arm may
  hold an object too: its pairs with the other grippers' links are filtered as well.

pybullet's ``setCollisionFilterPair(..., 1)`` *forces* a pair on whatever the groups say, so
filters are never "re-enabled" blindly: each pair is set to what the groups would decide.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import TracebackType

import pybullet as p

from eaog.graphs.robot import RobotModel
from eaog.protocol.messages import ObjectState, Pose
from eaog.services.pr2.grasp import compose, invert
from eaog.services.pr2.model import RobotBody, connect, disable_srdf_pairs
from eaog.services.pr2.others import OtherRobot, OtherRobots
from eaog.services.pr2.scene import build_bodies, pose_tuple

PoseT = tuple[tuple[float, float, float], tuple[float, float, float, float]]
PoseLike = Pose | PoseT

_MOVING_GROUP, _MOVING_MASK = 1, 3
_STATIC_GROUP, _STATIC_MASK = 2, 1


def _as_tuple(pose: PoseLike) -> PoseT:
    if isinstance(pose, Pose):
        return pose_tuple(pose)
    (x, y, z), (qx, qy, qz, qw) = pose
    return (float(x), float(y), float(z)), (float(qx), float(qy), float(qz), float(qw))


class ArmChecker:
    """Is ``agent``'s arm of ``model`` at ``q`` free of collisions with itself, the rest of
    the robot and the world? ``objects`` are a KB snapshot's objects; ``joints`` set the
    rest of the robot (torso, the other arms and their fingers); ``others`` the world's
    other robots (``set_other_robots`` moves them). ``checks`` counts calls to ``valid``."""

    def __init__(self, model: RobotModel, agent: str, objects: Sequence[ObjectState],
                 joints: Mapping[str, float] | None = None, tolerance: float = 1e-3,
                 others: Mapping[str, OtherRobot] | None = None) -> None:
        if agent not in model.arm_agents:
            raise ValueError(f"{agent!r} is not an arm of the {model.name} "
                             f"({', '.join(model.arm_agents)})")
        self.model = model
        self.agent = agent
        #: The robot's other arms (none for a one-arm robot).
        self.others = tuple(a for a in model.arm_agents if a != agent)
        self.tolerance = tolerance
        #: Distance (m) to keep from an object the other arm holds, and from ``keep_clear``
        #: (objects whose poses are known only to a few millimetres), in motions that ask.
        self.clearance = 0.0
        #: Distance (m) the held object keeps from every other object, in motions that ask,
        #: but those it touches where the motion starts (what it stands on, as it is lifted).
        self.held_clearance = 0.0
        self.held_touching: frozenset[int] = frozenset()
        self.keep_clear: frozenset[str] = frozenset()
        self.checks = 0
        self.client = connect()
        try:
            self.robot = RobotBody(self.client, model, self_collision=True)
            disable_srdf_pairs(self.robot)
            self.bodies: dict[str, int] = build_bodies(self.client, objects)
            self.robots = OtherRobots(self.client, others or {}, _STATIC_GROUP, _STATIC_MASK)
        except Exception:
            p.disconnect(physicsClientId=self.client)
            raise
        self._object_of = {body: oid for oid, body in self.bodies.items()}
        self._arm = self.robot.arm_joints(agent)
        self._tool = self.robot.tool_link(agent)
        self.moving: list[int] = self.robot.descendants(self._arm[0])
        moving = set(self.moving)
        body, client = self.robot.body, self.client
        for link in range(-1, self.robot.num_joints):
            group, mask = ((_MOVING_GROUP, _MOVING_MASK) if link in moving
                           else (_STATIC_GROUP, _STATIC_MASK))
            p.setCollisionFilterGroupMask(body, link, group, mask, physicsClientId=client)
        for obstacle in self.bodies.values():
            p.setCollisionFilterGroupMask(obstacle, -1, _STATIC_GROUP, _STATIC_MASK,
                                          physicsClientId=client)
        self._gripper = self.robot.gripper_links(agent)
        self._other_gripper = [link for other in self.others
                               for link in self.robot.gripper_links(other)]
        self._other_gripper_set = frozenset(self._other_gripper)
        self._held: str | None = None
        self._held_body = -1
        self._tool_T_held: PoseT = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        self._held_origin: PoseT = self._tool_T_held
        self._other_held: str | None = None
        if joints:
            self.set_joints(joints)

    # --- lifetime ---------------------------------------------------------------------------

    def close(self) -> None:
        if p.isConnected(physicsClientId=self.client):
            p.disconnect(physicsClientId=self.client)

    def __enter__(self) -> ArmChecker:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()

    # --- the world --------------------------------------------------------------------------

    @property
    def held(self) -> str | None:
        """The object this arm holds, if any."""
        return self._held

    @property
    def other_held(self) -> str | None:
        """The object another arm holds, if any."""
        return self._other_held

    def body_of(self, object_id: str) -> int:
        try:
            return self.bodies[object_id]
        except KeyError:
            raise KeyError(f"no object {object_id!r} in this world "
                           f"({', '.join(sorted(self.bodies))})") from None

    def object_pose(self, object_id: str) -> PoseT:
        pos, orn = p.getBasePositionAndOrientation(self.body_of(object_id),
                                                   physicsClientId=self.client)
        return _as_tuple((pos, orn))

    def set_object_pose(self, object_id: str, pose: PoseLike) -> None:
        """Move an obstacle (an object held by this arm moves with the tool instead)."""
        if object_id == self._held:
            raise ValueError(f"{object_id!r} is held by {self.agent}: it moves with the tool")
        position, orientation = _as_tuple(pose)
        p.resetBasePositionAndOrientation(self.body_of(object_id), position, orientation,
                                          physicsClientId=self.client)

    def set_joints(self, positions: Mapping[str, float]) -> None:
        """Set joints of the robot by name (the other arm, its fingers, the torso...). This
        arm's own joints may be given too; every check overwrites them."""
        unknown = sorted(n for n in positions if not self.robot.has_joint(n))
        if unknown:
            raise ValueError(f"the {self.model.name} has no joints {unknown}")
        self.robot.set_joint_positions(positions)

    def joint_positions(self, names: Sequence[str]) -> dict[str, float]:
        return self.robot.get_joint_positions(names)

    def set_gripper_gap(self, gap: float, agent: str | None = None) -> None:
        """Open this arm's fingers (or ``agent``'s) to a fingertip gap in metres."""
        self.robot.set_gripper_gap(agent or self.agent, gap)

    # --- holding ----------------------------------------------------------------------------

    def tool_pose(self, q: Sequence[float]) -> PoseT:
        self.robot.set_arm(self.agent, q)
        return _as_tuple(self.robot.tool_pose(self.agent))

    def attach(self, object_id: str, q_grasp: Sequence[float]) -> PoseT:
        """Hold ``object_id`` as it lies now, grasped with the arm at ``q_grasp``; returns the
        object's pose in the tool frame."""
        obj = self.object_pose(object_id)
        tool_T_obj = compose(invert(self.tool_pose(q_grasp)), obj)
        self.attach_with_transform(object_id, tool_T_obj)
        return tool_T_obj

    def attach_with_transform(self, object_id: str, tool_T_obj: PoseLike) -> None:
        """Hold ``object_id`` rigidly at ``tool_T_obj`` (its pose in the tool frame). Detach
        puts it back where it is now."""
        body = self.body_of(object_id)
        if self._held is not None:
            self.detach()
        self._held_origin = self.object_pose(object_id)
        self._held, self._held_body = object_id, body
        self._tool_T_held = _as_tuple(tool_T_obj)
        p.setCollisionFilterGroupMask(body, -1, _MOVING_GROUP, _MOVING_MASK,
                                      physicsClientId=self.client)
        self._refresh_filters(object_id)

    def detach(self) -> None:
        """Let go of the held object, putting it back where it was when attached (checking
        is hypothetical; the KB says where objects really are)."""
        if self._held is None:
            return
        object_id, body = self._held, self._held_body
        self._held, self._held_body = None, -1
        p.resetBasePositionAndOrientation(body, *self._held_origin, physicsClientId=self.client)
        p.setCollisionFilterGroupMask(body, -1, _STATIC_GROUP, _STATIC_MASK,
                                      physicsClientId=self.client)
        self._refresh_filters(object_id)

    def set_other_held(self, object_id: str | None) -> None:
        """Say which object another arm's gripper holds (None: nothing), so that contacts
        between the two are not collisions, even while this arm holds it too (handover)."""
        if object_id is not None:
            self.body_of(object_id)
        previous, self._other_held = self._other_held, object_id
        for oid in {previous, object_id}:
            if oid is not None:
                self._refresh_filters(oid)

    def _refresh_filters(self, object_id: str) -> None:
        """Set the object's pairs with both grippers to what its roles call for."""
        body, client, robot = self.bodies[object_id], self.client, self.robot.body
        mine = object_id == self._held
        theirs = object_id == self._other_held
        for link in self._gripper:  # moving links: the groups would test the pair
            p.setCollisionFilterPair(robot, body, link, -1, int(not mine),
                                     physicsClientId=client)
        for link in self._other_gripper:  # static links: tested only against a moving object
            p.setCollisionFilterPair(robot, body, link, -1, int(mine and not theirs),
                                     physicsClientId=client)

    # --- checking ---------------------------------------------------------------------------

    def set_arm(self, q: Sequence[float]) -> None:
        """Put the arm at ``q`` and the held object in the hand."""
        p.resetJointStatesMultiDof(self.robot.body, self._arm, [[float(v)] for v in q],
                                   physicsClientId=self.client)
        if self._held is not None:
            state = p.getLinkState(self.robot.body, self._tool, computeForwardKinematics=True,
                                   physicsClientId=self.client)
            position, orientation = p.multiplyTransforms(state[4], state[5],
                                                         *self._tool_T_held)
            p.resetBasePositionAndOrientation(self._held_body, position, orientation,
                                              physicsClientId=self.client)

    def set_other_robots(self, joints: Mapping[str, Mapping[str, float]]) -> None:
        """The other robots as measured (joints by robot id; ``OtherRobots.place``)."""
        self.robots.place(joints)

    def valid(self, q: Sequence[float]) -> bool:
        """True if the arm at ``q`` (and what it holds) penetrates nothing by more than the
        tolerance: itself, the rest of the robot, the objects or another robot. Joint
        limits are the planner's business."""
        self.checks += 1
        self.set_arm(q)
        client = self.client
        p.performCollisionDetection(physicsClientId=client)
        depth = -self.tolerance
        for contact in p.getContactPoints(bodyA=self.robot.body, physicsClientId=client):
            if contact[8] < depth:
                return False
        if self._held is not None:
            for contact in p.getContactPoints(bodyA=self._held_body, physicsClientId=client):
                if contact[8] < depth:
                    return False
            if self.robots.bodies and self.robots.near(self._held_body, depth) is not None:
                return False  # a held object is static to Bullet as their roots are
        if self.clearance > 0:
            # The object in the other hand is known only as well as that grasp is (about a
            # millimetre), an object perception placed to a few: a motion that asks keeps
            # ``clearance`` from them, measured directly (contact points are not reported
            # until bodies touch).
            clear = set(self.keep_clear)
            if self._other_held is not None:
                clear.add(self._other_held)
            clear.discard(self._held or "")
            for oid in clear:
                if not self._clear_of(oid):
                    return False
        return self.held_clearance <= 0 or self._held is None or self._held_clear()

    def _held_clear(self) -> bool:
        """The held object is ``held_clearance`` from every other object (broad phase on
        its grown bounding box, then the exact distance to those that come that close)."""
        client, margin, held = self.client, self.held_clearance, self._held_body
        low, high = p.getAABB(held, -1, physicsClientId=client)
        near = p.getOverlappingObjects([v - margin for v in low], [v + margin for v in high],
                                       physicsClientId=client) or ()
        skip = {held, self.robot.body, *self.held_touching}
        for body in {b for b, _ in near if b not in skip}:
            if body in self._object_of and p.getClosestPoints(held, body, margin,
                                                              physicsClientId=client):
                return False
        return True

    def touching_held(self, q: Sequence[float]) -> frozenset[int]:
        """The objects the held object touches (within the contact tolerance) at ``q``."""
        if self._held is None:
            return frozenset()
        self.set_arm(q)
        found = set()
        for body in self._object_of:
            if body != self._held_body and p.getClosestPoints(
                    self._held_body, body, self.tolerance, physicsClientId=self.client):
                found.add(body)
        return frozenset(found)

    def _clear_of(self, object_id: str) -> bool:
        body, client, margin = self.bodies[object_id], self.client, self.clearance
        low, high = p.getAABB(body, -1, physicsClientId=client)
        near = p.getOverlappingObjects([v - margin for v in low], [v + margin for v in high],
                                       physicsClientId=client) or ()
        # Only links whose bounding boxes come that close can be that close: the exact
        # distance is asked of those alone (a broad-phase query is a few microseconds).
        skip = self._other_gripper_set if object_id == self._other_held else frozenset()
        for link in {k for b, k in near if b == self.robot.body}:
            if link not in skip and p.getClosestPoints(
                    self.robot.body, body, margin, linkIndexA=link, physicsClientId=client):
                return False
        return True

    def colliding_pairs(self, q: Sequence[float]) -> list[tuple[str, str, float]]:
        """What collides at ``q``: (link or object, link or object, penetration distance in m,
        negative), deepest first, for error messages."""
        self.set_arm(q)
        p.performCollisionDetection(physicsClientId=self.client)
        deepest: dict[tuple[str, str], float] = {}
        bodies = [self.robot.body] + ([self._held_body] if self._held is not None else [])
        for body in bodies:
            for c in p.getContactPoints(bodyA=body, physicsClientId=self.client):
                if c[8] < -self.tolerance:
                    a, b = sorted((self._name(c[1], c[3]), self._name(c[2], c[4])))
                    pair = (a, b)
                    deepest[pair] = min(deepest.get(pair, 0.0), float(c[8]))
        return sorted(((a, b, d) for (a, b), d in deepest.items()), key=lambda t: t[2])

    def _name(self, body: int, link: int) -> str:
        if body == self.robot.body:
            return self.robot.link_name.get(link, f"link{link}")
        other = self.robots.name(body, link)
        if other is not None:
            return other
        return self._object_of.get(body, f"body{body}")
