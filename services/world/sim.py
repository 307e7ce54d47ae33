"""The simulated world the robots stand in: the ground-truth pybullet world.

Every other process keeps only a mirror of the knowledge base; this world is the one that
decides whether a motion collides, where a released disk ends up and what each camera sees.
It holds every robot of the scene (``embodied.py``: each one's body, hands, camera and
ledger) in one physics client, so a robot's motion is checked against the scene and the
other robots alike. A grasped object is rigidly attached to the tool frame; while it is held
its body is given a mass, because Bullet computes no contacts between two static bodies
(measured: a massless ring pushed into the table reports none).

Apart: what touches what (``contact.py``), the hands and what they hold (``gripper.py``),
the cameras' frames (``camera.py``); here the world, its objects, its disturbances and its
saved state.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from collections.abc import Set as AbstractSet

import msgspec
import pybullet as p

from eaog.graphs.robot import RobotModel
from eaog.graphs.scene_model import STANDARD_FIXTURES, SceneRobot
from eaog.protocol.messages import (
    AppliedDisturbance,
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    GripperCommand,
    JointStates,
    ObjectState,
    Outcome,
    Stamp,
)
from eaog.services.disturb import DisturbancePlan, Disturber
from eaog.services.persist import read_state, write_atomic
from eaog.services.pr2.camera import CameraFrame
from eaog.services.pr2.model import RobotBody, connect
from eaog.services.pr2.scene import HanoiLayout, build_bodies, pose_from
from eaog.services.world.contact import CONTACT_TOLERANCE_M, Contacts
from eaog.services.world.embodied import Embodied, Pace, ack_of, at_once
from eaog.services.world.gripper import Grippers

#: A disturbance's push advances in steps of this, stopping before the first that penetrates.
SHIFT_STEP_M = 0.001

_Grip = tuple[str, str, tuple[float, float, float], tuple[float, float, float, float]]


class RobotState(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One robot of a saved world: every joint (the base's too), what each arm holds and
    how, and the ledger of executed request ids (so that a retry after a restart gets its
    first ack and nothing runs twice)."""

    joints: dict[str, float]
    #: Agent -> held object, its pose in the tool frame (position, quaternion); grasp order.
    grips: list[_Grip]
    #: Request id, SHA-256 of the request as encoded, and the ack it got; oldest first.
    executed: list[tuple[str, str, ExecuteAck]]


class SimState(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What the simulated world is, so that a restarted world resumes it instead of starting
    over: each robot (by its scene id), every object's pose and the disturbances' progress."""

    robots: dict[str, RobotState]
    #: Object id -> position and orientation (quaternion x, y, z, w).
    objects: dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float]]]
    #: The disturbance plan's progress: events counted, what was applied, and which of the
    #: plan's moves are done (so a restarted world applies none twice).
    disturbance_counts: dict[str, int] = {}
    disturbances: list[AppliedDisturbance] = []
    disturbances_done: list[int] = []


def save_state(path: str | os.PathLike[str], state: SimState) -> None:
    """Write ``state`` to ``path`` atomically: a world killed at any instant leaves the
    previous state or this one, never half of one."""
    write_atomic(path, msgspec.json.encode(state))


def load_state(path: str | os.PathLike[str]) -> SimState | None:
    """The state ``save_state`` wrote, None when there is none; ValueError naming the file
    when it is unreadable."""
    return read_state(path, SimState, "world state")


class RobotSim:
    """The robots and a task's scene in one physics client that belongs to this object."""

    def __init__(self, layout: HanoiLayout | None, objects: Sequence[ObjectState], *,
                 model: RobotModel, pose: Sequence[float] = (0.0, 0.0, 0.0),
                 robot_id: str | None = None, more_robots: Sequence[SceneRobot] = (),
                 gui: bool = False, obstacles: Sequence[ObjectState] = (),
                 disturb: DisturbancePlan | None = None,
                 room: Sequence[float] | None = None,
                 fixtures: AbstractSet[str] = STANDARD_FIXTURES) -> None:
        """The first robot is ``model`` (id ``robot_id``, default its model's name), its base
        at ``pose`` (x, y, yaw); ``more_robots`` the scene's others. The world is ``objects``
        (the scene's, ``graphs/TASK.scene.toml``); ``obstacles`` are fixed bodies beyond it
        (category ``obstacle``); ``layout`` gives the rod stacks of a Hanoi world;
        ``disturb`` what happens to it unplanned (``services/disturb.py``: its ``misplaced``
        objects are displaced at once); ``room`` the floor ``[x_min, x_max, y_min, y_max]``
        no base leaves; ``fixtures`` the categories that never move (the scene's)."""
        self.fixtures = frozenset(fixtures)
        self.layout = layout
        self.room = None if room is None else tuple(room)
        self.client = connect(gui)
        self._objects = {o.object_id: o for o in [*objects, *obstacles]}
        if disturb is not None:
            disturb.check(list(self._objects.values()), self.fixtures)
        self.disturber = Disturber(disturb)
        #: The robots, by scene id, in the scene's order (the first is "the" robot of the
        #: single-robot accessors below).
        self.robots: dict[str, Embodied] = {}
        self._robot_bodies: dict[int, tuple[str, RobotBody]] = {}
        try:
            x, y, yaw = pose
            placed = [SceneRobot(robot_id or model.name, model, (x, y, yaw)), *more_robots]
            # The robots' bodies first, then the objects': the body ids a world of one robot
            # has always had (pybullet's contact order, and so its decisions, go by them).
            loaded = [RobotBody(self.client, r.model, self_collision=True, pose=r.pose)
                      for r in placed]
            self._bodies = build_bodies(self.client, list(self._objects.values()))
            self._labels: dict[int, str] = {b: o for o, b in self._bodies.items()}
            for robot, body in zip(placed, loaded, strict=True):
                self._place(robot, body)
            self._apart()
        except BaseException:
            p.disconnect(physicsClientId=self.client)
            raise
        first = self.robots[placed[0].id]
        self.model = first.model
        self.robot = first.robot
        self.contacts: Contacts = first.contacts
        self.grippers: Grippers = first.grippers
        self.open_gap = first.open_gap
        self._closed = False
        self.disturber.at_start(self._shift)

    def _place(self, robot: SceneRobot, body: RobotBody) -> None:
        if robot.id in self.robots:
            raise ValueError(f"robot {robot.id!r} placed twice")
        embodied = Embodied(self.client, robot.id, body, self._bodies,
                            self._objects, self._robot_bodies, self._labels, self.fixtures,
                            self.room, self.disturber.slips)
        self.robots[robot.id] = embodied
        self._robot_bodies[embodied.robot.body] = (robot.id, embodied.robot)
        self._labels[embodied.robot.body] = robot.model.name

    def _apart(self) -> None:
        """No two robots start inside each other (ValueError naming them and where): a
        world that began in a collision would stop every motion of both."""
        placed = list(self.robots.values())
        for i, a in enumerate(placed):
            for b in placed[i + 1:]:
                for c in p.getClosestPoints(a.robot.body, b.robot.body, 0.0,
                                            physicsClientId=self.client):
                    depth = -float(c[8])
                    if depth > CONTACT_TOLERANCE_M:
                        raise ValueError(
                            f"robots {a.id} and {b.id} overlap at the start: {a.id}'s "
                            f"{a.robot.link_name[int(c[3])]} is {depth * 1e3:.0f} mm inside "
                            f"{b.id}'s {b.robot.link_name[int(c[4])]}")

    def _robot(self, robot: str | None) -> Embodied:
        if robot is None:
            return next(iter(self.robots.values()))
        found = self.robots.get(robot)
        if found is None:
            raise ValueError(f"no robot {robot!r} in the world ({', '.join(self.robots)})")
        return found

    # --- lifecycle ------------------------------------------------------------------------

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            p.disconnect(physicsClientId=self.client)

    def __enter__(self) -> RobotSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- state ----------------------------------------------------------------------------

    def joint_states(self, stamp: Stamp | None = None, robot: str | None = None) -> JointStates:
        """Every movable joint of a robot (arms, fingers, torso, head...), stamped now
        unless told."""
        positions = self._robot(robot).robot.joint_positions()
        return JointStates(stamp=Stamp.from_ns(time.time_ns()) if stamp is None else stamp,
                           names=list(positions), positions=list(positions.values()))

    def arm_positions(self, agent: str, robot: str | None = None) -> list[float]:
        return self._robot(robot).robot.get_arm(agent)

    @property
    def base(self) -> tuple[float, float, float]:
        """Where the (first) robot's base stands, ``(x, y, yaw)``."""
        return self.robot.base

    def holding(self, agent: str, robot: str | None = None) -> str | None:
        return self._robot(robot).holding(agent)

    def _holders(self) -> dict[str, str]:
        """Who holds each held object: the agent that grasped it last (during a handover,
        the one that is taking it), as ``ROBOT:AGENT`` in a world of several robots."""
        several = len(self.robots) > 1
        return {g.object_id: f"{rid}:{agent}" if several else agent
                for rid, robot in self.robots.items()
                for agent, g in robot.grippers.grips.items()}

    def ground_truth(self) -> list[ObjectState]:
        """Every object where it really is, ``attached_to`` the hand that holds it."""
        holder = self._holders()
        out = []
        for oid, obj in self._objects.items():
            pos, orn = p.getBasePositionAndOrientation(self._bodies[oid],
                                                       physicsClientId=self.client)
            out.append(ObjectState(object_id=oid, category=obj.category,
                                   pose=pose_from(pos, orn), size=obj.size,
                                   attached_to=holder.get(oid), shape=obj.shape, rgba=obj.rgba))
        return out

    def _held(self) -> set[str]:
        return {g.object_id for robot in self.robots.values()
                for g in robot.grippers.grips.values()}

    def stacks(self) -> dict[str, list[int]]:
        """Each rod's disks (numbers), bottom to top, from where the disks really are (none
        in a world without rods)."""
        if self.layout is None:
            return {}
        held = self._held()
        where = {oid: p.getBasePositionAndOrientation(self._bodies[oid],
                                                      physicsClientId=self.client)[0]
                 for oid, obj in self._objects.items()
                 if obj.category == "disk" and oid not in held}
        return {rod: [int(oid.removeprefix("disk")) for oid in stack]
                for rod, stack in self.layout.stacks(where).items()}

    def executed(self, robot: str | None = None) -> int:
        """How many request ids the ledger of a robot (None: of every robot) holds, each run
        once."""
        if robot is None:
            return sum(len(r.acks) for r in self.robots.values())
        return len(self._robot(robot).acks)

    def state(self) -> SimState:
        """The world as it is now (see :class:`SimState`)."""
        objects = {}
        for oid, body in self._bodies.items():
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            objects[oid] = (tuple(pos), tuple(orn))
        return SimState(
            robots={rid: RobotState(
                joints=r.robot.joint_positions(),
                grips=[(agent, g.object_id, *g.tool_to_object)
                       for agent, g in r.grippers.grips.items()],
                executed=[(key, digest, ack) for key, (digest, ack) in r.acks.items()])
                for rid, r in self.robots.items()},
            objects=objects,
            disturbance_counts=dict(self.disturber.counts),
            disturbances=list(self.disturber.applied),
            disturbances_done=self.disturber.done)

    def restore(self, state: SimState) -> None:
        """Put the world back as ``state`` says (a state of this same scene: ValueError
        naming what differs otherwise)."""
        if set(state.objects) != set(self._bodies):
            raise ValueError(f"a state of another world: its objects "
                             f"{sorted(set(state.objects) ^ set(self._bodies))} differ")
        if set(state.robots) != set(self.robots):
            raise ValueError(f"a state of another world: its robots {sorted(state.robots)}, "
                             f"not {sorted(self.robots)}")
        for rid, saved in state.robots.items():
            unknown = [n for n in saved.joints if not self.robots[rid].robot.has_joint(n)]
            if unknown:
                raise ValueError(f"a state of another robot: {rid}'s joints {unknown[:3]}")
        for robot in self.robots.values():
            robot.grippers.clear()
        for rid, saved in state.robots.items():
            self.robots[rid].robot.set_joint_positions(saved.joints)
        for oid, (pos, orn) in state.objects.items():
            body = self._bodies[oid]
            p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=self.client)
            p.changeDynamics(body, -1, mass=0.0, physicsClientId=self.client)
        for rid, saved in state.robots.items():
            robot = self.robots[rid]
            robot.grippers.restore(saved.grips)
            robot.acks.clear()
            robot.acks.update((key, (digest, ack)) for key, digest, ack in saved.executed)
        self.disturber.restore(state.disturbance_counts, state.disturbances,
                               state.disturbances_done)

    # --- execution ------------------------------------------------------------------------

    def execute(self, request: ExecuteRequest, robot: str | None = None,
                pace: Pace = at_once) -> ExecuteAck:
        """Run ``request`` on a robot (None: the first) once (``Embodied.execute``, its
        steps at ``pace``); a grasp of what another robot holds is refused. A motion done
        counts for the disturbance plan's ``trajectories``."""
        embodied = self._robot(robot)
        known = request.request_id in embodied.acks  # a retry: its first ack, nothing more
        oid = request.object_id
        if request.gripper_after is GripperCommand.GRASP and oid is not None and not known:
            other = next((rid for rid, r in self.robots.items()
                          if r is not embodied and r.grippers.held(oid)), None)
            if other is not None:
                return ack_of(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                              f"{oid} is held by robot {other}")
        ack = embodied.execute(request, pace)
        if ack.outcome is Outcome.SUCCEEDED and not known:
            self.disturber.event("trajectories", self._shift, self._is_held)
        return ack

    def _is_held(self, oid: str) -> bool:
        return oid in self._held()

    # --- disturbances ---------------------------------------------------------------------

    def looked(self) -> None:
        """A camera frame was taken (and its ground truth kept): the disturbance plan's
        ``looks`` count one more, and the moves due after it happen now."""
        self.disturber.event("looks", self._shift, self._is_held)

    def _shift(self, oid: str, dx: float, dy: float) -> str | None:
        """Push ``oid`` in the plane by (dx, dy) (a disturbance), in millimetre steps, as far
        as it goes without penetrating anything (a push stops at what it meets: a hand, a
        rod, another object); what stopped it short, if anything."""
        body = self._bodies[oid]
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        length = math.hypot(dx, dy)
        steps = max(1, math.ceil(length / SHIFT_STEP_M))
        reached = 0
        for k in range(1, steps + 1):
            p.resetBasePositionAndOrientation(
                body, (pos[0] + dx * k / steps, pos[1] + dy * k / steps, pos[2]), orn,
                physicsClientId=self.client)
            hit = self.contacts.penetrated(body)  # any robot or object
            if hit is not None:
                back = (pos[0] + dx * reached / steps, pos[1] + dy * reached / steps, pos[2])
                p.resetBasePositionAndOrientation(body, back, orn, physicsClientId=self.client)
                return (f"stopped after {length * reached / steps * 1e3:.1f} of "
                        f"{length * 1e3:.1f} mm against {hit}")
            reached = k
        return None

    # --- camera ---------------------------------------------------------------------------

    def camera_frame(self, robot: str | None = None) -> CameraFrame:
        """Render a robot's camera (``HeadCamera.frame``); ValueError for a robot without
        one."""
        return self._robot(robot).camera_frame()
