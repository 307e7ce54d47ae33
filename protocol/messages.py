"""The message catalogue: every value that crosses a process boundary in eaog.

Wire rules: a field added later gets a default, a field never changes its
type, and wire types never forbid unknown fields, so an older decoder reads a newer message.
Optional values are ``X | None``; enums are defined once, here. Times are ``Stamp`` (seconds
and nanoseconds, as Foxglove expects) because int64 nanoseconds lose precision in JSON
readers.
"""

from __future__ import annotations

import enum
import math
from typing import Annotated, ClassVar, Final

import msgspec
from msgspec import Meta

# --- bounds ---------------------------------------------------------------------------------
#
# Every number and string a service reads from another is bounded here, once: decoding
# refuses what is out of bounds (a typed ``Rejected`` answer), so no service code ever sees a
# NaN, an infinity, a 10 km goal or a control character in an id. A scene's room is at most
# 100 m across (``eaog graph check``), so coordinates within 1 km leave every room a margin;
# what only a service knows (this room, this robot's joint limits) it checks itself.

#: Coordinates (m) on the wire.
MAX_COORD_M: Final = 1000.0
#: Sizes (m): extents, radii, heights.
MAX_SIZE_M: Final = 100.0
#: Joint positions (rad, or m for prismatic and base joints).
MAX_JOINT: Final = 1000.0
#: Items of one list (facts, objects, detections, actions...), and of a trajectory.
MAX_ITEMS: Final = 10_000
MAX_POINTS: Final = 20_000
#: Joints of one configuration.
MAX_JOINTS: Final = 256
#: Characters of an id (object, request, agent, frame...) and of a free text.
MAX_ID: Final = 256
MAX_TEXT: Final = 65_536

Coord = Annotated[float, Meta(ge=-MAX_COORD_M, le=MAX_COORD_M)]
#: A unit quaternion's component (with room for rounding).
Component = Annotated[float, Meta(ge=-1.0 - 1e-6, le=1.0 + 1e-6)]
Extent = Annotated[float, Meta(ge=0.0, le=MAX_SIZE_M)]
JointValue = Annotated[float, Meta(ge=-MAX_JOINT, le=MAX_JOINT)]
Fraction = Annotated[float, Meta(ge=0.0, le=1.0)]
#: A distance kept or tolerated (m).
Clearance = Annotated[float, Meta(ge=0.0, le=1.0)]
Seconds = Annotated[float, Meta(ge=0.0, le=86_400.0)]
Count = Annotated[int, Meta(ge=0, le=10**9)]
#: An id: printable ASCII, no control characters, bounded.
_PRINTABLE: Final = r"^[\x20-\x7e]*$"
Id = Annotated[str, Meta(max_length=MAX_ID, pattern=_PRINTABLE)]
Text = Annotated[str, Meta(max_length=MAX_TEXT)]
#: The ids others derive theirs from, shorter so that every derived id stays an ``Id``: a
#: mission's name and request (its hyper-arc requests are ``MISSION-N``), and a hyper-arc's
#: request (its plans' ids add some 40 characters, their executions a few more).
RootId = Annotated[str, Meta(max_length=MAX_ID // 2, pattern=_PRINTABLE)]
ActionId = Annotated[str, Meta(max_length=3 * MAX_ID // 4, pattern=_PRINTABLE)]
Ids = Annotated[list[Id], Meta(max_length=MAX_ITEMS)]
Configuration = Annotated[list[JointValue], Meta(max_length=MAX_JOINTS)]


def _named_positions(names: list[str], positions: list[float]) -> None:
    """A configuration names each joint once and gives each a position (every reader zips
    the two)."""
    if len(names) != len(positions):
        raise ValueError(f"{len(names)} joint names for {len(positions)} positions")
    if len(set(names)) != len(names):
        raise ValueError("a joint named twice")


class Stamp(msgspec.Struct, frozen=True):
    """A wall-clock time split like Foxglove's ``time`` type."""

    sec: Annotated[int, Meta(ge=0, le=2**40)]
    nsec: Annotated[int, Meta(ge=0, le=999_999_999)] = 0

    @classmethod
    def from_ns(cls, ns: int) -> Stamp:
        return cls(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def to_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


class Vec3(msgspec.Struct, frozen=True):
    x: Coord
    y: Coord
    z: Coord

    def nonnegative(self) -> bool:
        """Whether it can be a size (no component below zero)."""
        return min(self.x, self.y, self.z) >= 0.0


class Quat(msgspec.Struct, frozen=True):
    """A unit quaternion, scalar last (pybullet's order)."""

    x: Component = 0.0
    y: Component = 0.0
    z: Component = 0.0
    w: Component = 1.0

    def __post_init__(self) -> None:
        # A rotation is a unit quaternion: one of norm 0 (all -0.0) or 2 is none.
        norm = math.sqrt(self.x * self.x + self.y * self.y + self.z * self.z + self.w * self.w)
        if not abs(norm - 1.0) <= 1e-3:
            raise ValueError(f"a rotation is a unit quaternion, this one's norm is {norm:.6g}")


class Pose(msgspec.Struct, frozen=True):
    position: Vec3
    orientation: Quat = Quat()
    frame: Id = "world"


# --- shared enums ---------------------------------------------------------------------------


class AgentKind(enum.StrEnum):
    """What sort of body an agent is: decides which actions it may carry out."""

    ARM = "arm"
    BASE = "base"
    DEVICE = "device"


class ActionKind(enum.StrEnum):
    """Every symbolic action the TMP Interface can ground. Graph files may name only these."""

    PICK = "pick"
    PLACE = "place"
    GIVE = "give"
    TAKE = "take"
    NAVIGATE = "navigate"
    STERILISE = "sterilise"
    INCUBATE = "incubate"


class ActionSignature(msgspec.Struct, frozen=True):
    """The named parameters an action takes and the kinds of agent that can perform it."""

    params: tuple[str, ...]
    agent_kinds: tuple[AgentKind, ...]


ACTION_SIGNATURES: dict[ActionKind, ActionSignature] = {
    ActionKind.PICK: ActionSignature(("object", "at"), (AgentKind.ARM,)),
    ActionKind.PLACE: ActionSignature(("object", "at"), (AgentKind.ARM,)),
    ActionKind.GIVE: ActionSignature(("object", "to"), (AgentKind.ARM,)),
    ActionKind.TAKE: ActionSignature(("object", "from"), (AgentKind.ARM,)),
    ActionKind.NAVIGATE: ActionSignature(("to",), (AgentKind.BASE,)),
    ActionKind.STERILISE: ActionSignature(("object",), (AgentKind.DEVICE,)),
    ActionKind.INCUBATE: ActionSignature(("object",), (AgentKind.DEVICE,)),
}


class Outcome(enum.StrEnum):
    """How an attempt ended; shared by action, motion-plan and execution replies."""

    SUCCEEDED = "succeeded"
    INFEASIBLE = "infeasible"
    FAILED = "failed"
    REJECTED = "rejected"


class FailureReason(enum.StrEnum):
    """Why an attempt did not succeed, so the Task Planner can choose what to do next."""

    NONE = "none"
    NO_IK = "no_ik"
    NO_PATH = "no_path"
    START_IN_COLLISION = "start_in_collision"
    GOAL_IN_COLLISION = "goal_in_collision"
    TIMEOUT = "timeout"
    UNKNOWN_OBJECT = "unknown_object"
    NOT_HELD = "not_held"
    EXECUTION_COLLISION = "execution_collision"
    STALE_REVISION = "stale_revision"
    INJECTED = "injected"
    INVALID_REQUEST = "invalid_request"
    DUPLICATE = "duplicate"
    DEVICE_BUSY = "device_busy"  # a cycle is running
    DEVICE_EMPTY = "device_empty"  # nothing inside to work on
    NOT_INSIDE = "not_inside"  # an object the action names is not in the device
    NO_ROOM = "no_room"  # no free spot at a place, or a receptacle is full
    INTERNAL_ERROR = "internal_error"  # the callee's handler failed (a bug): see its log


class Rejected(msgspec.Struct, frozen=True, tag="rejected"):
    """The answer, on any reply key, to a request that could not be read (not JSON, no type
    tag, the wrong fields, too big or too deep): which request (its id from the sample's
    attachment) and what was wrong. ``Node.call`` raises ``RequestRejected`` on it."""

    request_id: str
    detail: str
    reason: FailureReason = FailureReason.INVALID_REQUEST


# --- symbolic actions -----------------------------------------------------------------------


class Action(msgspec.Struct, frozen=True):
    """One grounded-by-name symbolic action of a hyper-arc, with the agent that performs it.

    ``params`` holds the action's named arguments (object, at, to, ...) as the graph file
    gives them after instantiation; the TMP Interface resolves them against the KB.
    """

    kind: ActionKind
    agent: Id
    params: Annotated[dict[Id, Id], Meta(max_length=32)] = {}

    def label(self) -> str:
        """A stable, human-readable form, e.g. ``pick(at=rodA,object=disk1)@right_arm``."""
        args = ",".join(f"{k}={v}" for k, v in sorted(self.params.items()))
        return f"{self.kind.value}({args})@{self.agent}"


# --- perception -----------------------------------------------------------------------------


class Detection(msgspec.Struct, frozen=True):
    """An object seen by Scene Perception, with its estimated pose and uncertainty."""

    object_id: Id
    category: Id
    pose: Pose
    size: Vec3
    position_sigma_m: Annotated[float, Meta(gt=0.0, le=MAX_SIZE_M)]
    confidence: Fraction = 1.0
    points: Count = 0

    def __post_init__(self) -> None:
        if not self.size.nonnegative():
            raise ValueError(f"a size is not negative: {self.size}")


class Detections(msgspec.Struct, frozen=True, tag="detections"):
    """One frame's detections. ``stamp`` is the frame's; ``request_id`` is set when the
    detections go to the KB as a request (``kb_detect``), so a retry is applied once."""

    stamp: Stamp
    camera: Id
    detections: Annotated[list[Detection], Meta(max_length=MAX_ITEMS)] = []
    request_id: Id = ""


class KbDetectResult(msgspec.Struct, frozen=True, tag="kb_detect_result"):
    """What the KB's gate did with one frame's detections."""

    request_id: str
    revision: int
    accepted: list[str] = []
    rejected: list[str] = []
    #: Of ``rejected``, the sure detections outside the gate: a second frame that agrees
    #: moves the belief there (the object was moved), so perception looks once more.
    pending: list[str] = []
    #: Of ``accepted``, the objects moved past the gate on two agreeing frames.
    relocated: list[str] = []
    #: Of ``rejected``, those detected outside the gate, sure or not: where the KB holds
    #: them is in doubt (the goal's verification does not take their belief as seen).
    disputed: list[str] = []
    #: Why each of ``rejected`` was refused (outside the room, a jump no disturbance makes,
    #: outside the gate, not sure enough).
    why: dict[str, str] = {}


class CameraRequest(msgspec.Struct, frozen=True, tag="camera_request"):
    """Ask the robot for one frame of its head camera."""

    request_id: str


class CameraImage(msgspec.Struct, frozen=True, tag="camera_image"):
    """One RGB-D frame as three PNG images of ``width`` x ``height``: ``rgb`` 8-bit RGB,
    ``depth`` 16-bit grey in tenths of a millimetre along the optical axis, ``segmentation``
    16-bit grey holding the pybullet body id + 1 (``labels`` names the ids; 0 = background).
    ``view`` and ``projection`` are row-major 4x4 (OpenGL conventions). About 28 kB a frame
    at 320 x 240 (base64 in JSON), where raw float32 and int32 arrays made 1.1 MB."""

    request_id: str
    stamp: Stamp
    camera: str
    width: int
    height: int
    rgb: bytes
    depth: bytes
    segmentation: bytes
    labels: dict[str, str]
    view: list[float]
    projection: list[float]
    camera_pose: Pose
    near: float
    far: float
    sample_offset: tuple[float, float] = (0.0, 1.0)


class CompressedImage(msgspec.Struct, frozen=True):
    """An image in Foxglove's ``foxglove.CompressedImage`` schema (same field names and
    types, no tag), so Foxglove's Image panel shows the recording's camera: for people, not
    services. ``data`` is the camera frame's own PNG, ``format`` ``"png"``."""

    #: The schema name recordings give this type (Foxglove recognises it by name).
    schema_name: ClassVar[str] = "foxglove.CompressedImage"

    timestamp: Stamp
    frame_id: str
    data: bytes
    format: str


class PerceiveRequest(msgspec.Struct, frozen=True, tag="perceive_request"):
    """Look now (a camera frame), detect, and hand the detections to the KB."""

    request_id: str


class PerceiveResult(msgspec.Struct, frozen=True, tag="perceive_result"):
    request_id: str
    outcome: Outcome
    stamp: Stamp | None = None  # the frame's
    detected: int = 0
    accepted: int = 0
    rejected: int = 0
    kb_revision: int = 0
    detail: str = ""
    #: The objects the (last) frame detected, and those of them it saw outside the KB's
    #: gate (``KbDetectResult.disputed``).
    seen: list[str] = []
    disputed: list[str] = []
    #: Where the frame saw each disputed object (its detected centre): a goal may hold
    #: wherever it is, inside a bin it was pushed across.
    disputed_at: Annotated[dict[Id, Vec3], Meta(max_length=MAX_ITEMS)] = {}


# --- knowledge base -------------------------------------------------------------------------


class Fact(msgspec.Struct, frozen=True):
    """A symbolic predicate that holds, e.g. ``on(disk1, rodA)``."""

    predicate: Id
    args: Annotated[list[Id], Meta(max_length=16)] = []


class BoxShape(msgspec.Struct, frozen=True, tag="box"):
    half_extents: Vec3


class CylinderShape(msgspec.Struct, frozen=True, tag="cylinder"):
    radius: Extent
    height: Extent


class RingShape(msgspec.Struct, frozen=True, tag="ring"):
    """A flat ring around a hole (a Hanoi disk): it comes off its rod only when lifted over
    the rod's top."""

    inner_radius: Extent
    outer_radius: Extent
    thickness: Extent
    segments: Annotated[int, Meta(ge=3, le=256)] = 12


Shape = BoxShape | CylinderShape | RingShape


class ObjectState(msgspec.Struct, frozen=True):
    """An object of the world model; ``pose`` is the centre of its shape."""

    object_id: Id
    category: Id
    pose: Pose
    size: Vec3
    attached_to: Id | None = None
    shape: Shape | None = None
    rgba: tuple[Fraction, Fraction, Fraction, Fraction] | None = None

    def __post_init__(self) -> None:
        if not self.size.nonnegative():
            raise ValueError(f"a size is not negative: {self.size}")
        if isinstance(self.shape, BoxShape) and not self.shape.half_extents.nonnegative():
            raise ValueError(f"a box's half extents are not negative: {self.shape}")


class RobotState(msgspec.Struct, frozen=True):
    """The robot's configuration: its joints by name, the base's pose among them as the
    virtual joints ``base_x``, ``base_y`` (m) and ``base_yaw`` (rad)."""

    joint_names: Annotated[list[Id], Meta(max_length=MAX_JOINTS)] = []
    joint_positions: Configuration = []

    def __post_init__(self) -> None:
        _named_positions(self.joint_names, self.joint_positions)


class KbSnapshot(msgspec.Struct, frozen=True, tag="kb_snapshot"):
    """The whole model of the world at one revision; published on every change."""

    revision: int
    stamp: Stamp
    facts: list[Fact] = []
    objects: list[ObjectState] = []
    robot: RobotState = RobotState()
    request_id: str = ""  # the KbQuery it answers; empty when published on change


class KbQuery(msgspec.Struct, frozen=True, tag="kb_query"):
    request_id: str
    min_revision: int = 0


class KbUpdate(msgspec.Struct, frozen=True, tag="kb_update"):
    """A compare-and-set change: applied only if the KB is still at ``expected_revision``
    (None applies unconditionally, for perception's own observations)."""

    request_id: Id
    source: Id
    expected_revision: Count | None = None
    add_facts: Annotated[list[Fact], Meta(max_length=MAX_ITEMS)] = []
    remove_facts: Annotated[list[Fact], Meta(max_length=MAX_ITEMS)] = []
    objects: Annotated[list[ObjectState], Meta(max_length=MAX_ITEMS)] = []
    robot: RobotState | None = None
    #: Objects an execution found not where the belief has them (the fingers closing
    #: around one hit it): a detection need not be as sharp to move them (``KnowledgeBase``).
    contradicted: Annotated[list[Id], Meta(max_length=MAX_ITEMS)] = []


class KbUpdateResult(msgspec.Struct, frozen=True, tag="kb_update_result"):
    request_id: str
    outcome: Outcome
    revision: int
    reason: FailureReason = FailureReason.NONE
    detail: str = ""  # why it was refused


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


# --- status -------------------------------------------------------------------------------


class MissionGraph(msgspec.Struct, frozen=True, tag="mission_graph"):
    """The rules a mission runs by, published by the Task Planner as it starts one: the
    graph and scene files as they are, their SHA-256, and who approved them (or why they
    run unapproved), so a recording shows afterwards exactly what the robot followed."""

    stamp: Stamp
    mission: str
    task: str
    graph_file: str
    graph_sha256: str
    graph_text: str
    approval: str
    approved: bool
    scene_file: str | None = None
    scene_sha256: str | None = None
    scene_text: str | None = None


class PlannerStatus(msgspec.Struct, frozen=True, tag="planner_status"):
    """Progress of the mission, published by the Task Planner after every decision."""

    stamp: Stamp
    mission: str
    depth: int
    graph_index: int
    hyperarc: str | None = None
    outcome: Outcome | None = None
    actions_executed: int = 0
    goal_reached: bool = False
    reason: FailureReason = FailureReason.NONE
    detail: str = ""
    motion_planning_s: float = 0.0
    attempts: int = 0


# --- missions -------------------------------------------------------------------------------


class Budgets(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A mission's limits (bounded flexibility): when one is reached the mission stops
    safely between hyper-arcs, never inside one. None: no limit of that kind. The graph's
    ``[task.budgets]`` gives them, the command line overrides each (``Budgets.over``)."""

    #: Graphs attached at a failure node (the network's expansions).
    expansions: int | None = None
    #: Times one hyper-arc (by name, across the network's graphs) may be asked.
    attempts_per_action: int | None = None
    #: Hyper-arc requests of the mission (every attempt, done or not).
    attempts: int | None = None
    #: Actions executed.
    actions: int | None = None
    #: Motion planning time the TMP Interface reports, summed.
    motion_planning_s: float | None = None
    #: The mission's wall time (across restarts of the planner).
    wall_s: float | None = None

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            value = getattr(self, name)
            if value is not None and not value >= 0:
                raise ValueError(f"budget {name} must be >= 0, got {value!r}")

    def over(self, base: Budgets | None) -> Budgets:
        """These limits where set, ``base``'s elsewhere (the command line over the graph)."""
        if base is None:
            return self
        return Budgets(**{n: getattr(self, n) if getattr(self, n) is not None
                          else getattr(base, n) for n in self.__struct_fields__})

    def describe(self) -> str:
        set_ = [f"{n}={getattr(self, n):g}" for n in self.__struct_fields__
                if getattr(self, n) is not None]
        return ", ".join(set_) or "none"


class SafeStopRequest(msgspec.Struct, frozen=True, tag="safe_stop_request"):
    """Stop safely now, between hyper-arcs: keep what is held (the graph says where it may
    go, and no hyper-arc may run any more) and bring every arm to its tucked pose."""

    request_id: str
    reason: str


class SafeStopResult(msgspec.Struct, frozen=True, tag="safe_stop_result"):
    request_id: str
    outcome: Outcome
    #: What each agent holds after the stop (agent -> object).
    held: dict[str, str] = {}
    #: The agents brought to their safe pose, and those that stayed (with why).
    retreated: list[str] = []
    stayed: dict[str, str] = {}
    detail: str = ""


class GoalCheck(msgspec.Struct, frozen=True):
    """One goal of the scene checked against a model of the world: the KB's belief (the
    TMP Interface's verification at the goal) or the robot's ground truth (a run's report).
    ``at`` and ``restored`` carry the error measured in that model."""

    object: str
    check: str  # "at PLACE", "restored", or a predicate such as "sterilised"
    ok: bool
    error_mm: float | None = None
    error_deg: float | None = None
    detail: str = ""


def _described(check: GoalCheck) -> str:
    """``container2 restored (19.9 mm, 7.0 deg): detail``."""
    errors = [f"{v:.1f} {unit}" for v, unit in ((check.error_mm, "mm"), (check.error_deg, "deg"))
              if v is not None and (unit == "mm" or v >= 0.05)]
    return (f"{check.object} {check.check}" + (f" ({', '.join(errors)})" if errors else "")
            + (f": {check.detail}" if check.detail else ""))


class VerifyRequest(msgspec.Struct, frozen=True, tag="verify_request"):
    """The graph reached its goal, symbolically: look at every goal of the scene once more
    and check it on what perception then makes of the world."""

    request_id: str
    graph_sha256: str = ""


class GoalVerification(msgspec.Struct, frozen=True, tag="goal_verification"):
    """The answer to a ``VerifyRequest``. SUCCEEDED: every goal holds on the belief after
    the looks; FAILED: one does not (``checks`` say which) or a look could not be taken
    (``detail`` says why)."""

    request_id: str
    outcome: Outcome
    checks: list[GoalCheck] = []
    #: Where the looks were taken from: the areas the base drove to ("" for where it
    #: stood), in order.
    looked_from: list[str] = []
    kb_revision: int = 0
    motion_planning_s: float = 0.0
    detail: str = ""
    wall_s: float = 0.0  # the drives and looks, as the TMP Interface timed them
    #: What the looks found off its place: a failed goal the graph's recoveries may mend.
    displaced: list[Displaced] = []

    def failed(self) -> list[GoalCheck]:
        return [c for c in self.checks if not c.ok]

    def describe(self) -> str:
        """One line: what was seen from where, or what does not hold."""
        where = ", ".join(a or "where it stood" for a in self.looked_from) or "nowhere"
        if self.outcome is Outcome.SUCCEEDED:
            return f"goal verified: {len(self.checks)} checks hold, looked from {where}"
        wrong = "; ".join(_described(c) for c in self.failed())
        return (f"goal not verified: {wrong or self.detail}"
                + (f" (looked from {where})" if self.looked_from else ""))


class SafeStop(msgspec.Struct, frozen=True):
    """Why and where a mission stopped before its goal, and how it left the world."""

    #: What ran out (a Budgets field name), or ``operator`` (a stop decision) or
    #: ``decision_timeout`` (a pending decision whose timeout policy is stop).
    cause: str
    detail: str
    #: The graph and hyper-arc the mission would have asked next (None: between graphs).
    graph: int | None = None
    hyperarc: str | None = None
    limit: float | None = None
    used: float | None = None
    #: The states that held in the active graph when it stopped (its world, symbolically).
    holds: list[str] = []
    held: dict[str, str] = {}
    retreated: list[str] = []
    stayed: dict[str, str] = {}


class DecisionKind(enum.StrEnum):
    """What an operator can be asked to decide (``OperatorMode.kinds``)."""

    #: The network is about to expand with a new graph (the proposal names it).
    EXPANSION = "expansion"
    #: Search turns to another hyper-arc after one was found infeasible.
    ALTERNATIVE = "alternative"


class Verdict(enum.StrEnum):
    APPROVE = "approve"
    #: Not this one: an expansion's next candidate is proposed (none left: the mission
    #: stops), an alternative hyper-arc is struck out and search turns to the next.
    VETO = "veto"
    #: Stop the mission safely now.
    STOP = "stop"


class TimeoutPolicy(enum.StrEnum):
    """What a pending decision becomes when no operator answers in time (the link is
    down, nobody watches): go on within the budgets, or stop safely."""

    CONTINUE = "continue"
    STOP = "stop"


class OperatorMode(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A mission whose decisions of these kinds wait for a human."""

    kinds: list[DecisionKind] = msgspec.field(
        default_factory=lambda: [DecisionKind.EXPANSION])
    #: At most an hour: a decision nobody takes within it is the timeout policy's.
    timeout_s: Annotated[float, Meta(le=3600.0)] = 120.0
    on_timeout: TimeoutPolicy = TimeoutPolicy.STOP

    def __post_init__(self) -> None:
        if not self.timeout_s > 0:
            raise ValueError(f"operator timeout_s must be > 0, got {self.timeout_s!r}")


class PendingDecision(msgspec.Struct, frozen=True, tag="pending_decision"):
    """A decision the Task Planner waits for, published when it starts waiting (and again
    every few seconds while it waits, for a console that connects late)."""

    stamp: Stamp
    mission: str
    decision_id: str
    kind: DecisionKind
    #: The graph it concerns (the failed graph of an expansion, the active one otherwise).
    graph_index: int
    #: What the planner would do: the new graph's stage (``move disk 2 A->C``) or the
    #: hyper-arc it turns to.
    proposal: str
    #: Why it is asked: the failure that led here.
    reason: str
    #: What a veto turns to next, in order (empty: a veto stops the mission).
    alternatives: list[str] = []
    timeout_s: float = 0.0
    on_timeout: TimeoutPolicy = TimeoutPolicy.STOP


class OperatorDecision(msgspec.Struct, frozen=True, tag="operator_decision"):
    """An operator's answer to a pending decision (``eaog approve``, the console)."""

    request_id: str
    mission: str
    decision_id: str
    verdict: Verdict
    by: str
    note: str = ""


class DecisionAck(msgspec.Struct, frozen=True, tag="decision_ack"):
    """Whether the planner took the decision (it names a pending one of the running
    mission), or why not."""

    request_id: str
    accepted: bool
    detail: str = ""


class DecisionTaken(msgspec.Struct, frozen=True, tag="decision_taken"):
    """How a pending decision ended: the operator's verdict, or the timeout policy's (the
    record ``--redecide`` replays)."""

    stamp: Stamp
    mission: str
    decision_id: str
    kind: DecisionKind
    proposal: str
    verdict: Verdict
    #: ``operator NAME`` or ``timeout (POLICY)``.
    by: str
    note: str = ""


class ExecutedAction(msgspec.Struct, frozen=True):
    graph: int
    hyperarc: str
    action: str
    agent: str


class StageRecord(msgspec.Struct, frozen=True):
    """A stage whose graph reached its root, e.g. one Hanoi move, and who carried it out."""

    graph: int
    binding: dict[str, str]
    agents: list[str]


class Alternative(msgspec.Struct, frozen=True):
    """A hyper-arc found infeasible, after which search turned to another one."""

    graph: int
    hyperarc: str
    reason: str
    detail: str = ""


class Expansion(msgspec.Struct, frozen=True):
    """A failure node reached, and the new graph attached for it."""

    failed_graph: int
    new_graph: int
    reason: str
    binding: dict[str, str] = {}


class Recovery(msgspec.Struct, frozen=True):
    """A recovery graph attached for an object seen off its place, and how it ended."""

    graph: int
    seen: Displaced
    succeeded: bool
    #: When: ``mission`` (seen after a hyper-arc) or ``goal`` (by the look at the goal).
    at: str = "mission"


class MissionReport(msgspec.Struct):
    """What the Task Planner did in one mission (Algorithm 1's outcome and its costs)."""

    task: str
    parameters: dict[str, int]
    success: bool
    depth: int
    actions_executed: int
    attempts: int
    task_planning_s: float
    expansion_s: float
    search_s: float
    wall_s: float
    stages: list[StageRecord] = []
    actions: list[ExecutedAction] = []
    alternatives: list[Alternative] = []
    expansions: list[Expansion] = []
    message: str = ""
    #: The graph file run (SHA-256 of its bytes) and who approved it with its scene, or
    #: why it ran unapproved (development); the scene file run by (its name, SHA-256).
    graph_sha256: str = ""
    approval: str = ""
    scene: str = ""
    scene_sha256: str = ""
    #: The limits it ran under, and why and how it stopped before its goal (None: it did
    #: not stop early).
    budgets: Budgets | None = None
    stopped: SafeStop | None = None
    decisions: list[DecisionTaken] = []
    #: The look at the goal after the graph reached it (None: not reached, or the Task
    #: Planner ran without a verifier); success needs it to hold.
    verification: GoalVerification | None = None
    #: Recovery graphs attached for objects seen off their places, in order.
    recoveries: list[Recovery] = []


class MissionRequest(msgspec.Struct, frozen=True, tag="mission_request"):
    """Run a task (a shipped graph name) to its goal with these graph parameters."""

    request_id: RootId
    task: Id
    parameters: Annotated[dict[Id, Annotated[int, Meta(ge=-10**6, le=10**6)]],
                          Meta(max_length=64)] = {}
    mission: RootId = "mission"
    max_depth: Annotated[int, Meta(ge=0, le=10_000)] | None = None
    #: Over the graph's own ``[task.budgets]``, field by field.
    budgets: Budgets | None = None
    #: None: the planner decides alone.
    operator: OperatorMode | None = None


class MissionResult(msgspec.Struct, frozen=True, tag="mission_result"):
    request_id: str
    outcome: Outcome
    report: MissionReport | None = None
    detail: str = ""


class StatsRequest(msgspec.Struct, frozen=True, tag="stats_request"):
    """Ask a service what it has sent. The recorder first waits (at most ``wait_s``) until it
    has recorded ``expect_recorded`` messages besides its own replies, so a mission's last
    messages are counted once they arrive."""

    request_id: str
    expect_recorded: int = 0
    wait_s: float = 0.0


class NodeStats(msgspec.Struct, frozen=True, tag="node_stats"):
    """A service's own account. ``sent`` counts every message it put on Zenoh, this reply
    included, except for the recorder, whose ``sent`` counts its earlier replies only (this
    one is not yet recorded when it answers). ``recorded`` is the recorder's."""

    request_id: str
    service: str
    pid: int
    sent: int
    received: int
    recorded: int | None = None
    detail: str = ""
    #: What the service was started with that a client must match (``disks``, ``seed``).
    parameters: dict[str, int] = {}
    #: Payloads that did not decode; unreadable requests answered ``Rejected``, and those
    #: without a readable id (counted only); samples dropped from a full queue; handlers
    #: that raised. What a fuzzed service says it did.
    decode_errors: int = 0
    rejected_requests: int = 0
    unanswerable_requests: int = 0
    backlog_drops: int = 0
    handler_errors: int = 0
    #: ``sent`` per key, this process's alone (and the recorder's ``recorded`` per key): so
    #: that a run whose account does not balance can say on which key a message went
    #: missing.
    sent_by_key: dict[str, int] = {}
    recorded_by_key: dict[str, int] = {}


# --- views for people: Foxglove's well-known schemas ----------------------------------------
# Same field names and types as Foxglove's JSON schemas (@foxglove/schemas), every field
# present and none more, so its 3D panel draws them live and from a recording. Positions in
# metres, times as ``Stamp`` (Foxglove's {sec, nsec}).


class FoxPose(msgspec.Struct, frozen=True):
    """``foxglove.Pose`` (``Pose`` without the frame name)."""

    position: Vec3
    orientation: Quat = Quat()


class FoxColor(msgspec.Struct, frozen=True):
    r: float
    g: float
    b: float
    a: float = 1.0


class FrameTransform(msgspec.Struct, frozen=True):
    timestamp: Stamp
    parent_frame_id: str
    child_frame_id: str
    translation: Vec3
    rotation: Quat


class FrameTransforms(msgspec.Struct, frozen=True):
    """Where every link of the robot is (``world`` to each link's frame)."""

    schema_name: ClassVar[str] = "foxglove.FrameTransforms"

    transforms: list[FrameTransform]


class CubePrimitive(msgspec.Struct, frozen=True):
    pose: FoxPose
    size: Vec3
    color: FoxColor


class SpherePrimitive(msgspec.Struct, frozen=True):
    pose: FoxPose
    size: Vec3
    color: FoxColor


class CylinderPrimitive(msgspec.Struct, frozen=True):
    pose: FoxPose
    size: Vec3
    bottom_scale: float
    top_scale: float
    color: FoxColor


class LinePrimitive(msgspec.Struct, frozen=True):
    """``type`` 0: a line strip through ``points``, 2: a list of segments."""

    type: int
    pose: FoxPose
    thickness: float
    scale_invariant: bool
    points: list[Vec3]
    color: FoxColor
    colors: list[FoxColor] = []
    indices: list[int] = []


class TextPrimitive(msgspec.Struct, frozen=True):
    pose: FoxPose
    billboard: bool
    font_size: float
    scale_invariant: bool
    color: FoxColor
    text: str


class ModelPrimitive(msgspec.Struct, frozen=True):
    """A mesh: ``data`` (e.g. ``model/stl``), base64 in JSON as Foxglove reads it."""

    pose: FoxPose
    scale: Vec3
    color: FoxColor
    override_color: bool
    url: str
    media_type: str
    data: bytes


class ArrowPrimitive(msgspec.Struct, frozen=True):
    pose: FoxPose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: FoxColor


class TriangleListPrimitive(msgspec.Struct, frozen=True):
    pose: FoxPose
    points: list[Vec3]
    color: FoxColor
    colors: list[FoxColor] = []
    indices: list[int] = []


class KeyValuePair(msgspec.Struct, frozen=True):
    key: str
    value: str


class SceneEntity(msgspec.Struct, frozen=True):
    timestamp: Stamp
    frame_id: str
    id: str
    #: Zero: until replaced or deleted.
    lifetime: Stamp = Stamp(0, 0)
    frame_locked: bool = False
    metadata: list[KeyValuePair] = []
    arrows: list[ArrowPrimitive] = []
    cubes: list[CubePrimitive] = []
    spheres: list[SpherePrimitive] = []
    cylinders: list[CylinderPrimitive] = []
    lines: list[LinePrimitive] = []
    triangles: list[TriangleListPrimitive] = []
    texts: list[TextPrimitive] = []
    models: list[ModelPrimitive] = []


class SceneEntityDeletion(msgspec.Struct, frozen=True):
    """``type`` 0: the entity ``id``; 1: every entity of the topic."""

    timestamp: Stamp
    type: int
    id: str


class SceneUpdate(msgspec.Struct, frozen=True):
    """Entities to draw (replacing those of the same id) and deletions, in that topic."""

    schema_name: ClassVar[str] = "foxglove.SceneUpdate"

    deletions: list[SceneEntityDeletion]
    entities: list[SceneEntity]


#: Every message type that may be put on a key; the key table refers to these.
WIRE_TYPES: tuple[type[msgspec.Struct], ...] = (
    Detections,
    KbDetectResult,
    CameraRequest,
    CameraImage,
    CompressedImage,
    PerceiveRequest,
    PerceiveResult,
    RobotStateQuery,
    TruthRequest,
    GroundTruth,
    MissionRequest,
    MissionResult,
    StatsRequest,
    NodeStats,
    KbSnapshot,
    KbQuery,
    KbUpdate,
    KbUpdateResult,
    ActionRequest,
    ActionResult,
    PlanRequest,
    PlanResult,
    ExecuteRequest,
    ExecuteAck,
    JointStates,
    PlannerStatus,
    MissionGraph,
    DeviceRequest,
    DeviceAck,
    SafeStopRequest,
    SafeStopResult,
    VerifyRequest,
    GoalVerification,
    PendingDecision,
    OperatorDecision,
    DecisionAck,
    DecisionTaken,
    FrameTransforms,
    SceneUpdate,
)
