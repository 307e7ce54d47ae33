"""One robot in the simulated world: its body, hands, camera and ledger of executed requests,
and how its requests are carried out against everything else in the world's physics client
(the scene's bodies and the other robots). The world (``sim.py``) owns the client, the
objects and the disturbances, and holds one of these per robot of the scene.

Motion is kinematic (no dynamics are stepped): an arm follows its trajectory in steps of at
most its ``step_rad``, a holonomic base its drive (the model's ``base_joints``) in steps of at
most its ``base_step_m`` and ``base_turn_rad``, and either stops before the first step that
penetrates anything by more than ``contact.CONTACT_TOLERANCE_M`` (the whole robot and
everything it holds move with the base).
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence

import msgspec

from eaog.protocol.messages import (
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    GripperCommand,
    ObjectState,
    Outcome,
)
from eaog.services.pr2.camera import CameraFrame
from eaog.services.pr2.grasp import grip_width, opening_for_wall
from eaog.services.pr2.model import (
    BASE_AGENT,
    CONTINUOUS_RANGE,
    RobotBody,
    base_steps,
    disable_srdf_pairs,
    joint_steps,
    max_gripper_gap,
)
from eaog.services.world.camera import HeadCamera, aim_head
from eaog.services.world.contact import Contact, Contacts, RobotBodies
from eaog.services.world.gripper import Grippers

#: Joint positions may exceed a limit by this much (planner round-off).
LIMIT_TOLERANCE_RAD = 1e-4
#: Acks remembered for at-most-once execution; retries arrive long before this many others.
ACK_MEMORY = 4096

#: Told each step's time at the robot's speed limits (s) before the step is taken: the
#: world's clock (``node.py``: it lets other motions go on while it waits).
Pace = Callable[[float], None]


def at_once(step_s: float) -> None:
    """The simulator's own pace: no step waits."""


def digest(request: ExecuteRequest) -> str:
    return hashlib.sha256(msgspec.json.encode(request)).hexdigest()


def ack_of(request: ExecuteRequest, outcome: Outcome,
           reason: FailureReason = FailureReason.NONE, detail: str = "",
           hit: Contact | None = None) -> ExecuteAck:
    return ExecuteAck(request_id=request.request_id, outcome=outcome, reason=reason,
                      detail=detail, hit=list(hit.between) if hit is not None else [])


class Embodied:
    """A robot of the scene, ``body`` (loaded in the world's physics ``client``).
    ``bodies`` and ``objects`` are the world's (shared, by object id); ``robots`` the world's
    robot bodies (shared: the others are what this one must not hit); ``labels`` names every
    body of the world for the camera's segmentation (shared, by body id); ``room`` the floor
    ``[x_min, x_max, y_min, y_max]`` its base never leaves; ``fixtures`` the categories that
    never move; ``slips`` whether a grasp of an object slips (the world's disturbance
    plan)."""

    def __init__(self, client: int, robot_id: str, body: RobotBody, bodies: Mapping[str, int],
                 objects: Mapping[str, ObjectState], robots: RobotBodies,
                 labels: Mapping[int, str], fixtures: frozenset[str],
                 room: tuple[float, ...] | None, slips: Callable[[str], bool]) -> None:
        self.id = robot_id
        self.client = client
        self.model = model = body.model
        self.room = room
        self.fixtures = fixtures
        self._objects = objects
        self._slips = slips
        self.robot = body
        disable_srdf_pairs(self.robot)
        aim_head(self.robot)
        #: Opening at start: wide enough for every graspable object.
        self.open_gap = opening_for_wall(max(
            (grip_width(o.shape) for o in objects.values()
             if o.shape is not None and o.category not in fixtures), default=0.0),
            max_gripper_gap(model))
        for agent in model.arm_agents:
            self.robot.set_gripper_gap(agent, self.open_gap)
        self.contacts = Contacts(client, self.robot, bodies, robots)
        #: What each arm holds (``Grippers.grips``, in grasp order).
        self.grippers = Grippers(client, self.robot, bodies, objects, self.contacts)
        #: Request id -> digest of the request and its ack (the digest tells a retry from an
        #: id reused for another request, and is what a saved state keeps).
        self.acks: OrderedDict[str, tuple[str, ExecuteAck]] = OrderedDict()
        self._camera = (HeadCamera(client, self.robot, labels, model.cameras[0])
                        if model.cameras else None)

    def holding(self, agent: str) -> str | None:
        return self.grippers.holding(agent)

    def camera_frame(self) -> CameraFrame:
        """Render the robot's camera (``HeadCamera.frame``); ValueError for a robot without
        a camera."""
        if self._camera is None:
            raise ValueError(f"the {self.model.name} has no camera")
        return self._camera.frame()

    # --- execution ------------------------------------------------------------------------

    def execute(self, request: ExecuteRequest, pace: Pace = at_once) -> ExecuteAck:
        """Run ``request`` once, each step told to ``pace`` first. Not a reply cache (the
        node's answers retries): the robot's own ledger of what it executed, so that no id
        moves the arm twice even past the node cache's reach, and an id reused for a
        different trajectory is refused as a duplicate instead of being mistaken for a
        retry."""
        key = digest(request)
        seen = self.acks.get(request.request_id)
        if seen is not None:
            first, ack = seen
            if first == key:
                return ack
            return ack_of(request, Outcome.REJECTED, FailureReason.DUPLICATE,
                          f"request id {request.request_id!r} was used for a different "
                          "request")
        ack = self._execute(request, pace)
        if ack.outcome is Outcome.SUCCEEDED and len(request.trajectory.points) > 1:
            ack = msgspec.structs.replace(ack, motion_s=self.model.motion_s(
                request.agent, request.trajectory.joint_names, request.trajectory.points))
        self.acks[request.request_id] = (key, ack)
        if len(self.acks) > ACK_MEMORY:
            self.acks.popitem(last=False)
        return ack

    def _execute(self, request: ExecuteRequest, pace: Pace) -> ExecuteAck:
        agent = request.agent
        if agent == BASE_AGENT and BASE_AGENT in self.model.agents:
            return self._drive(request, pace)
        if agent not in self.model.arm_agents:
            return ack_of(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                          f"{agent!r} is not an agent of the robot "
                          f"({', '.join(self.model.agents)})")
        problem = self._check_trajectory(request) or self._check_gripper(request)
        if problem is not None:
            reason, detail = problem
            return ack_of(request, Outcome.REJECTED, reason, detail)
        path = self._interpolate(agent, request)
        grips = self.grippers.grips
        grip = grips.get(agent)
        if path and grip is not None and any(
                a != agent and g.object_id == grip.object_id for a, g in grips.items()):
            return ack_of(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                          f"{grip.object_id} is held by both arms: one must release it "
                          "before either moves")
        if request.gripper_after is GripperCommand.GRASP and grip is None:
            assert request.object_id is not None
            collision = self.grippers.preshape(agent, request.object_id, request.gripper_gap_m)
            if collision is not None:
                return ack_of(request, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                              f"opening the gripper: {collision}", collision)
        stopped = self._move(agent, path, pace)
        if stopped is not None:
            where, contact = stopped
            return ack_of(request, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                          f"{where}: {contact}; stopped at the step before", contact)
        if request.gripper_after is GripperCommand.GRASP:
            assert request.object_id is not None
            return self._grasp(request, agent, request.object_id)
        if request.gripper_after is GripperCommand.RELEASE:
            return self._release(request, agent)
        return ack_of(request, Outcome.SUCCEEDED)

    def _drive(self, request: ExecuteRequest, pace: Pace) -> ExecuteAck:
        """Drive the base along the trajectory, carrying whatever the grippers hold; stop
        before the first step that collides."""
        given = request.trajectory.joint_names
        base_joints = list(self.model.base_joints)
        if list(given) != base_joints:
            return ack_of(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                          f"base trajectory joints {given} are not {base_joints}")
        if request.gripper_after is not GripperCommand.NONE:
            return ack_of(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                          "the base has no gripper")
        for k, point in enumerate(request.trajectory.points):
            if len(point) != 3 or not all(map(math.isfinite, point)):
                return ack_of(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                              f"point {k} is not 3 finite numbers (x, y, yaw)")
            if self.room is not None and not (self.room[0] <= point[0] <= self.room[1]
                                              and self.room[2] <= point[1] <= self.room[3]):
                return ack_of(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST,
                              f"point {k} ({point[0]:.4g}, {point[1]:.4g}) is outside the "
                              f"room {list(self.room)}")
        try:
            path = base_steps(self.robot.base, request.trajectory.points,
                              self.model.base_step_m, self.model.base_turn_rad)
        except ValueError as error:
            return ack_of(request, Outcome.REJECTED, FailureReason.INVALID_REQUEST, str(error))
        last = self.robot.base
        before = self._contacts(BASE_AGENT)
        for k, pose in enumerate(path):
            pace(self.model.motion_s(BASE_AGENT, base_joints, [last, pose]))
            self._set_base(pose)
            hit = self._collision(BASE_AGENT, before)
            if hit is not None:
                self._set_base(last)
                return ack_of(request, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                              f"step {k + 1} of {len(path)}: {hit}; stopped at the step "
                              "before", hit)
            last = (pose[0], pose[1], pose[2])
        return ack_of(request, Outcome.SUCCEEDED)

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

    def _move(self, agent: str, path: Sequence[Sequence[float]], pace: Pace
              ) -> tuple[str, Contact] | None:
        """Follow ``path``; on the first colliding step go back one step and say which step
        and what hit."""
        last = self.robot.get_arm(agent)
        names = self.robot.arm_joint_names(agent)
        before = self._contacts(agent)
        for k, q in enumerate(path):
            pace(self.model.motion_s(agent, names, [last, q]))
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
            return ack_of(request, Outcome.SUCCEEDED, detail=f"{agent} already holds {oid}")
        failed = self.grippers.grasp(agent, oid, self._slips)
        if failed is not None:
            return ack_of(request, Outcome.FAILED, FailureReason.NOT_HELD, failed)
        return ack_of(request, Outcome.SUCCEEDED)

    def _release(self, request: ExecuteRequest, agent: str) -> ExecuteAck:
        grip = self.grippers.grips.get(agent)
        if request.object_id is not None and (grip is None or grip.object_id != request.object_id):
            return ack_of(request, Outcome.FAILED, FailureReason.NOT_HELD,
                          f"{agent} does not hold {request.object_id}")
        gap = request.gripper_gap_m
        if gap is None and grip is not None:
            gap = self.grippers.open_gap(grip.object_id)
        hit = None if gap is None else self.grippers.set_fingers(agent, gap)
        if hit is not None:
            return ack_of(request, Outcome.FAILED, FailureReason.EXECUTION_COLLISION,
                          f"opening the gripper: {hit}", hit)
        if grip is None:
            return ack_of(request, Outcome.SUCCEEDED, detail=f"{agent} held nothing")
        self.grippers.let_go(agent)
        return ack_of(request, Outcome.SUCCEEDED)
