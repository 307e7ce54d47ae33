"""The simulated robot that stands in for the real one: the ground-truth pybullet world.

Every other process keeps only a mirror of the knowledge base; this world is the one that
decides whether a motion collides, where a released disk ends up and what the head camera
sees. Motion is kinematic (no dynamics are stepped): an arm follows its trajectory in steps
of at most its ``step_rad``, a holonomic base its drive (the model's ``base_joints``) in
steps of at most its ``base_step_m`` and ``base_turn_rad``, and either stops before the
first step that penetrates anything by more than ``contact.CONTACT_TOLERANCE_M`` (the whole robot
and everything it holds move with the base). A grasped object is rigidly attached to the
tool frame; while it is held its body is given a mass, because Bullet computes no contacts
between two static bodies (measured: a massless ring pushed into the table reports none).

Apart: what touches what (``contact.py``), the hands and what they hold (``gripper.py``),
the head camera's frames (``camera.py``); here the world, its requests and its saved state.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet

import msgspec
import pybullet as p

from eaog.graphs.robot import RobotModel
from eaog.graphs.scene_model import STANDARD_FIXTURES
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
from eaog.services.pr2.grasp import grip_width, opening_for_wall
from eaog.services.pr2.model import (
    BASE_AGENT,
    CONTINUOUS_RANGE,
    RobotBody,
    base_steps,
    connect,
    disable_srdf_pairs,
    joint_steps,
    max_gripper_gap,
)
from eaog.services.pr2.scene import HanoiLayout, build_bodies, pose_from
from eaog.services.robot.camera import HeadCamera, aim_head
from eaog.services.robot.contact import Contact, Contacts
from eaog.services.robot.gripper import Grippers

#: Joint positions may exceed a limit by this much (planner round-off).
LIMIT_TOLERANCE_RAD = 1e-4
#: A disturbance's push advances in steps of this, stopping before the first that penetrates.
SHIFT_STEP_M = 0.001
#: Acks remembered for at-most-once execution; retries arrive long before this many others.
ACK_MEMORY = 4096


class SimState(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What the simulated world is, so that a restarted robot resumes it instead of starting
    over: every joint (the base's too), every object's pose, what each arm holds and how,
    and the ledger of executed request ids (so a retry after the restart gets its first
    ack and nothing runs twice)."""

    joints: dict[str, float]
    #: Object id -> position and orientation (quaternion x, y, z, w).
    objects: dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float]]]
    #: Agent -> held object, its pose in the tool frame (position, quaternion); grasp order.
    grips: list[tuple[str, str, tuple[float, float, float], tuple[float, float, float, float]]]
    #: Request id, SHA-256 of the request as encoded, and the ack it got; oldest first.
    executed: list[tuple[str, str, ExecuteAck]]
    #: The disturbance plan's progress: events counted, what was applied, and which of the
    #: plan's moves are done (so a restarted robot applies none twice).
    disturbance_counts: dict[str, int] = {}
    disturbances: list[AppliedDisturbance] = []
    disturbances_done: list[int] = []


def save_state(path: str | os.PathLike[str], state: SimState) -> None:
    """Write ``state`` to ``path`` atomically: a robot killed at any instant leaves the
    previous state or this one, never half of one."""
    write_atomic(path, msgspec.json.encode(state))


def load_state(path: str | os.PathLike[str]) -> SimState | None:
    """The state ``save_state`` wrote, None when there is none; ValueError naming the file
    when it is unreadable."""
    return read_state(path, SimState, "robot state")


def _digest(request: ExecuteRequest) -> str:
    return hashlib.sha256(msgspec.json.encode(request)).hexdigest()


def _ack(request: ExecuteRequest, outcome: Outcome,
         reason: FailureReason = FailureReason.NONE, detail: str = "",
         hit: Contact | None = None) -> ExecuteAck:
    return ExecuteAck(request_id=request.request_id, outcome=outcome, reason=reason,
                      detail=detail, hit=list(hit.between) if hit is not None else [])


class RobotSim:
    """A robot and a task's scene in one physics client that belongs to this object."""

    def __init__(self, layout: HanoiLayout | None, objects: Sequence[ObjectState], *,
                 model: RobotModel, pose: Sequence[float] = (0.0, 0.0, 0.0),
                 gui: bool = False, obstacles: Sequence[ObjectState] = (),
                 disturb: DisturbancePlan | None = None,
                 room: Sequence[float] | None = None,
                 fixtures: AbstractSet[str] = STANDARD_FIXTURES) -> None:
        """The robot is ``model`` (the scene's robot), its base at ``pose`` (x, y, yaw).
        The world is ``objects`` (the scene's, ``graphs/TASK.scene.toml``); ``obstacles``
        are fixed bodies beyond it (category ``obstacle``); ``layout`` gives the rod stacks
        of a Hanoi world; ``disturb`` what happens to it unplanned
        (``services/disturb.py``: its ``misplaced`` objects are displaced at once);
        ``room`` the floor ``[x_min, x_max, y_min, y_max]`` the base never leaves;
        ``fixtures`` the categories that never move (the scene's)."""
        self.fixtures = frozenset(fixtures)
        self.layout = layout
        self.room = None if room is None else tuple(room)
        self.client = connect(gui)
        try:
            self.model = model
            self.robot = RobotBody(self.client, model, self_collision=True, pose=pose)
            disable_srdf_pairs(self.robot)
            aim_head(self.robot)
            self._objects = {o.object_id: o for o in [*objects, *obstacles]}
            self._bodies = build_bodies(self.client, list(self._objects.values()))
            #: Opening at start: wide enough for every graspable object.
            self.open_gap = opening_for_wall(max(
                (grip_width(o.shape) for o in self._objects.values()
                 if o.shape is not None and o.category not in self.fixtures), default=0.0),
                max_gripper_gap(model))
            for agent in model.arm_agents:
                self.robot.set_gripper_gap(agent, self.open_gap)
        except BaseException:
            p.disconnect(physicsClientId=self.client)
            raise
        self.contacts = Contacts(self.client, self.robot, self._bodies)
        #: What each arm holds (``Grippers.grips``, in grasp order).
        self.grippers = Grippers(self.client, self.robot, self._bodies, self._objects,
                                 self.contacts)
        #: Request id -> digest of the request and its ack (the digest tells a retry from an
        #: id reused for another request, and is what a saved state keeps).
        self._acks: OrderedDict[str, tuple[str, ExecuteAck]] = OrderedDict()
        labels = {**{b: o for o, b in self._bodies.items()}, self.robot.body: self.model.name}
        self._camera = (HeadCamera(self.client, self.robot, labels, model.cameras[0])
                        if model.cameras else None)
        self._closed = False
        if disturb is not None:
            disturb.check(list(self._objects.values()), self.fixtures)
        self.disturber = Disturber(disturb)
        self.disturber.at_start(self._shift)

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

    def joint_states(self, stamp: Stamp | None = None) -> JointStates:
        """Every movable joint (arms, fingers, torso, head...), stamped now unless told."""
        positions = self.robot.joint_positions()
        return JointStates(stamp=Stamp.from_ns(time.time_ns()) if stamp is None else stamp,
                           names=list(positions), positions=list(positions.values()))

    def arm_positions(self, agent: str) -> list[float]:
        return self.robot.get_arm(agent)

    @property
    def base(self) -> tuple[float, float, float]:
        """Where the base stands, ``(x, y, yaw)``."""
        return self.robot.base

    def holding(self, agent: str) -> str | None:
        return self.grippers.holding(agent)

    def ground_truth(self) -> list[ObjectState]:
        """Every object where it really is. A held object is ``attached_to`` the arm that
        grasped it last (during a handover, the one that is taking it)."""
        holder = {g.object_id: agent for agent, g in self.grippers.grips.items()}
        out = []
        for oid, obj in self._objects.items():
            pos, orn = p.getBasePositionAndOrientation(self._bodies[oid],
                                                       physicsClientId=self.client)
            out.append(ObjectState(object_id=oid, category=obj.category,
                                   pose=pose_from(pos, orn), size=obj.size,
                                   attached_to=holder.get(oid), shape=obj.shape, rgba=obj.rgba))
        return out

    def stacks(self) -> dict[str, list[int]]:
        """Each rod's disks (numbers), bottom to top, from where the disks really are (none
        in a world without rods)."""
        if self.layout is None:
            return {}
        held = {g.object_id for g in self.grippers.grips.values()}
        where = {oid: p.getBasePositionAndOrientation(self._bodies[oid],
                                                      physicsClientId=self.client)[0]
                 for oid, obj in self._objects.items()
                 if obj.category == "disk" and oid not in held}
        return {rod: [int(oid.removeprefix("disk")) for oid in stack]
                for rod, stack in self.layout.stacks(where).items()}

    def executed(self) -> int:
        """How many request ids the ledger holds (each ran once)."""
        return len(self._acks)

    def state(self) -> SimState:
        """The world as it is now (see :class:`SimState`)."""
        objects = {}
        for oid, body in self._bodies.items():
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            objects[oid] = (tuple(pos), tuple(orn))
        return SimState(
            joints=self.robot.joint_positions(), objects=objects,
            grips=[(agent, g.object_id, *g.tool_to_object)
                   for agent, g in self.grippers.grips.items()],
            executed=[(rid, digest, ack) for rid, (digest, ack) in self._acks.items()],
            disturbance_counts=dict(self.disturber.counts),
            disturbances=list(self.disturber.applied),
            disturbances_done=self.disturber.done)

    def restore(self, state: SimState) -> None:
        """Put the world back as ``state`` says (a state of this same scene: ValueError
        naming what differs otherwise)."""
        if set(state.objects) != set(self._bodies):
            raise ValueError(f"a state of another world: its objects "
                             f"{sorted(set(state.objects) ^ set(self._bodies))} differ")
        unknown = [n for n in state.joints if not self.robot.has_joint(n)]
        if unknown:
            raise ValueError(f"a state of another robot: joints {unknown[:3]}")
        self.grippers.clear()
        self.robot.set_joint_positions(state.joints)
        for oid, (pos, orn) in state.objects.items():
            body = self._bodies[oid]
            p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=self.client)
            p.changeDynamics(body, -1, mass=0.0, physicsClientId=self.client)
        self.grippers.restore(state.grips)
        self._acks = OrderedDict((rid, (digest, ack)) for rid, digest, ack in state.executed)
        self.disturber.restore(state.disturbance_counts, state.disturbances,
                               state.disturbances_done)

    # --- execution ------------------------------------------------------------------------

    def execute(self, request: ExecuteRequest) -> ExecuteAck:
        """Run ``request`` once. Not a reply cache (the node's answers retries): the robot's
        own ledger of what it executed, so that no id moves the arm twice even past the
        node cache's reach, and an id reused for a different trajectory is refused as a
        duplicate instead of being mistaken for a retry."""
        digest = _digest(request)
        seen = self._acks.get(request.request_id)
        if seen is not None:
            first, ack = seen
            if first == digest:
                return ack
            return _ack(request, Outcome.REJECTED, FailureReason.DUPLICATE,
                        f"request id {request.request_id!r} was used for a different request")
        ack = self._execute(request)
        if ack.outcome is Outcome.SUCCEEDED and len(request.trajectory.points) > 1:
            ack = msgspec.structs.replace(ack, motion_s=self.model.motion_s(
                request.agent, request.trajectory.joint_names, request.trajectory.points))
        self._acks[request.request_id] = (digest, ack)
        if len(self._acks) > ACK_MEMORY:
            self._acks.popitem(last=False)
        if ack.outcome is Outcome.SUCCEEDED:
            self.disturber.event("trajectories", self._shift, self.grippers.held)
        return ack

    # --- disturbances ---------------------------------------------------------------------

    def looked(self) -> None:
        """A camera frame was taken (and its ground truth kept): the disturbance plan's
        ``looks`` count one more, and the moves due after it happen now."""
        self.disturber.event("looks", self._shift, self.grippers.held)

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
            hit = self.contacts.penetrated(body)
            if hit is not None:
                back = (pos[0] + dx * reached / steps, pos[1] + dy * reached / steps, pos[2])
                p.resetBasePositionAndOrientation(body, back, orn, physicsClientId=self.client)
                return (f"stopped after {length * reached / steps * 1e3:.1f} of "
                        f"{length * 1e3:.1f} mm against {hit}")
            reached = k
        return None

    def _execute(self, request: ExecuteRequest) -> ExecuteAck:
        agent = request.agent
        if agent == BASE_AGENT and BASE_AGENT in self.model.agents:
            return self._drive(request)
        if agent not in self.model.arm_agents:
            return _ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                        f"{agent!r} is not an agent of the robot "
                        f"({', '.join(self.model.agents)})")
        problem = self._check_trajectory(request) or self._check_gripper(request)
        if problem is not None:
            reason, detail = problem
            return _ack(request, Outcome.REJECTED, reason, detail)
        path = self._interpolate(agent, request)
        grips = self.grippers.grips
        grip = grips.get(agent)
        if path and grip is not None and any(
                a != agent and g.object_id == grip.object_id for a, g in grips.items()):
            return _ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                        f"{grip.object_id} is held by both arms: one must release it before "
                        "either moves")
        if request.gripper_after is GripperCommand.GRASP and grip is None:
            assert request.object_id is not None
            collision = self.grippers.preshape(agent, request.object_id, request.gripper_gap_m)
            if collision is not None:
                return _ack(request, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                            f"opening the gripper: {collision}", collision)
        stopped = self._move(agent, path)
        if stopped is not None:
            where, contact = stopped
            return _ack(request, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                        f"{where}: {contact}; stopped at the step before", contact)
        if request.gripper_after is GripperCommand.GRASP:
            assert request.object_id is not None
            return self._grasp(request, agent, request.object_id)
        if request.gripper_after is GripperCommand.RELEASE:
            return self._release(request, agent)
        return _ack(request, Outcome.SUCCEEDED)

    def _drive(self, request: ExecuteRequest) -> ExecuteAck:
        """Drive the base along the trajectory, carrying whatever the grippers hold; stop
        before the first step that collides."""
        given = request.trajectory.joint_names
        base_joints = list(self.model.base_joints)
        if list(given) != base_joints:
            return _ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                        f"base trajectory joints {given} are not {base_joints}")
        if request.gripper_after is not GripperCommand.NONE:
            return _ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                        "the base has no gripper")
        for k, point in enumerate(request.trajectory.points):
            if len(point) != 3 or not all(map(math.isfinite, point)):
                return _ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                            f"point {k} is not 3 finite numbers (x, y, yaw)")
            if self.room is not None and not (self.room[0] <= point[0] <= self.room[1]
                                              and self.room[2] <= point[1] <= self.room[3]):
                return _ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                            f"point {k} ({point[0]:.4g}, {point[1]:.4g}) is outside the "
                            f"room {list(self.room)}")
        try:
            path = base_steps(self.robot.base, request.trajectory.points,
                              self.model.base_step_m, self.model.base_turn_rad)
        except ValueError as error:
            return _ack(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST, str(error))
        last = self.robot.base
        before = self._contacts(BASE_AGENT)
        for k, pose in enumerate(path):
            self._set_base(pose)
            hit = self._collision(BASE_AGENT, before)
            if hit is not None:
                self._set_base(last)
                return _ack(request, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                            f"step {k + 1} of {len(path)}: {hit}; stopped at the step before",
                            hit)
            last = (pose[0], pose[1], pose[2])
        return _ack(request, Outcome.SUCCEEDED)

    def _set_base(self, pose: Sequence[float]) -> None:
        self.robot.set_base(pose)
        for agent in self.grippers.grips:
            self.grippers.carry(agent)

    def _check_trajectory(self, request: ExecuteRequest) -> tuple[FailureReason, str] | None:
        names = self.robot.arm_joint_names(request.agent)
        given = request.trajectory.joint_names
        if sorted(given) != sorted(names):
            return FailureReason.INVALID_REQUEST, (
                f"trajectory joints {given} are not the {len(names)} joints of "
                f"{request.agent}")
        low, high = self.robot.limits(request.agent)
        order = [given.index(n) for n in names]
        continuous = [self.robot.is_continuous(j) for j in self.robot.arm_joints(request.agent)]
        for k, point in enumerate(request.trajectory.points):
            if len(point) != len(names) or not all(map(math.isfinite, point)):
                return FailureReason.INVALID_REQUEST, (f"point {k} is not {len(names)} finite "
                                                       "positions")
            for i, col in enumerate(order):
                v = point[col]
                if continuous[i]:  # planned within two turns (CONTINUOUS_RANGE)
                    low_i, high_i = -CONTINUOUS_RANGE, CONTINUOUS_RANGE
                else:
                    low_i, high_i = low[i], high[i]
                if not low_i - LIMIT_TOLERANCE_RAD <= v <= high_i + LIMIT_TOLERANCE_RAD:
                    return FailureReason.INVALID_REQUEST, (
                        f"point {k}: {names[i]} = {v:.4f} outside [{low_i:.4f}, {high_i:.4f}]")
        return None

    def _check_gripper(self, request: ExecuteRequest) -> tuple[FailureReason, str] | None:
        command, oid, gap = request.gripper_after, request.object_id, request.gripper_gap_m
        widest = self.model.arm(request.agent).gripper.max_gap
        if gap is not None and not 0.0 <= gap <= widest:
            return FailureReason.INVALID_REQUEST, (
                f"gripper gap {gap} m outside [0, {widest}]")
        if command is not GripperCommand.GRASP:
            return None
        if oid is None:
            return FailureReason.INVALID_REQUEST, "grasp without an object_id"
        obj = self._objects.get(oid)
        if obj is None:
            return FailureReason.UNKNOWN_OBJECT, f"no object {oid!r} in the world"
        if obj.category in self.fixtures or obj.shape is None:
            return FailureReason.INVALID_REQUEST, f"{oid} ({obj.category}) cannot be grasped"
        held = self.holding(request.agent)
        if held is not None and held != oid:
            return FailureReason.INVALID_REQUEST, f"{request.agent} already holds {held}"
        return None

    def _interpolate(self, agent: str, request: ExecuteRequest) -> list[list[float]]:
        """Configurations from where the arm is through every point (``joint_steps``); the
        first point is reached from the current position (a controller does not jump)."""
        names = self.robot.arm_joint_names(agent)
        order = [request.trajectory.joint_names.index(n) for n in names]
        points = [[point[c] for c in order] for point in request.trajectory.points]
        return joint_steps(self.robot.get_arm(agent), points, self.model.arm(agent).step_rad)

    def _move(self, agent: str, path: Sequence[Sequence[float]]) -> tuple[str, Contact] | None:
        """Follow ``path``; on the first colliding step go back one step and say which step
        and what hit."""
        last = self.robot.get_arm(agent)
        before = self._contacts(agent)
        for k, q in enumerate(path):
            self._set_arm(agent, q)
            hit = self._collision(agent, before)
            if hit is not None:
                self._set_arm(agent, last)
                return f"step {k + 1} of {len(path)}", hit
            last = list(q)
        return None

    def _set_arm(self, agent: str, q: Sequence[float]) -> None:
        self.robot.set_arm(agent, q)
        self.grippers.carry(agent)

    def _contacts(self, agent: str) -> dict[tuple[str, str], float]:
        """How deep each pair of what ``agent`` moves, or what it carries, penetrates
        (``Contacts.deepest``)."""
        return self.contacts.deepest(agent, self.grippers.held_bodies(agent))

    def _collision(self, agent: str, before: Mapping[tuple[str, str], float] | None = None
                   ) -> Contact | None:
        """The deepest contact of what ``agent`` moves that is a hit (``Contacts.collision``)."""
        return self.contacts.collision(agent, self.grippers.held_bodies(agent), before)

    # --- gripper --------------------------------------------------------------------------

    def _grasp(self, request: ExecuteRequest, agent: str, oid: str) -> ExecuteAck:
        if self.holding(agent) == oid:
            return _ack(request, Outcome.SUCCEEDED, detail=f"{agent} already holds {oid}")
        failed = self.grippers.grasp(agent, oid, self.disturber.slips)
        if failed is not None:
            return _ack(request, Outcome.FAILED, FailureReason.NOT_HELD, failed)
        return _ack(request, Outcome.SUCCEEDED)

    def _release(self, request: ExecuteRequest, agent: str) -> ExecuteAck:
        grip = self.grippers.grips.get(agent)
        if request.object_id is not None and (grip is None or grip.object_id != request.object_id):
            return _ack(request, Outcome.FAILED, FailureReason.NOT_HELD,
                        f"{agent} does not hold {request.object_id}")
        gap = request.gripper_gap_m
        if gap is None and grip is not None:
            gap = self.grippers.open_gap(grip.object_id)
        hit = None if gap is None else self.grippers.set_fingers(agent, gap)
        if hit is not None:
            return _ack(request, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                        f"opening the gripper: {hit}", hit)
        if grip is None:
            return _ack(request, Outcome.SUCCEEDED, detail=f"{agent} held nothing")
        self.grippers.let_go(agent)
        return _ack(request, Outcome.SUCCEEDED)

    # --- camera ---------------------------------------------------------------------------

    def camera_frame(self) -> CameraFrame:
        """Render the head camera (``HeadCamera.frame``); ValueError for a robot without a
        camera."""
        if self._camera is None:
            raise ValueError(f"the {self.model.name} has no camera")
        return self._camera.frame()
