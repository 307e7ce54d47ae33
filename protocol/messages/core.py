"""What every message is built of: the bounds on the wire, stamps and poses, the shared
enums, the typed refusal, and the symbolic action."""

from __future__ import annotations

import enum
import math
from typing import Annotated, Final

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
#: Robots of one world.
MAX_ROBOTS: Final = 64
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
    """The skills of arms and bases: the motions the TMP Interface grounds. A graph's other
    actions are the verbs its device agents declare (``does = "sterilise"``), which run a
    device's cycle: data of the task, not members here."""

    PICK = "pick"
    PLACE = "place"
    GIVE = "give"
    TAKE = "take"
    NAVIGATE = "navigate"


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
}
_SKILLS = frozenset(k.value for k in ActionKind)
#: Every device verb's: a cycle on one object inside the device.
DEVICE_SIGNATURE = ActionSignature(("object",), (AgentKind.DEVICE,))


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

    #: A skill (an :class:`ActionKind`, which it is made on decoding: ``kind is
    #: ActionKind.PICK`` holds), or the verb of a device agent (``sterilise``).
    kind: Id
    agent: Id
    params: Annotated[dict[Id, Id], Meta(max_length=32)] = {}

    def __post_init__(self) -> None:
        if self.kind in _SKILLS and not isinstance(self.kind, ActionKind):
            msgspec.structs.force_setattr(self, "kind", ActionKind(self.kind))

    @property
    def skill(self) -> ActionKind | None:
        """The skill, or None for a device's verb."""
        return self.kind if isinstance(self.kind, ActionKind) else None

    def label(self) -> str:
        """A stable, human-readable form, e.g. ``pick(at=rodA,object=disk1)@right_arm``."""
        args = ",".join(f"{k}={v}" for k, v in sorted(self.params.items()))
        return f"{self.kind}({args})@{self.agent}"
