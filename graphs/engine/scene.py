"""Scene files: the world of a task, as data beside its graph file (``graphs/TASK.scene.toml``).

A scene is a template like a graph file, filled with the graph's parameters: ``[constants]``
(numbers, or expressions over parameters and earlier constants), ``[[place]]`` (named
points), ``[[object]]`` (a box, cylinder or ring with a category, a pose and a colour) and
``[[fact]]`` (what holds at the start). ``foreach`` makes one copy per value (an int
parameter ranges over 1..value, or a list of strings), ``{name}`` placeholders fill ids and
arguments, and every number may be an expression: ``"table_top + disk_thickness * (disks -
d + 0.5)"`` over constants, parameters, ``foreach`` variables and places (``rodA.x``).
Expressions are arithmetic only (``+ - * / // % **``, ``min``, ``max``, ``abs``), parsed,
never executed as code.

Every part of the system that needs the task's world reads it from here: the Knowledge
Base's start state, the robot's ground truth, the checker. Errors name the file and line.

This module is the scene's face: loading, the goals' checks, and (re-exported) the types of
:mod:`eaog.graphs.scene_model`, the instantiation of :mod:`eaog.graphs.scene_instance` and
the expressions of :mod:`eaog.graphs.expression`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from eaog.graphs.expression import ExpressionError, evaluate
from eaog.graphs.scene_instance import instantiate
from eaog.graphs.scene_model import Area, LoadedScene, Scene, SceneFile, SceneRobot
from eaog.graphs.spec import GRAPHS_DIR, Diagnostic, LoadedGraph, read_spec
from eaog.protocol.messages import (
    BoxShape,
    CylinderShape,
    Fact,
    GoalCheck,
    ObjectState,
)

#: A restored object is back within this distance (m) and turn (degrees) of its start.
RESTORED_M = 0.01
RESTORED_DEG = 5.0
#: An object is at a point place when its centre is within this of the point (m), at a
#: rectangle when its centre is inside it; and in both its bottom within ``REST_M`` (m) of
#: the place's surface.
AT_POINT_M = 0.03
REST_M = 0.015
#: How far inside a pose goal's tolerance the KB's belief must be for the goal to hold on
#: it (m): perception sees an object whole to about 2 mm (rings 0.3, a container's face
#: 2.1), so a belief 19.9 mm off a rod's axis was 20.02 mm off on the ground truth, past
#: its 2 cm, and the mission claimed success (Hanoi under a 2 cm push, 2 of 10). Beliefs
#: this close to a tolerance count as off their place, and are mended.
BELIEF_MARGIN_M = 0.005


def stands_at(scene: Scene, place: str, obj: ObjectState,
              position: tuple[float, float, float], margin_m: float = 0.0) -> bool:
    """An upright object whose centre is at ``position`` stands at ``place`` (``margin_m``
    inside its rectangle or radius: on a belief, ``BELIEF_MARGIN_M``)."""
    x, y, z = position
    px, py, pz = scene.places[place]
    if abs(z - obj.size.z / 2 - pz) > REST_M:
        return False
    region = scene.regions.get(place)
    if region is not None:
        return (region[0] + margin_m <= x <= region[1] - margin_m
                and region[2] + margin_m <= y <= region[3] - margin_m)
    return math.hypot(x - px, y - py) <= scene.within.get(place, AT_POINT_M) - margin_m


def place_of(scene: Scene, obj: ObjectState, position: tuple[float, float, float]
             ) -> str | None:
    """The place an upright object whose centre is at ``position`` stands at, if any (the
    first the scene lists: a rod's foot and the tower's lowest level are one spot)."""
    return next((place for place in scene.places if stands_at(scene, place, obj, position)),
                None)


def scene_path(task: str) -> Path:
    """The shipped scene of ``task`` (``graphs/TASK.scene.toml``), or a scene file path."""
    path = Path(task)
    if path.name.endswith(".scene.toml"):
        return path
    shipped = GRAPHS_DIR / f"{task}.scene.toml"
    if not shipped.exists():
        raise FileNotFoundError(f"task {task!r} has no scene ({shipped.name} in graphs/)")
    return shipped


def load_scene(path: str | Path) -> LoadedScene:
    """Parse and schema-check a scene file; raise :class:`SpecError` with lines on failure."""
    return read_spec(path, SceneFile)


def scene_of(task: str | Path, params: Mapping[str, int]) -> Scene:
    """The shipped scene of ``task`` (or a scene file) for ``params``."""
    return instantiate(load_scene(scene_path(str(task))), params)


def _corners(pose: Sequence[float], footprint: Sequence[float]) -> list[tuple[float, float]]:
    """The four corners of a base's footprint (length along its heading, width across) on
    the floor, centred at its pose."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    half_l, half_w = footprint[0] / 2, footprint[1] / 2
    return [(x + c * u - s * v, y + s * u + c * v)
            for u, v in ((half_l, half_w), (-half_l, half_w), (-half_l, -half_w),
                         (half_l, -half_w))]


def footprints_overlap(pose_a: Sequence[float], size_a: Sequence[float],
                       pose_b: Sequence[float], size_b: Sequence[float]) -> float:
    """How far two footprints (``[length, width]`` centred at ``(x, y, yaw)``) reach into
    each other on the floor (m; 0 or less: apart, by that much)."""
    return _footprint_overlap(_corners(pose_a, size_a), _corners(pose_b, size_b))


def _footprint_overlap(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> float:
    """How far two convex footprints interpenetrate (m; 0 or less: apart), by separating
    axes: the least overlap of their projections on each edge's normal."""
    least = math.inf
    for poly in (a, b):
        for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True):
            nx, ny = y0 - y1, x1 - x0
            norm = math.hypot(nx, ny)
            pa = [(px * nx + py * ny) / norm for px, py in a]
            pb = [(px * nx + py * ny) / norm for px, py in b]
            least = min(least, min(max(pa), max(pb)) - max(min(pa), min(pb)))
    return least


#: An object whose bottom is this near the floor (m) stands on it: a base's footprint may not
#: reach under it (a table, a bench), where a sample on a table is above any base.
_ON_FLOOR_M = 0.05


def robots_apart(loaded: LoadedScene, scene: Scene) -> list[Diagnostic]:
    """No two robots start on one spot, nor a robot inside furniture standing on the floor:
    their bases' footprints (the robot files') and the objects' do not overlap (touching is
    not overlapping). The simulated world also refuses robots whose bodies start inside
    each other, arms included, and a motion from a start in collision."""
    problems = []
    for a, b in itertools.combinations(scene.robots, 2):
        depth = _footprint_overlap(_corners(a.pose, a.model.footprint),
                                   _corners(b.pose, b.model.footprint))
        if depth > 1e-6:  # touching is not overlapping
            problems.append(loaded.diagnostic(
                ("robot", b.index, "pose"),
                f"robot {b.id} stands on robot {a.id}: their footprints overlap by "
                f"{depth * 1000:.0f} mm at the start"))
    for robot in scene.robots:
        for obj in scene.objects:
            centre, size = obj.pose.position, obj.size
            if centre.z - size.z / 2 > _ON_FLOOR_M:
                continue
            q = obj.pose.orientation
            yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            depth = _footprint_overlap(_corners(robot.pose, robot.model.footprint),
                                       _corners((centre.x, centre.y, yaw), (size.x, size.y)))
            if depth > 1e-6:
                problems.append(loaded.diagnostic(
                    ("robot", robot.index, "pose"),
                    f"robot {robot.id} stands inside {obj.object_id}: its footprint reaches "
                    f"{depth * 1000:.0f} mm into it at the start"))
    return problems


def graph_of(loaded: LoadedScene) -> Path:
    """The graph file the scene names: beside the scene file."""
    return Path(loaded.path).with_name(f"{loaded.spec.scene.task}.toml")


def _yaw(obj: ObjectState) -> float:
    q = obj.pose.orientation
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def _symmetry(obj: ObjectState) -> float:
    """The turn that leaves the object's shape as it was (rad): a square box's quarter
    turn, a box's half turn; a cylinder any (0: heading not compared)."""
    shape = obj.shape
    if isinstance(shape, CylinderShape) or shape is None:
        return 0.0
    if isinstance(shape, BoxShape) and math.isclose(shape.half_extents.x, shape.half_extents.y,
                                                    rel_tol=1e-6):
        return math.pi / 2
    return math.pi


def goal_checks(scene: Scene, world: Sequence[ObjectState], facts: Sequence[Fact],
                margin_m: float = 0.0) -> list[GoalCheck]:
    """Every goal of the scene against one model of the world: where its objects are
    (the KB's belief, or the robot's ground truth) and the facts that hold. ``margin_m``:
    how far inside each pose tolerance the model must be (``BELIEF_MARGIN_M`` on a belief,
    0 on the ground truth)."""
    where = {o.object_id: o for o in world}
    start = {o.object_id: o for o in scene.objects}
    holds = {(f.predicate, tuple(f.args)) for f in facts}
    out: list[GoalCheck] = []
    for goal in scene.goals:
        obj = where.get(goal.object)
        if obj is None:
            out.append(GoalCheck(goal.object, "exists", False, detail="not in the world"))
            continue
        p = obj.pose.position
        if goal.at is not None:
            there = obj.attached_to is None and stands_at(scene, goal.at, obj, (p.x, p.y, p.z),
                                                          margin_m)
            at = place_of(scene, obj, (p.x, p.y, p.z)) if obj.attached_to is None else None
            px, py, _ = scene.places[goal.at]
            region = scene.regions.get(goal.at)
            error = (0.0 if region is not None and there
                     else 1000 * math.hypot(p.x - px, p.y - py))
            out.append(GoalCheck(goal.object, f"at {goal.at}", there, error,
                                  detail="" if there else f"at {at}" if at else
                                  f"held by {obj.attached_to}" if obj.attached_to else
                                  "at no place"))
        for predicate in goal.facts:
            ok = (predicate, (goal.object,)) in holds
            out.append(GoalCheck(goal.object, predicate, ok,
                                  detail="" if ok else "not in the KB"))
        if goal.restored:
            s = start[goal.object]
            q = s.pose.position
            error_m = math.dist((p.x, p.y, p.z), (q.x, q.y, q.z))
            period = _symmetry(obj)
            turn = (abs(math.remainder(_yaw(obj) - _yaw(s), period)) if period else 0.0)
            out.append(GoalCheck(goal.object, "restored",
                                  error_m <= RESTORED_M - margin_m
                                  and math.degrees(turn) <= RESTORED_DEG,
                                  1000 * error_m, math.degrees(turn)))
    return out


__all__ = ["Area", "ExpressionError", "LoadedGraph", "LoadedScene", "Scene", "SceneRobot",
           "evaluate", "goal_checks", "graph_of", "instantiate", "load_scene",
           "robots_apart", "scene_of", "scene_path"]
