"""The world's other robots in a planner's collision world: obstacles that move.

A planner of one robot's agent checks its motions against the KB's objects and against the
other robots of the scene as the KB last measured them (each robot's joints, its base's
among them; a robot not measured yet stands at home where the scene puts it). Their bodies
are loaded once per client and moved to each new measurement; each link is named
``ROBOT:LINK`` in what a check reports.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import pybullet as p

from eaog.graphs.robot import RobotModel
from eaog.services.pr2.model import RobotBody


def names_a_robot(text: str, robots: Iterable[str]) -> bool:
    """Whether ``text`` names a link of one of ``robots`` as checks name it, ``ROBOT:LINK``."""
    return any(f"{rid}:" in text for rid in robots)


@dataclass(frozen=True)
class OtherRobot:
    """Another robot of the scene: its model and where the scene stands it."""

    model: RobotModel
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)


class OtherRobots:
    """The other robots' bodies in one physics client, each in collision group ``group``
    with mask ``mask`` (a checker's static group: they meet only what moves)."""

    def __init__(self, client: int, robots: Mapping[str, OtherRobot], group: int = -1,
                 mask: int = -1) -> None:
        self.client = client
        self.bodies: dict[str, RobotBody] = {}
        for rid, robot in robots.items():
            body = RobotBody(client, robot.model, self_collision=False, pose=robot.pose)
            if group >= 0:
                for link in range(-1, body.num_joints):
                    p.setCollisionFilterGroupMask(body.body, link, group, mask,
                                                  physicsClientId=client)
            self.bodies[rid] = body
        self._by_body = {b.body: (rid, b) for rid, b in self.bodies.items()}
        self._boxes: dict[int, tuple[float, float, float, float]] = {}

    def place(self, joints: Mapping[str, Mapping[str, float]]) -> None:
        """Each robot as measured (``joints`` by robot id; a robot not in it stays as it
        was)."""
        for rid, positions in joints.items():
            body = self.bodies.get(rid)
            if body is not None and positions:
                body.set_joint_positions(positions)
                self._boxes.pop(body.body, None)

    def _box(self, body: int) -> tuple[float, float, float, float]:
        """The floor box ``(x_min, y_min, x_max, y_max)`` around every link of one of the
        robots as it stands (measured once per placement)."""
        box = self._boxes.get(body)
        if box is None:
            robot = self._by_body[body][1]
            corners = [p.getAABB(body, link, physicsClientId=self.client)
                       for link in range(-1, robot.num_joints)]
            box = (min(lo[0] for lo, _ in corners), min(lo[1] for lo, _ in corners),
                   max(hi[0] for _, hi in corners), max(hi[1] for _, hi in corners))
            self._boxes[body] = box
        return box

    def name(self, body: int, link: int) -> str | None:
        """``ROBOT:LINK`` of one of their links (``names_a_robot``), None for another body."""
        found = self._by_body.get(body)
        if found is None:
            return None
        rid, robot = found
        return f"{rid}:{robot.link_name.get(link, f'link{link}')}"

    def near(self, body: int, distance: float,
             around: tuple[float, float, float] | None = None) -> str | None:
        """The first of their links that ``body`` comes closer to than ``distance`` (m; a
        negative distance: penetrates deeper than it), named; None when it keeps away
        from them all. Asked directly: two robots' fixed roots are static to Bullet, which
        reports no contacts between static bodies. ``around``: a circle ``(x, y, r)`` on
        the floor that holds all of ``body``; a robot whose box keeps farther from it than
        ``distance`` is passed over unasked (a closest-points query between two PR2s takes
        about 2 ms, even 3 m apart: the base's planner asks it of every state)."""
        for other in self._by_body:
            if other == body:
                continue
            if around is not None:
                x0, y0, x1, y1 = self._box(other)
                x, y, r = around
                gap = max(x0 - x, 0.0, x - x1) ** 2 + max(y0 - y, 0.0, y - y1) ** 2
                if gap > (r + max(distance, 0.0)) ** 2:
                    continue
            for c in p.getClosestPoints(body, other, max(distance, 0.0),
                                        physicsClientId=self.client):
                if float(c[8]) < distance:
                    return self.name(other, int(c[4]))
        return None
