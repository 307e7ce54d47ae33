"""Views for people: Foxglove's well-known schemas (frame transforms, scene entities), so
Foxglove and the live view draw what eaog publishes."""

from __future__ import annotations

from typing import ClassVar

import msgspec

from eaog.protocol.messages.core import Quat, Stamp, Vec3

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
