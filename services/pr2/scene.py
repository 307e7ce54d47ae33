"""Scene objects as pybullet bodies (``build_body``: boxes, cylinders, rings), from the
``ObjectState``s a scene file describes (so the KB can hold them and every mirror rebuild
them), and the Hanoi layout: a table, three rods in a triangle and ring-shaped disks.

Rod A stands on the right arm's side, rod C on the left arm's side and rod B at the back of
the triangle, between them. The sizes come from measuring the PR2's gripper on this model:
the hole must leave 8-9 cm between the rod and the tool frame, the fingertips reach 18 mm
below it, and the widest fingertip gap is 9 cm. Which arm reaches which rod, and at which
heights, is left to IK and motion planning: nothing here says who reaches what.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import pybullet as p

from eaog.graphs.domains.hanoi import START, tower_on
from eaog.graphs.task import TaskChoice
from eaog.protocol.messages import (
    BoxShape,
    CylinderShape,
    ObjectState,
    Pose,
    Quat,
    RingShape,
    Vec3,
)
from eaog.services.pr2.grasp import unit

_DISK_COLOURS = ((0.90, 0.20, 0.20, 1.0), (0.20, 0.75, 0.20, 1.0), (0.20, 0.30, 0.90, 1.0),
                 (0.90, 0.80, 0.10, 1.0), (0.80, 0.20, 0.80, 1.0), (0.10, 0.80, 0.80, 1.0),
                 (0.90, 0.50, 0.10, 1.0), (0.50, 0.50, 0.50, 1.0))



def _rods() -> dict[str, tuple[float, float]]:
    return {"A": (0.55, -0.50), "B": (0.65, 0.0), "C": (0.55, 0.50)}


@dataclass(frozen=True)
class HanoiLayout:
    disks: int
    rods: Mapping[str, tuple[float, float]] = field(default_factory=_rods)
    table_center: tuple[float, float] = (0.66, 0.0)
    table_half: tuple[float, float] = (0.30, 0.75)
    table_top: float = 0.55
    table_thickness: float = 0.04
    rod_radius: float = 0.01
    disk_thickness: float = 0.03
    hole_radius: float = 0.075
    smallest_outer_radius: float = 0.105
    radius_step: float = 0.01
    #: How close to a rod's axis a disk's centre is when the disk is on the rod (m).
    on_rod_m: float = 0.02
    #: How close a disk's bottom is to its support when it rests on it (m).
    rest_m: float = 0.01

    def __post_init__(self) -> None:
        # Whether the rings fit a gripper is the robot's to say (the preflight of a run
        # holds each ring to the scene robot's max_gap at the object's line).
        if self.disks < 1:
            raise ValueError(f"need at least one disk, got {self.disks}")

    def outer_radius(self, disk: int) -> float:
        """Disk 1 is the smallest."""
        return self.smallest_outer_radius + self.radius_step * (disk - 1)

    def wall_width(self, disk: int) -> float:
        return self.outer_radius(disk) - self.hole_radius

    @property
    def rod_height(self) -> float:
        """Height above the table top: the whole tower plus 4 cm."""
        return self.disks * self.disk_thickness + 0.04

    def disk_center_on_rod(self, rod: str, level: int) -> tuple[float, float, float]:
        """Centre of the ring at stack position ``level`` (0 = on the table)."""
        x, y = self.rods[rod]
        return (x, y, self.table_top + self.disk_thickness * (level + 0.5))

    @property
    def threaded_m(self) -> float:
        """How far off its rod's axis a ring's centre may be while the rod still passes
        through its hole (m): pushed, it stays on the rod, only unseated."""
        return self.hole_radius - self.rod_radius

    def stacks(self, disks: Mapping[str, tuple[float, float, float]],
               within: float | None = None) -> dict[str, list[str]]:
        """Each rod's disks, bottom to top, from where ``disks`` (id -> centre; held ones left
        out) are: a disk is on a rod if its centre is within ``within`` (``on_rod_m``, seated,
        unless said) of the axis and its bottom within ``rest_m`` of its support (the table
        top, or the disk below). Released objects stay where they are (nothing falls), so a
        ring let go above its stack is not on it, nor is anything above it. The ground truth
        is judged seated; plans count threaded rings (``threaded_m``)."""
        out: dict[str, list[str]] = {}
        half = self.disk_thickness / 2
        reach = self.on_rod_m if within is None else within
        for rod, (rx, ry) in self.rods.items():
            threaded = sorted((z, oid) for oid, (x, y, z) in disks.items()
                              if math.hypot(x - rx, y - ry) <= reach)
            stack: list[str] = []
            support = self.table_top
            for z, oid in threaded:
                if abs(z - half - support) > self.rest_m:
                    break
                stack.append(oid)
                support = z + half
            out[rod] = stack
        return out

    @property
    def clear_z(self) -> float:
        """Ring-centre height at which a ring's bottom is 2 cm above every rod top."""
        return self.table_top + self.rod_height + 0.02 + self.disk_thickness / 2


def hanoi_layout(disks: int, objects: Sequence[ObjectState] | None = None) -> HanoiLayout:
    """The layout of the Hanoi scene file (``graphs/hanoi.scene.toml``) for ``disks`` (or of
    ``objects``, a scene's): rods, table and rings as the file has them, so the TMP
    Interface grounds actions in the world the KB and the robot hold. Raises ValueError for
    a scene that is not a Hanoi scene, or rings the gripper cannot hold."""
    if objects is None:
        from eaog.graphs.scene import scene_of

        objects = scene_of("hanoi", {"disks": disks}).objects
    by_id = {o.object_id: o for o in objects}
    table = by_id.get("table")
    rods = {o.object_id.removeprefix("rod"): o for o in objects if o.category == "rod"}
    rings: list[tuple[int, RingShape]] = sorted(
        (int(o.object_id.removeprefix("disk")), o.shape) for o in objects
        if o.category == "disk" and isinstance(o.shape, RingShape))
    if table is None or not isinstance(table.shape, BoxShape) or not rods or \
            len(rings) != disks or any(not isinstance(r.shape, CylinderShape)
                                       for r in rods.values()):
        raise ValueError("a Hanoi scene has a box 'table', cylinder rods 'rodX' and "
                         f"{disks} ring disks 'disk1'..'disk{disks}'")
    first = rings[0][1]
    step = ((rings[-1][1].outer_radius - first.outer_radius) / (disks - 1) if disks > 1
            else HanoiLayout.radius_step)
    rod_shape = next(iter(rods.values())).shape
    assert isinstance(rod_shape, CylinderShape)
    half = table.shape.half_extents
    return HanoiLayout(
        disks, rods={k: (o.pose.position.x, o.pose.position.y) for k, o in sorted(rods.items())},
        table_center=(table.pose.position.x, table.pose.position.y),
        table_half=(half.x, half.y), table_top=table.pose.position.z + half.z,
        table_thickness=2 * half.z, rod_radius=rod_shape.radius,
        disk_thickness=first.thickness, hole_radius=first.inner_radius,
        smallest_outer_radius=first.outer_radius, radius_step=step)


class PR2Task(TaskChoice, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A task the services that hold the world can do (the base of their configs): its
    graph's agents are its scene robot's (checked where the task loads), and its rings
    must fit the gripper."""

    def __post_init__(self) -> None:
        super().__post_init__()
        rod_layout(self.load().scene.objects)


def rod_layout(objects: Sequence[ObjectState]) -> HanoiLayout | None:
    """The rods-and-rings layout of a scene's objects, or None for a scene without rings
    (its rings are the ``disk`` objects; see :func:`hanoi_layout`)."""
    rings = [o for o in objects if o.category == "disk" and isinstance(o.shape, RingShape)]
    return hanoi_layout(len(rings), objects) if rings else None


def _pose(xyz: tuple[float, float, float]) -> Pose:
    return Pose(Vec3(*xyz), Quat())


def hanoi_objects(layout: HanoiLayout,
                  stacks: Mapping[str, Sequence[int]] | None = None) -> list[ObjectState]:
    """The objects of any Hanoi layout with any ``stacks`` (each rod's disks bottom to top;
    default: every disk on rod A, largest at the bottom): for tests that set up a world the
    scene file does not start in. The services read ``graphs/hanoi.scene.toml``; a test
    checks that the two agree on the start."""
    if stacks is None:
        stacks = tower_on(START, layout.disks)
    objects = [ObjectState(
        object_id="table", category="table",
        pose=_pose((*layout.table_center, layout.table_top - layout.table_thickness / 2)),
        size=Vec3(2 * layout.table_half[0], 2 * layout.table_half[1], layout.table_thickness),
        shape=BoxShape(Vec3(*layout.table_half, layout.table_thickness / 2)),
        rgba=(0.6, 0.45, 0.3, 1.0))]
    for rod, (x, y) in layout.rods.items():
        objects.append(ObjectState(
            object_id=f"rod{rod}", category="rod",
            pose=_pose((x, y, layout.table_top + layout.rod_height / 2)),
            size=Vec3(2 * layout.rod_radius, 2 * layout.rod_radius, layout.rod_height),
            shape=CylinderShape(layout.rod_radius, layout.rod_height),
            rgba=(0.3, 0.3, 0.3, 1.0)))
    for rod, stack in stacks.items():
        for level, disk in enumerate(stack):
            outer = layout.outer_radius(disk)
            objects.append(ObjectState(
                object_id=f"disk{disk}", category="disk",
                pose=_pose(layout.disk_center_on_rod(rod, level)),
                size=Vec3(2 * outer, 2 * outer, layout.disk_thickness),
                shape=RingShape(layout.hole_radius, outer, layout.disk_thickness),
                rgba=_DISK_COLOURS[(disk - 1) % len(_DISK_COLOURS)]))
    return objects


def _ring(client: int, ring: RingShape, rgba: Sequence[float]) -> tuple[int, int]:
    """A compound of boxes set tangentially around the hole, frame at the ring's centre."""
    n = ring.segments
    mid = 0.5 * (ring.inner_radius + ring.outer_radius)
    half_width = 0.5 * (ring.outer_radius - ring.inner_radius)
    half_length = (mid + half_width) * math.tan(math.pi / n)  # covers the outer chord
    positions = [(mid * math.cos(2 * math.pi * k / n), mid * math.sin(2 * math.pi * k / n), 0.0)
                 for k in range(n)]
    orientations = [p.getQuaternionFromEuler((0, 0, 2 * math.pi * k / n)) for k in range(n)]
    extents = [(half_width, half_length, 0.5 * ring.thickness)] * n
    collision = p.createCollisionShapeArray(
        [p.GEOM_BOX] * n, halfExtents=extents, collisionFramePositions=positions,
        collisionFrameOrientations=orientations, physicsClientId=client)
    visual = p.createVisualShapeArray(
        [p.GEOM_BOX] * n, halfExtents=extents, visualFramePositions=positions,
        visualFrameOrientations=orientations, rgbaColors=[list(rgba)] * n,
        physicsClientId=client)
    return collision, visual


def build_body(client: int, obj: ObjectState) -> int:
    """Create one static body for ``obj`` in ``client``."""
    rgba = obj.rgba or (0.7, 0.7, 0.7, 1.0)
    shape = obj.shape
    if isinstance(shape, BoxShape):
        he = (shape.half_extents.x, shape.half_extents.y, shape.half_extents.z)
        collision = p.createCollisionShape(p.GEOM_BOX, halfExtents=he, physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=rgba,
                                     physicsClientId=client)
    elif isinstance(shape, CylinderShape):
        collision = p.createCollisionShape(p.GEOM_CYLINDER, radius=shape.radius,
                                           height=shape.height, physicsClientId=client)
        visual = p.createVisualShape(p.GEOM_CYLINDER, radius=shape.radius, length=shape.height,
                                     rgbaColor=rgba, physicsClientId=client)
    elif isinstance(shape, RingShape):
        collision, visual = _ring(client, shape, rgba)
    else:
        raise ValueError(f"object {obj.object_id!r} has no shape to build")
    position = obj.pose.position
    q = obj.pose.orientation
    return int(p.createMultiBody(0, collision, visual, (position.x, position.y, position.z),
                                 (q.x, q.y, q.z, q.w), physicsClientId=client))


def build_bodies(client: int, objects: Sequence[ObjectState]) -> dict[str, int]:
    """Bodies for every object with a shape, by object id."""
    return {o.object_id: build_body(client, o) for o in objects if o.shape is not None}


def pose_tuple(pose: Pose) -> tuple[tuple[float, float, float],
                                    tuple[float, float, float, float]]:
    q = pose.orientation
    return ((pose.position.x, pose.position.y, pose.position.z), (q.x, q.y, q.z, q.w))


def pose_from(position: Sequence[float], orientation: Sequence[float]) -> Pose:
    """The protocol's pose, its quaternion scaled to norm 1 (see ``grasp.unit``)."""
    return Pose(Vec3(*map(float, position)), Quat(*unit(orientation)))
