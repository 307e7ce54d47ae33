"""What perception sees and the knowledge base holds: detections, camera frames, objects,
facts and the robot's state."""

from __future__ import annotations

from typing import Annotated, ClassVar

import msgspec
from msgspec import Meta

from eaog.protocol.messages.core import (
    MAX_ITEMS,
    MAX_JOINTS,
    MAX_ROBOTS,
    MAX_SIZE_M,
    Configuration,
    Count,
    Extent,
    FailureReason,
    Fraction,
    Id,
    Outcome,
    Pose,
    Stamp,
    Vec3,
    _named_positions,
)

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
    """Look now through ``robot``'s camera (a frame), detect, and hand the detections to
    the KB."""

    request_id: str
    #: The id of the robot whose camera looks (a scene's ``[[robot]] id``).
    robot: str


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
    """A robot's configuration: its joints by name, the base's pose among them as the
    virtual joints ``base_x``, ``base_y`` (m) and ``base_yaw`` (rad)."""

    joint_names: Annotated[list[Id], Meta(max_length=MAX_JOINTS)] = []
    joint_positions: Configuration = []

    def __post_init__(self) -> None:
        _named_positions(self.joint_names, self.joint_positions)

    def joints(self) -> dict[str, float]:
        """Each joint's position by name."""
        return dict(zip(self.joint_names, self.joint_positions, strict=True))


#: The world's robots' states, by the scene's robot id (``[[robot]] id``).
RobotStates = Annotated[dict[Id, RobotState], Meta(max_length=MAX_ROBOTS)]


class KbSnapshot(msgspec.Struct, frozen=True, tag="kb_snapshot"):
    """The whole model of the world at one revision; published on every change."""

    revision: int
    stamp: Stamp
    facts: list[Fact] = []
    objects: list[ObjectState] = []
    #: Each robot's measured configuration, by its scene id (a robot not measured yet has
    #: none).
    robots: RobotStates = {}
    request_id: str = ""  # the KbQuery it answers; empty when published on change
    #: The categories that never move (the scene's fixtures): the map, which perception
    #: does not move and looks for only where it measures them (fixed posts such as rods).
    fixed: Annotated[list[Id], Meta(max_length=MAX_ITEMS)] = []

    def joints(self, robot: str) -> dict[str, float]:
        """Robot ``robot``'s joints by name, as last measured (none before its first
        report)."""
        state = self.robots.get(robot)
        return {} if state is None else state.joints()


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
    #: The robots whose measured configuration this update brings, by scene id.
    robots: RobotStates = {}
    #: Objects an execution found not where the belief has them (the fingers closing
    #: around one hit it): a detection need not be as sharp to move them (``KnowledgeBase``).
    contradicted: Annotated[list[Id], Meta(max_length=MAX_ITEMS)] = []


class KbUpdateResult(msgspec.Struct, frozen=True, tag="kb_update_result"):
    request_id: str
    outcome: Outcome
    revision: int
    reason: FailureReason = FailureReason.NONE
    detail: str = ""  # why it was refused
