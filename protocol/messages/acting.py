"""Acting on the world: the Task Planner's hyper-arc requests to the TMP Interface, motion
planning (one planner per agent), the robot's execution and ground truth, lab devices."""

from __future__ import annotations

import enum
from typing import Annotated

import msgspec
from msgspec import Meta

from eaog.protocol.messages.core import (
    MAX_ITEMS,
    MAX_JOINTS,
    MAX_POINTS,
    MAX_ROBOTS,
    Action,
    ActionId,
    Clearance,
    Configuration,
    Count,
    FailureReason,
    Id,
    Ids,
    JointValue,
    Outcome,
    Pose,
    Stamp,
    _named_positions,
)
from eaog.protocol.messages.world import Fact, ObjectState

# --- task planner -> TMP interface ----------------------------------------------------------


#: Requests an ``ActionRequest`` may name ahead (more is refused as input).
MAX_NEXT = 2


class NextRequest(msgspec.Struct, frozen=True):
    """A request the Task Planner will send after the current one: its id and hyper-arc,
    a hint the TMP Interface grounds and plans while the robot executes the current one.
    Nothing is ever executed from a hint."""

    request_id: ActionId
    graph_index: Count
    hyperarc: Id
    actions: Annotated[list[Action], Meta(max_length=64)]


class ActionRequest(msgspec.Struct, frozen=True, tag="action_request"):
    """Ask the TMP Interface to ground, plan and execute the ordered actions of one
    hyper-arc. Atomic: every action is planned before any is executed."""

    request_id: ActionId
    graph_index: Count
    hyperarc: Id
    actions: Annotated[list[Action], Meta(max_length=64)]
    #: The requests that follow if this one succeeds, in order: the next one, then the one
    #: the planner turns to should that one be infeasible (a place out of reach, then the
    #: handover). At most ``MAX_NEXT``.
    next: list[NextRequest] = []
    #: The SHA-256 of the graph file the hyper-arc comes from (its approval is on
    #: ``MissionGraph``).
    graph_sha256: str = ""
    #: The requests still running when this one was sent: hyper-arcs of other robots the
    #: planner dispatched before it and had no answer to yet (a re-decision replays the
    #: answers in the order the planner took them up). At most one per robot.
    alongside: Annotated[list[ActionId], Meta(max_length=16)] = []


class Displaced(msgspec.Struct, frozen=True):
    """An object seen off the place the symbolic state holds it at: the KB's placement fact
    says ``place``, and its perceived pose stands ``off_m`` from where that place puts it
    (a ring off its rod's axis, a container pushed off its home). What the graph's
    ``[[recovery]]`` hyper-arcs of its ``category`` answer."""

    object: Id
    category: str
    place: Id
    off_m: float
    #: The place it stands at now, where a recovery picks it from: ``place`` itself when it
    #: stands at no other (a ring is still on its rod; a box at no place is still believed
    #: at its own).
    seen_at: Id = ""
    #: The scene's area from which the base works ``place`` ("" in a scene without areas):
    #: where a recovery drives first.
    area: Id = ""

    def describe(self) -> str:
        where = f" (at {self.seen_at})" if self.seen_at and self.seen_at != self.place else ""
        return f"{self.object} seen {self.off_m * 1000:.0f} mm off {self.place}{where}"


class Alike(msgspec.Struct, frozen=True):
    """Another robot for whom a hyper-arc's geometric verdict holds as well: a robot of the
    same robot file, the same actions by its agents (``agents``: each agent of the request
    that robot's of the same part), in the world as it is."""

    robot: Id
    agents: Annotated[dict[Id, Id], Meta(max_length=64)]


class ActionResult(msgspec.Struct, frozen=True, tag="action_result"):
    request_id: str
    outcome: Outcome
    reason: FailureReason = FailureReason.NONE
    failed_action: int | None = None
    detail: str = ""
    motion_planning_s: float = 0.0
    attempts: int = 0
    #: What the looks after the hyper-arc found off its place (see ``Displaced``).
    displaced: list[Displaced] = []
    #: How long its robot waited for another robot's space (s): planned and still, for
    #: the space another robot's hyper-arc held, or refused, for another robot to get out
    #: of its way. A robot's waiting, not its grounding.
    waited_s: Annotated[float, Meta(ge=0.0)] = 0.0
    #: The robots alike for whom a ``no_ik`` holds too (the TMP Interface would answer
    #: their same request with it at once): the Task Planner strikes theirs out unasked.
    alike: Annotated[list[Alike], Meta(max_length=MAX_ROBOTS)] = []
    #: How long the TMP Interface took over the request (s), its ``waited_s`` included: with
    #: the actions it ran, its robot's pace (a robot behind a slow link is slower).
    wall_s: Annotated[float, Meta(ge=0.0)] = 0.0


# --- motion planning (one planner per agent) ------------------------------------------------


class JointGoal(msgspec.Struct, frozen=True, tag="joint_goal"):
    positions: Configuration


class PoseGoal(msgspec.Struct, frozen=True, tag="pose_goal"):
    """An end-effector (or base) target; the planner solves IK or samples goals itself."""

    pose: Pose
    position_tolerance_m: Annotated[float, Meta(gt=0.0, le=1.0)] = 0.005
    orientation_tolerance_rad: Annotated[float, Meta(gt=0.0, le=3.15)] = 0.05


class AttachedObject(msgspec.Struct, frozen=True):
    """An object held by the agent, moving rigidly with its tool frame during planning."""

    object_id: Id
    grasp: Pose


class PlanRequest(msgspec.Struct, frozen=True, tag="plan_request"):
    """Plan one motion of one agent in the world of KB revision ``kb_revision``, changed by
    ``object_poses`` and ``joints`` (the state the motion starts from when earlier motions
    of the same hyper-arc are planned but not yet executed: the other arm's configuration,
    a disk already moved)."""

    request_id: Id
    agent: Id
    start: Configuration
    goal: JointGoal | PoseGoal
    planner: Id = "RRTConnect"
    #: What one request may cost a planner (s): its work is bounded per request.
    time_limit_s: Annotated[float, Meta(gt=0.0, le=120.0)] = 5.0
    kb_revision: Count = 0
    attached: AttachedObject | None = None
    seed: Annotated[int, Meta(ge=0, le=2**32 - 1)] | None = None
    object_poses: Annotated[dict[Id, Pose], Meta(max_length=MAX_ITEMS)] = {}
    joints: Annotated[dict[Id, JointValue], Meta(max_length=MAX_JOINTS)] = {}
    simplify: bool = True
    #: Distance the arm keeps from what the other arm holds and from ``keep_clear`` (free
    #: motions, and motions near objects whose poses perception measured to a few mm).
    clearance_m: Clearance = 0.0
    keep_clear: Ids = []
    #: Distance the attached object keeps from every other object (a box or cylinder
    #: carried past its neighbours, whose poses perception measured to within the KB's gate).
    held_clearance_m: Clearance = 0.0
    #: For the base: what the hands hold, each pose in the base's frame (it moves with it).
    carried: Annotated[list[AttachedObject], Meta(max_length=8)] = []
    #: What the other arm holds when the motion starts (its contacts with that arm's
    #: gripper are the other arm's business): the plan's state says, not the KB, which has
    #: not seen the grasps and releases planned before this motion.
    other_held: Id | None = None


class Trajectory(msgspec.Struct, frozen=True):
    joint_names: Annotated[list[Id], Meta(max_length=MAX_JOINTS)]
    points: Annotated[list[Configuration], Meta(max_length=MAX_POINTS)]


class PlanResult(msgspec.Struct, frozen=True, tag="plan_result"):
    request_id: str
    agent: str
    outcome: Outcome
    reason: FailureReason = FailureReason.NONE
    trajectory: Trajectory | None = None
    planning_s: float = 0.0
    attempts: int = 1
    planner: str = "RRTConnect"
    detail: str = ""


# --- robot ----------------------------------------------------------------------------------


class GripperCommand(enum.StrEnum):
    NONE = "none"
    GRASP = "grasp"
    RELEASE = "release"


class ExecuteRequest(msgspec.Struct, frozen=True, tag="execute_request"):
    """Run one trajectory on the robot. Executed at most once per ``request_id``."""

    request_id: Id
    agent: Id
    trajectory: Trajectory
    gripper_after: GripperCommand = GripperCommand.NONE
    object_id: Id | None = None
    #: How wide RELEASE opens the fingers, or GRASP opens them before the motion (default:
    #: the object's width and a centimetre).
    gripper_gap_m: Clearance | None = None


class JointStates(msgspec.Struct, frozen=True, tag="joint_states"):
    stamp: Stamp
    names: Annotated[list[Id], Meta(max_length=MAX_JOINTS)]
    positions: Configuration

    def __post_init__(self) -> None:
        _named_positions(self.names, self.positions)



class ExecuteAck(msgspec.Struct, frozen=True, tag="execute_ack"):
    request_id: str
    outcome: Outcome
    reason: FailureReason = FailureReason.NONE
    detail: str = ""
    #: The joints measured once the command ended (done or stopped short), so the caller
    #: need not ask for them: on a slow link every round trip to the robot counts. None
    #: from a robot that restarted since (its ledger keeps the ack without them).
    joints: JointStates | None = None
    #: What a motion stopped short hit: the two links or objects of its deepest contact
    #: (a finger and the object it was closing around: the belief of it is wrong).
    hit: Annotated[list[Id], Meta(max_length=2)] = []
    #: How long the motion takes on the robot, at its speed limits (s): a simulator that
    #: executes at once says how long the real one would take. 0: none done (or stopped
    #: short, where the time to the stop is not counted).
    motion_s: Annotated[float, Meta(ge=0.0)] = 0.0


class RobotStateQuery(msgspec.Struct, frozen=True, tag="robot_state_query"):
    """Ask the robot for its measured joints (answered with ``JointStates``)."""

    request_id: str


class TruthRequest(msgspec.Struct, frozen=True, tag="truth_request"):
    """Evaluation only, answered by the simulator: where objects really were when the frame
    stamped ``frame`` was taken (``None``: now). No service that decides ever asks it."""

    request_id: str
    frame: Stamp | None = None


class AppliedDisturbance(msgspec.Struct, frozen=True):
    """A disturbance the simulator applied to the ground truth (``services/disturb``):
    its kind, the object, when (``after look 3``, ``grasp 5``, ``at the start``) and what."""

    kind: str
    object: str
    when: str
    detail: str = ""


class GroundTruth(msgspec.Struct, frozen=True, tag="ground_truth"):
    request_id: str
    stamp: Stamp
    frame: Stamp | None = None
    objects: list[ObjectState] = []
    stacks: dict[str, list[int]] = {}
    found: bool = True  # False: the frame is older than the simulator remembers
    #: Every disturbance applied so far (evaluation only, like the rest of the truth).
    disturbances: list[AppliedDisturbance] = []


# --- devices (lab equipment as agents) ------------------------------------------------------


class DeviceCommand(enum.StrEnum):
    START = "start"  # begin a cycle on what is inside; answered at once
    STATUS = "status"  # is a cycle running, and what did the last one make true


class DeviceRequest(msgspec.Struct, frozen=True, tag="device_request"):
    """Ask a device to start its cycle (``action``, e.g. ``sterilise``, on ``objects``, each
    of which must be inside it), or how it is doing."""

    request_id: Id
    device: Id
    command: DeviceCommand
    action: Id = ""
    objects: Annotated[list[Id], Meta(max_length=64)] = []


class DeviceAck(msgspec.Struct, frozen=True, tag="device_ack"):
    """The device's answer. ``running``: a cycle is under way (``remaining_s`` left);
    ``facts``: what the last finished cycle made true, in the KB at ``kb_revision``."""

    request_id: str
    device: str
    outcome: Outcome
    reason: FailureReason = FailureReason.NONE
    detail: str = ""
    running: bool = False
    remaining_s: float = 0.0
    cycles: int = 0
    facts: list[Fact] = []
    kb_revision: int = -1
