"""What the viewer draws, as Foxglove's well-known messages (no zenoh here).

- The PR2: one scene entity per link frame with the link's visual meshes (the URDF's STL
  files, embedded, so a recording draws the robot with no files beside it), published once;
  :class:`Kinematics` gives every link's frame from joint positions (pybullet's forward
  kinematics of the same URDF), published after each executed trajectory.
- Objects: solid shapes where the KB believes them, wireframes where the simulator has them
  (ground truth), so a belief that is off shows as two shapes apart. Rings are meshes of a
  tube (:func:`ring_stl`).
- Motions: each planned trajectory's gripper path as a line strip before it executes (the
  base's on the floor), an infeasible goal as a red sphere with its reason.
- The graph network: an image of the graphs, their hyper-arcs and outcomes, the one being
  tried in bold.
"""

from __future__ import annotations

import io
import math
import struct
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, Final

import msgspec
from PIL import Image, ImageDraw, ImageFont

from eaog.graphs.robot import RobotModel
from eaog.protocol.messages import (
    BoxShape,
    CompressedImage,
    CubePrimitive,
    CylinderPrimitive,
    CylinderShape,
    FoxColor,
    FoxPose,
    FrameTransform,
    FrameTransforms,
    JointGoal,
    LinePrimitive,
    ModelPrimitive,
    ObjectState,
    Outcome,
    PlannerStatus,
    PlanRequest,
    PlanResult,
    Quat,
    RingShape,
    SceneEntity,
    SceneEntityDeletion,
    SceneUpdate,
    SpherePrimitive,
    Stamp,
    TextPrimitive,
    Vec3,
)
from eaog.services.pr2.model import BASE_AGENT, RobotBody, connect, share_dir

WORLD = "world"
GREY = FoxColor(0.75, 0.75, 0.78, 1.0)
GREEN = FoxColor(0.1, 0.8, 0.2, 1.0)
RED = FoxColor(0.95, 0.1, 0.1, 1.0)
TRUTH = FoxColor(1.0, 1.0, 1.0, 0.9)


def _pose(xyz: Sequence[float] = (0.0, 0.0, 0.0),
          quat: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> FoxPose:
    return FoxPose(Vec3(*map(float, xyz)), Quat(*map(float, quat)))


def _color(rgba: Sequence[float] | None, alpha: float | None = None) -> FoxColor:
    r, g, b, a = rgba if rgba is not None else (0.6, 0.6, 0.6, 1.0)
    return FoxColor(r, g, b, a if alpha is None else alpha)


# --- the robot --------------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkVisual:
    link: str
    mesh: Path | None  # None: a box of ``size``
    origin: tuple[tuple[float, float, float], tuple[float, float, float, float]]
    size: tuple[float, float, float] = (1.0, 1.0, 1.0)
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


def robot_visuals(model: RobotModel) -> tuple[LinkVisual, ...]:
    """Every ``<visual>`` of the robot's URDF that draws something (boxes under 2 cm are
    frame markers and left out), its mesh resolved from ``package://``."""
    return _visuals(model.urdf)


@cache
def _visuals(urdf: Path) -> tuple[LinkVisual, ...]:
    root = ET.parse(urdf).getroot()
    out = []
    for link in root.iter("link"):
        for visual in link.iter("visual"):
            origin = visual.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None, 3)
            rpy = _floats(origin.get("rpy") if origin is not None else None, 3)
            quat = _quaternion(rpy)
            mesh = visual.find("geometry/mesh")
            box = visual.find("geometry/box")
            if mesh is not None:
                filename = mesh.get("filename", "")
                path = share_dir() / filename.removeprefix("package://")
                scale = _floats(mesh.get("scale"), 3, 1.0)
                out.append(LinkVisual(link.get("name", ""), path, (xyz, quat), scale=scale))
            elif box is not None:
                size = _floats(box.get("size"), 3)
                if max(size) >= 0.02:
                    out.append(LinkVisual(link.get("name", ""), None, (xyz, quat), size))
    return tuple(out)


def _quaternion(rpy: Sequence[float]) -> tuple[float, float, float, float]:
    """The URDF's roll-pitch-yaw (fixed axes x, y, z) as a quaternion, scalar last."""
    (cr, sr), (cp, sp), (cy, sy) = ((math.cos(a / 2), math.sin(a / 2)) for a in rpy)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _floats(text: str | None, n: int, default: float = 0.0) -> tuple[float, float, float]:
    values = [float(v) for v in text.split()] if text else [default] * n
    return (values[0], values[1], values[2])


def robot_model(stamp: Stamp, model: RobotModel, prefix: str = "") -> SceneUpdate:
    """The robot as entities in its link frames (each link's meshes; ``prefix`` before each
    frame's name: one robot of several, ``ROBOT/``), drawn where
    :meth:`Kinematics.transforms` puts the frames."""
    by_link: dict[str, list[LinkVisual]] = {}
    for visual in robot_visuals(model):
        by_link.setdefault(visual.link, []).append(visual)
    entities = []
    for link, visuals in by_link.items():
        models, cubes = [], []
        for v in visuals:
            pose = _pose(*v.origin)
            if v.mesh is not None:
                models.append(ModelPrimitive(pose=pose, scale=Vec3(*v.scale),
                                             color=_link_colour(link), override_color=True,
                                             url="", media_type="model/stl",
                                             data=_mesh_bytes(v.mesh)))
            else:
                cubes.append(CubePrimitive(pose, Vec3(*v.size), _link_colour(link)))
        entities.append(SceneEntity(timestamp=stamp, frame_id=f"{prefix}{link}",
                                    id=f"{prefix or model.name + '/'}{link}",
                                    frame_locked=True, models=models, cubes=cubes))
    return SceneUpdate(deletions=[], entities=entities)


def _link_colour(link: str) -> FoxColor:
    if "gripper" in link or "finger" in link:
        return FoxColor(0.35, 0.45, 0.85, 1.0)
    if link.startswith(("base", "torso")):
        return FoxColor(0.55, 0.55, 0.6, 1.0)
    return GREY


@cache
def _mesh_bytes(path: Path) -> bytes:
    return path.read_bytes()


class Kinematics:
    """The robot in a pybullet client of its own: every link frame from joint positions;
    its base at ``pose`` until the joints say otherwise (a fixed base: always). Its frames are
    named ``prefix`` and the link's name (one robot of several: its own tree, ``ROBOT/``)."""

    def __init__(self, model: RobotModel, pose: Sequence[float] = (0.0, 0.0, 0.0),
                 prefix: str = "") -> None:
        self.client = connect()
        self.model = model
        self.prefix = prefix
        self.robot = RobotBody(self.client, model, self_collision=False, pose=pose)
        self.links = sorted({v.link for v in robot_visuals(model)} | {model.base_link})

    def close(self) -> None:
        import pybullet  # imported silently by eaog.services.pr2 (its banner)

        pybullet.disconnect(physicsClientId=self.client)

    def set(self, names: Sequence[str], positions: Sequence[float]) -> None:
        known = {n: v for n, v in zip(names, positions, strict=True)
                 if self.robot.has_joint(n)}
        self.robot.set_joint_positions(known)

    def transforms(self, stamp: Stamp) -> FrameTransforms:
        out = []
        for link in self.links:
            index = self.robot.link.get(link)
            if index is None:
                continue
            position, orientation = self.robot.link_pose(index)
            out.append(FrameTransform(stamp, WORLD, f"{self.prefix}{link}", Vec3(*position),
                                      Quat(*orientation)))
        return FrameTransforms(out)

    def tool_point(self, agent: str, q: Sequence[float]) -> tuple[float, float, float]:
        """Where the tool frame of ``agent`` is with its arm at ``q`` (others as set)."""
        self.robot.set_arm(agent, q)
        position, _ = self.robot.tool_pose(agent)
        return (float(position[0]), float(position[1]), float(position[2]))

    def arm(self, agent: str) -> list[float]:
        return self.robot.get_arm(agent)


# --- objects -----------------------------------------------------------------------------------


def objects_update(stamp: Stamp, objects: Sequence[ObjectState], *, truth: bool) -> SceneUpdate:
    """Every object, replacing the topic's entities (an object gone is deleted)."""
    entities = [_object(stamp, o, truth) for o in objects]
    return SceneUpdate(deletions=[SceneEntityDeletion(stamp, 1, "")], entities=entities)


def _object(stamp: Stamp, obj: ObjectState, truth: bool) -> SceneEntity:
    q = obj.pose.orientation
    pose = FoxPose(obj.pose.position, Quat(q.x, q.y, q.z, q.w))
    shape = obj.shape
    name = "truth" if truth else "belief"
    label = TextPrimitive(_pose((0.0, 0.0, obj.size.z / 2 + 0.03)), True, 12.0, True,
                          FoxColor(1, 1, 1, 1), obj.object_id)
    if truth:
        lines = [LinePrimitive(2, _pose(), 0.003, False, _outline(obj), TRUTH)]
        return SceneEntity(timestamp=stamp, frame_id=WORLD, id=f"{name}/{obj.object_id}",
                           lines=_placed(lines, pose))
    colour = _color(obj.rgba)
    entity = SceneEntity(timestamp=stamp, frame_id=WORLD, id=f"{name}/{obj.object_id}",
                         metadata=[], texts=[_moved(label, pose)])
    if isinstance(shape, RingShape):
        return _with(entity, models=[ModelPrimitive(
            pose=pose, scale=Vec3(1, 1, 1), color=colour, override_color=True, url="",
            media_type="model/stl", data=ring_stl(shape.inner_radius, shape.outer_radius,
                                                  shape.thickness))])
    if isinstance(shape, CylinderShape):
        return _with(entity, cylinders=[CylinderPrimitive(
            pose, Vec3(2 * shape.radius, 2 * shape.radius, shape.height), 1.0, 1.0, colour)])
    if isinstance(shape, BoxShape):
        h = shape.half_extents
        return _with(entity, cubes=[CubePrimitive(pose, Vec3(2 * h.x, 2 * h.y, 2 * h.z),
                                                  colour)])
    return _with(entity, cubes=[CubePrimitive(pose, obj.size, colour)])


def _with(entity: SceneEntity, **primitives: list[Any]) -> SceneEntity:
    return msgspec.structs.replace(entity, **primitives)


def _moved(text: TextPrimitive, pose: FoxPose) -> TextPrimitive:
    """``text`` placed above ``pose`` (world axes: labels stay upright)."""
    o, d = pose.position, text.pose.position
    return TextPrimitive(_pose((o.x + d.x, o.y + d.y, o.z + d.z)), text.billboard,
                         text.font_size, text.scale_invariant, text.color, text.text)


def _placed(lines: list[LinePrimitive], pose: FoxPose) -> list[LinePrimitive]:
    """Outlines given in the object's frame, drawn in the world at ``pose``."""
    return [LinePrimitive(line.type, pose, line.thickness, line.scale_invariant, line.points,
                          line.color) for line in lines]


def _outline(obj: ObjectState) -> list[Vec3]:
    """Line-list segments of the object's edges, in its own frame."""
    shape = obj.shape
    if isinstance(shape, BoxShape) or shape is None:
        h = shape.half_extents if isinstance(shape, BoxShape) else Vec3(
            obj.size.x / 2, obj.size.y / 2, obj.size.z / 2)
        corners = [(sx * h.x, sy * h.y, sz * h.z) for sx in (-1, 1) for sy in (-1, 1)
                   for sz in (-1, 1)]
        pairs = [(a, b) for a in range(8) for b in range(a + 1, 8)
                 if sum(x != y for x, y in zip(corners[a], corners[b], strict=True)) == 1]
        return [Vec3(*corners[i]) for pair in pairs for i in pair]
    radii: tuple[float, ...]
    if isinstance(shape, CylinderShape):
        radii, half = (shape.radius,), shape.height / 2
    else:
        radii, half = (shape.inner_radius, shape.outer_radius), shape.thickness / 2
    points: list[Vec3] = []
    n = 24
    for r in radii:
        for z in (-half, half):
            for k in range(n):
                a, b = 2 * math.pi * k / n, 2 * math.pi * (k + 1) / n
                points += [Vec3(r * math.cos(a), r * math.sin(a), z),
                           Vec3(r * math.cos(b), r * math.sin(b), z)]
        for k in range(0, n, n // 4):
            a = 2 * math.pi * k / n
            points += [Vec3(r * math.cos(a), r * math.sin(a), -half),
                       Vec3(r * math.cos(a), r * math.sin(a), half)]
    return points


@cache
def ring_stl(inner: float, outer: float, thickness: float, segments: int = 48) -> bytes:
    """A binary STL of a tube (a Hanoi ring) centred on the origin, axis z."""
    half = thickness / 2
    triangles: list[tuple[tuple[float, float, float], ...]] = []
    for k in range(segments):
        a, b = 2 * math.pi * k / segments, 2 * math.pi * (k + 1) / segments
        ca, sa, cb, sb = math.cos(a), math.sin(a), math.cos(b), math.sin(b)
        oa, ob = (outer * ca, outer * sa), (outer * cb, outer * sb)
        ia, ib = (inner * ca, inner * sa), (inner * cb, inner * sb)
        for z, up in ((half, True), (-half, False)):  # the flat faces
            quad = [(*ia, z), (*oa, z), (*ob, z), (*ib, z)]
            triangles += _quad(quad if up else quad[::-1])
        triangles += _quad([(*oa, -half), (*ob, -half), (*ob, half), (*oa, half)])  # outside
        triangles += _quad([(*ib, -half), (*ia, -half), (*ia, half), (*ib, half)])  # inside
    out = io.BytesIO()
    out.write(b"eaog ring".ljust(80, b" "))
    out.write(struct.pack("<I", len(triangles)))
    for tri in triangles:
        out.write(struct.pack("<3f", *_normal(*tri)))
        for vertex in tri:
            out.write(struct.pack("<3f", *vertex))
        out.write(b"\0\0")
    return out.getvalue()


def _quad(q: list[tuple[float, float, float]]) -> list[tuple[tuple[float, float, float], ...]]:
    return [(q[0], q[1], q[2]), (q[0], q[2], q[3])]


def _normal(a: Sequence[float], b: Sequence[float], c: Sequence[float]
            ) -> tuple[float, float, float]:
    u = [b[i] - a[i] for i in range(3)]
    v = [c[i] - a[i] for i in range(3)]
    n = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    length = math.sqrt(sum(x * x for x in n)) or 1.0
    return (n[0] / length, n[1] / length, n[2] / length)


# --- motions -----------------------------------------------------------------------------------


def undrawable(request: PlanRequest, result: PlanResult, model: RobotModel) -> str | None:
    """Why a planning request and its answer cannot be drawn (an agent the robot has not, a
    configuration of the wrong length: what only a forged request holds), or None."""
    agent = request.agent
    if agent == BASE_AGENT and model.base_joints:
        length = len(model.base_joints)
    elif agent in model.arm_agents:
        length = len(model.arm(agent).joints)
    else:
        return f"no agent {agent[:40]!r} to draw"
    configurations = [request.start, *(result.trajectory.points if result.trajectory else [])]
    if isinstance(request.goal, JointGoal):
        configurations.append(request.goal.positions)
    if any(len(q) != length for q in configurations):
        return f"a configuration of {agent} is not {length} numbers"
    return None


def motion_entity(stamp: Stamp, request: PlanRequest, result: PlanResult,
                  kinematics: Kinematics) -> SceneEntity:
    """One planning request's answer (one :func:`undrawable` passed): the gripper's (or the
    base's) path, green; or, when there is none, a red marker at the goal with the reason.
    Kinematics is left as it was."""
    agent = request.agent
    entity_id = f"motion/{agent}/{request.request_id.split('#', 1)[0]}"
    if agent == BASE_AGENT:
        path = [pt for pt in (result.trajectory.points if result.trajectory else [])]
        goal = request.goal.positions if hasattr(request.goal, "positions") else request.start
        points = [Vec3(q[0], q[1], 0.02) for q in path] or [Vec3(goal[0], goal[1], 0.02)]
    else:
        before = kinematics.arm(agent)
        try:
            path = list(result.trajectory.points) if result.trajectory else []
            goal = (request.goal.positions if hasattr(request.goal, "positions")
                    else None)
            targets = path or ([goal] if goal is not None else [])
            points = [Vec3(*kinematics.tool_point(agent, q)) for q in targets]
            if goal is None and not path:
                pos = request.goal.pose.position  # type: ignore[union-attr]
                points = [Vec3(pos.x, pos.y, pos.z)]
        finally:
            kinematics.robot.set_arm(agent, before)
    ok = result.outcome is Outcome.SUCCEEDED
    if ok and len(points) > 1:
        return SceneEntity(timestamp=stamp, frame_id=WORLD, id=entity_id,
                           lifetime=Stamp(30, 0),
                           lines=[LinePrimitive(0, _pose(), 0.006, False, points, GREEN)],
                           spheres=[SpherePrimitive(_pose((points[-1].x, points[-1].y,
                                                           points[-1].z)),
                                                    Vec3(0.02, 0.02, 0.02), GREEN)])
    at = points[-1] if points else Vec3(0.0, 0.0, 0.0)
    why = f"{agent}: {result.reason.value}" + (f" ({result.detail[:60]})" if result.detail
                                                else "")
    return SceneEntity(
        timestamp=stamp, frame_id=WORLD, id=entity_id, lifetime=Stamp(30, 0),
        spheres=[SpherePrimitive(_pose((at.x, at.y, at.z)), Vec3(0.03, 0.03, 0.03),
                                 GREEN if ok else RED)],
        texts=[] if ok else [TextPrimitive(_pose((at.x, at.y, at.z + 0.05)), True, 12.0,
                                           True, RED, why)])


# --- the graph network -------------------------------------------------------------------------


@dataclass
class NetworkView:
    """The mission's graphs as the Task Planner's status tells them, for the image."""

    mission: str = ""
    #: Each graph's hyper-arcs in the order answered: name, outcome, whether it ran at the
    #: same time as another.
    graphs: dict[int, list[tuple[str, str, bool]]] = field(default_factory=dict)
    depth: int = 0
    actions: int = 0
    current: tuple[int, str] | None = None
    pending: str = ""

    def add(self, status: PlannerStatus) -> None:
        if status.mission != self.mission:
            self.mission, self.graphs = status.mission, {}
        self.depth, self.actions = status.depth, status.actions_executed
        if status.hyperarc is not None:
            outcome = status.outcome.value if status.outcome else "asked"
            self.graphs.setdefault(status.graph_index, []).append(
                (status.hyperarc, outcome, bool(status.alongside)))
            self.current = (status.graph_index, status.hyperarc)


#: The mark of a hyper-arc that ran at the same time as another.
_TOGETHER: Final = (90, 190, 230)
_OUTCOME_COLOURS: Mapping[str, tuple[int, int, int]] = {
    "succeeded": (40, 170, 60), "infeasible": (220, 60, 50), "failed": (220, 60, 50),
    "rejected": (220, 60, 50), "asked": (220, 180, 40)}


def network_image(stamp: Stamp, view: NetworkView, rows: int = 14) -> CompressedImage:
    """The last graphs of the network, one row each: its hyper-arcs in the order answered,
    green done, red infeasible, ``‖`` after one that ran at the same time as another (another
    robot's); the latest in bold, a pending decision at the bottom."""
    width, line = 960, 30
    image = Image.new("RGB", (width, line * (rows + 3)), (24, 26, 30))
    draw = ImageDraw.Draw(image)
    font = _font(16)
    bold = _font(18)
    draw.text((12, 8), f"{view.mission}   network depth {view.depth}, "
              f"{view.actions} actions executed", fill=(235, 235, 235), font=bold)
    shown = sorted(view.graphs)[-rows:]
    for row, index in enumerate(shown):
        y = line * (row + 1) + 14
        draw.text((12, y), f"graph {index:3d}", fill=(170, 170, 170), font=font)
        x = 110
        for name, outcome, together in view.graphs[index]:
            current = view.current == (index, name) and outcome == view.graphs[index][-1][1]
            text = name + ("  ✓" if outcome == "succeeded" else "  ✗")
            colour = _OUTCOME_COLOURS.get(outcome, (200, 200, 200))
            draw.text((x, y), text, fill=colour, font=bold if current else font)
            x += int(draw.textlength(text, font=bold if current else font)) + 4
            if together:
                draw.text((x, y), "‖", fill=_TOGETHER, font=bold)
                x += int(draw.textlength("‖", font=bold))
            x += 14
            if x > width - 60:
                break
    if view.pending:
        draw.text((12, line * (rows + 2) + 4), f"waiting for an operator: {view.pending}",
                  fill=(240, 200, 60), font=bold)
    elif any(t for arcs in view.graphs.values() for *_, t in arcs):
        draw.text((12, line * (rows + 2) + 4), "‖ ran at the same time as another robot's",
                  fill=_TOGETHER, font=font)
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=False, compress_level=1)
    return CompressedImage(stamp, "network", out.getvalue(), "png")


@cache
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    for name in ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"):
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    return ImageFont.load_default()

