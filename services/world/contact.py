"""What a simulated robot touches: the contacts of what moves (an arm and what it holds,
for the base the whole robot and everything it carries) with the scene and the other robots,
and of an object pushed by a disturbance, each named by link or object id (another robot's
link as ``ROBOT:LINK``). Apart from the simulator because the arm's
steps, the base's, the fingers' and a push are all judged by these same queries, and none of
them owns them: which bodies are held is the simulator's to say (``held`` below).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import NamedTuple, TypeAlias

import pybullet as p

from eaog.services.pr2.model import BASE_AGENT, RobotBody

#: Contacts shallower than this are touching, not colliding (m).
CONTACT_TOLERANCE_M = 1e-3

#: The world's robots by body id: each one's scene id and body.
RobotBodies: TypeAlias = Mapping[int, tuple[str, RobotBody]]


class Contact(NamedTuple):
    """The deepest contact a motion made: the two links or objects, and how deep (m)."""

    between: tuple[str, str]
    depth_m: float

    def __str__(self) -> str:
        return f"{self.between[0]} hit {self.between[1]} ({self.depth_m * 1e3:.1f} mm deep)"


class Contacts:
    """The contact queries of one robot in a physics client: against the scene's bodies
    and the world's other robots (``robots``: the world's mapping, shared, so that a robot
    placed after this one counts too)."""

    def __init__(self, client: int, robot: RobotBody, bodies: Mapping[str, int],
                 robots: RobotBodies | None = None) -> None:
        self.client = client
        self.robot = robot
        self._bodies = bodies
        self._robots: RobotBodies = robots if robots is not None else {}
        self._object_of = {b: o for o, b in bodies.items()}
        #: The links each agent moves: an arm's from its first joint down, the base all.
        self._moving = {a: frozenset(robot.descendants(robot.arm_joints(a)[0]))
                        for a in robot.model.arm_agents}
        self._moving[BASE_AGENT] = frozenset(range(-1, robot.num_joints))

    def name(self, body: int, link: int) -> str:
        """A robot link's name, an object's id, else the body's number."""
        if body == self.robot.body:
            return self.robot.link_name[link]
        other = self._robots.get(body)
        if other is not None:
            return f"{other[0]}:{other[1].link_name[link]}"
        return self._object_of.get(body, f"body {body}")

    def _others(self) -> list[int]:
        return [b for b in self._robots if b != self.robot.body]

    def deepest(self, agent: str, held: Collection[int]) -> dict[tuple[str, str], float]:
        """How deep each pair that what moves (the arm, or for the base the whole robot) or
        what it carries (``held``: those bodies) takes part in penetrates. Contacts
        elsewhere (resting disks, the other arm's own links) are not this motion's. A drive
        moves the whole robot rigidly, so the contacts of its links with each other are not
        the drive's either: the contact depth pybullet reports for two meshes touching
        drifts from step to step (a TIAGo's arm touching its head, 0.2 mm deep when the
        drive began and by closest points all along, was 1.2 mm at its 128th step and
        stopped it)."""
        p.performCollisionDetection(physicsClientId=self.client)
        moving = self._moving[agent]
        robot = self.robot.body
        rigid = agent == BASE_AGENT
        deepest: dict[tuple[str, str], float] = {}
        for body in [robot, *held]:
            for c in p.getContactPoints(bodyA=body, physicsClientId=self.client):
                depth = -float(c[8])
                if depth <= 0.0:
                    continue
                a, b, la, lb = int(c[1]), int(c[2]), int(c[3]), int(c[4])
                if rigid and a == b == robot:
                    continue
                if body in held or (a == robot and la in moving) or (b == robot and lb in moving):
                    pair = (self.name(a, la), self.name(b, lb))
                    deepest[pair] = max(depth, deepest.get(pair, 0.0))
            # Another robot's links are static to Bullet (their masses aside, its base is
            # fixed): its contacts are asked for directly, as points closer than zero.
            for other in self._others():
                for c in p.getClosestPoints(body, other, 0.0, physicsClientId=self.client):
                    depth = -float(c[8])
                    la = int(c[3])
                    if depth > 0.0 and (body in held or la in moving):
                        pair = (self.name(body, la), self.name(other, int(c[4])))
                        deepest[pair] = max(depth, deepest.get(pair, 0.0))
        return deepest

    def collision(self, agent: str, held: Collection[int],
                  before: Mapping[tuple[str, str], float] | None = None) -> Contact | None:
        """The deepest contact of what moves that is a hit: deeper than touching, and for a
        pair already in contact when the motion began (``before``), deeper than it was by
        more than touching. A sample pushed against the heater's wall is lifted along it,
        as a real hand slides it; one driven into the wall still stops."""
        worst: Contact | None = None
        for pair, depth in self.deepest(agent, held).items():
            allowed = (before or {}).get(pair, 0.0) + CONTACT_TOLERANCE_M
            if depth > allowed and (worst is None or depth > worst.depth_m):
                worst = Contact(pair, depth)
        return worst

    def penetrated(self, body: int) -> str | None:
        """What ``body`` penetrates deeper than the contact tolerance (static pairs too)."""
        for other in [self.robot.body, *self._others(), *self._bodies.values()]:
            if other == body:
                continue
            for c in p.getClosestPoints(body, other, 0.0, physicsClientId=self.client):
                if -float(c[8]) > CONTACT_TOLERANCE_M:
                    return self.name(int(c[2]), int(c[4]))
        return None
