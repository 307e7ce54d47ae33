"""A scene file instantiated for a graph's parameters: section by section, checked by line.

Apart from :mod:`eaog.graphs.scene` because it is the one part that turns a scene's text
into geometry: constants, places, objects, facts, goals, areas and the room, each number
evaluated (:mod:`eaog.graphs.expression`) and checked plausible for a room, every problem
kept by the line it comes from and raised together as one :class:`SpecError`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from eaog.graphs.expression import ExpressionError, Number, evaluate
from eaog.graphs.robot import model_reference, robot_at
from eaog.graphs.scene_model import (
    DEFAULT_FIXTURES,
    OBSTACLE,
    Area,
    Goal,
    LoadedScene,
    ObjectSpec,
    Scene,
    SceneRobot,
)
from eaog.graphs.spec import Diagnostic, ForEach, SpecError, Where, foreach_values
from eaog.protocol.keys import ROBOT_ID
from eaog.protocol.messages import (
    BoxShape,
    CylinderShape,
    Fact,
    ObjectState,
    Pose,
    Quat,
    RingShape,
    Vec3,
)


def _numbers(env: Mapping[str, str]) -> dict[str, float]:
    out = {}
    for name, text in env.items():
        try:
            out[name] = float(text)
        except ValueError:
            continue
    return out


def instantiate(loaded: LoadedScene, params: Mapping[str, int]) -> Scene:
    """The scene for ``params`` (the graph's parameters, defaults applied); raise
    :class:`SpecError` listing every problem by line."""
    return _Instantiation(loaded, params).scene()


class _Instantiation:
    """One scene file instantiated: section by section, every problem kept by its line."""

    def __init__(self, loaded: LoadedScene, params: Mapping[str, int]) -> None:
        self.loaded, self.spec, self.params = loaded, loaded.spec, params
        self.errors: list[Diagnostic] = []
        self.names: dict[str, Any] = {k: float(v) for k, v in params.items()}
        self.places: dict[str, tuple[float, float, float]] = {}
        self.regions: dict[str, tuple[float, float, float, float]] = {}
        self.capacities: dict[str, int] = {}
        self.within: dict[str, float] = {}
        self.objects: list[ObjectState] = []
        self.facts: list[Fact] = []

    def scene(self) -> Scene:
        self._constants()
        self._places()
        self.names.update(self.places)
        self._objects()
        self._facts()
        goals, areas, room = self._goals(), self._areas(), self._room()
        robots = self._robots()
        if self.errors:
            raise SpecError(self.errors)
        return Scene(tuple(self.objects), tuple(self.facts), self.places,
                     {k: v for k, v in self.names.items() if isinstance(v, float)}, areas,
                     room, self.regions, self.capacities, tuple(goals), self.within,
                     tuple(robots), self._fixtures())

    def _fixtures(self) -> frozenset[str]:
        declared = self.loaded.spec.scene.fixtures
        return frozenset((*(DEFAULT_FIXTURES if declared is None else declared), OBSTACLE))

    def error(self, where: Where, text: str) -> None:
        self.errors.append(self.loaded.diagnostic(where, text))

    def each(self, where: Where, foreach: ForEach) -> Iterator[tuple[int, dict[str, str]]]:
        try:
            yield from enumerate(foreach_values(foreach, self.params))
        except ValueError as error:
            self.error((*where, "foreach"), str(error))

    def _constants(self) -> None:
        """The scene's constants, each from the parameters and those before it."""
        for name, text in self.spec.constants.items():
            try:
                self.names[name] = evaluate(text, self.names)
            except ExpressionError as error:
                self.error(("constants", name), str(error))

    def _places(self) -> None:
        """The places: points, their rectangles, radii and capacities (a place may be given
        relative to one before it)."""
        for i, place in enumerate(self.spec.place):
            for _, env in self.each(("place", i), place.foreach):
                try:
                    xyz = _xyz(place.at, {**self.names, **_numbers(env)}, env)
                    self.places[place.id.format_map(env)] = xyz
                except (ExpressionError, KeyError, ValueError) as error:
                    self.error(("place", i, "at"), _why(error))
                    continue
                pid = place.id.format_map(env)
                try:
                    _plausible(xyz, None)
                except ValueError as error:  # reported; the place stays, for what refers to it
                    self.error(("place", i, "at"), f"place {pid}: {error}")
                if pid in self.names:  # a constant, a parameter or an earlier place
                    self.error(("place", i, "id"), f"place {pid!r}: the "
                               "name is taken (by a place, a constant or a "
                               "parameter)")
                self.names[pid] = xyz  # later places may be given relative to this one
                if place.size is not None:
                    try:
                        sx, sy = _size(place.size, {**self.names, **_numbers(env)}, env)
                        self.regions[pid] = (xyz[0] - sx / 2, xyz[0] + sx / 2,
                                             xyz[1] - sy / 2, xyz[1] + sy / 2)
                    except (ExpressionError, KeyError, ValueError) as error:
                        self.error(("place", i, "size"), _why(error))
                if place.within is not None:
                    try:
                        if place.size is not None:
                            raise ValueError("a place with a size has no 'within': an object is "
                                             "at it when its centre is inside the rectangle")
                        radius = _number(place.within, {**self.names, **_numbers(env)}, env)
                        if not radius > 0:
                            raise ValueError(f"'within' must be positive, got {radius}")
                        self.within[pid] = radius
                    except (ExpressionError, KeyError, ValueError) as error:
                        self.error(("place", i, "within"), _why(error))
                if place.capacity is not None:
                    if place.capacity < 1:
                        self.error(("place", i, "capacity"),
                                   f"capacity must be at least 1, got "
                                   f"{place.capacity}")
                    else:
                        self.capacities[pid] = place.capacity

    def _objects(self) -> None:
        """The objects, each checked plausible and its id unique."""
        ids: set[str] = set()
        for i, obj in enumerate(self.spec.object):
            for k, env in self.each(("object", i), obj.foreach):
                try:
                    made = _object(obj, k, env, {**self.names, **_numbers(env)})
                except (ExpressionError, KeyError, ValueError) as error:
                    self.error(("object", i), f"{obj.id}: {_why(error)}")
                    continue
                try:
                    p = made.pose.position
                    _plausible((p.x, p.y, p.z), made.size)
                except ValueError as error:
                    self.error(("object", i), f"{made.object_id}: {error}")
                if obj.mass is not None and not 0 < obj.mass < math.inf:
                    self.error(("object", i, "mass"), f"{made.object_id}: "
                               f"a mass is positive (kg), got {obj.mass}")
                if made.object_id in ids:
                    self.error(("object", i, "id"), f"object "
                               f"{made.object_id!r}: another object has "
                               "this id (the world would hold only one)")
                ids.add(made.object_id)
                self.objects.append(made)

    def _facts(self) -> None:
        """The start facts the file states."""
        for i, fact in enumerate(self.spec.fact):
            for _, env in self.each(("fact", i), fact.foreach):
                try:
                    self.facts.append(Fact(fact.predicate, [a.format_map(env) for a in fact.args]))
                except (KeyError, ValueError) as error:
                    self.error(("fact", i, "args"), _why(error))

    def _goals(self) -> list[Goal]:
        """The goals."""
        goals: list[Goal] = []
        for i, goal in enumerate(self.spec.goal):
            for _, env in self.each(("goal", i), goal.foreach):
                try:
                    goals.append(Goal(goal.object.format_map(env),
                                      None if goal.at is None else goal.at.format_map(env),
                                      tuple(goal.facts), goal.restored))
                except (KeyError, ValueError) as error:
                    self.error(("goal", i, "object"), _why(error))
        return goals

    def _areas(self) -> dict[str, Area]:
        """The areas the base works from."""
        areas: dict[str, Area] = {}
        for i, area in enumerate(self.spec.area):
            for _, env in self.each(("area", i), area.foreach):
                try:
                    if area.id.format_map(env) in areas:
                        self.error(("area", i, "id"), f"area "
                                   f"{area.id.format_map(env)!r}: another "
                                   "area has this id")
                    areas[area.id.format_map(env)] = Area(
                        _rectangle(area.region, {**self.names, **_numbers(env)}, env),
                        _number(area.facing, self.names, env))
                except (ExpressionError, KeyError, ValueError) as error:
                    self.error(("area", i, "region"), _why(error))
        return areas

    def _robots(self) -> list[SceneRobot]:
        """The robots the scene places: each model found and checked (its own problems
        prefixed with the robot's id), each pose on the floor, each id once."""
        if not self.spec.robot:
            self.error(("scene",), 'the scene places no robot: add a [[robot]] table, e.g. '
                       '[[robot]] id = "pr2" model = "pr2" (a shipped robot\'s name, or a '
                       'robot file\'s path relative to the scene; pose = [x, y, yaw], default '
                       '[0, 0, 0])')
            return []
        robots: list[SceneRobot] = []
        seen: set[str] = set()
        for i, spec in enumerate(self.spec.robot):
            if spec.id in seen:
                self.error(("robot", i, "id"), f"robot {spec.id!r}: another robot has this id")
            if not ROBOT_ID.match(spec.id):
                self.error(("robot", i, "id"), f"robot id {spec.id!r}: letters, digits and "
                           "'-' only (it names the robot's keys and processes, "
                           "motion_planner_ID_AGENT, so no '_' nor '.')")
            seen.add(spec.id)
            try:
                path = model_reference(spec.model, Path(self.loaded.path))
            except FileNotFoundError as error:
                self.error(("robot", i, "model"), f"robot {spec.id!r}: {error}")
                continue
            model, problems = robot_at(path)
            for problem in problems:
                self.error(("robot", i, "model"), f"robot {spec.id!r} (model {spec.model}): "
                           f"{problem}")
            pose = self._pose(i, spec.pose)
            if model is not None and pose is not None:
                robots.append(SceneRobot(spec.id, model, pose,
                                         None if spec.agents is None else dict(spec.agents), i))
        return robots

    def _pose(self, i: int, values: list[Number]) -> tuple[float, float, float] | None:
        try:
            if len(values) != 3:
                raise ValueError(f"a robot's pose is [x, y, yaw], not {len(values)} numbers")
            x, y, yaw = (_number(v, self.names, {}) for v in values)
            _plausible((x, y, 0.0), None)
        except (ExpressionError, ValueError) as error:
            self.error(("robot", i, "pose"), _why(error))
            return None
        return x, y, yaw

    def _room(self) -> tuple[float, float, float, float] | None:
        """The room's rectangle, if the file gives one."""
        room = None
        if self.spec.scene.room is not None:
            try:
                room = _rectangle(self.spec.scene.room, self.names, {})
            except (ExpressionError, ValueError) as error:
                self.error(("scene", "room"), _why(error))
        return room


#: What a room holds, at most: a scene is a room of a building, a habitat's module or a
#: lab, whose objects stand on its floor within these (m). A value past them is a typo or a
#: unit mistake (mm for m), caught where it is written, not after the stack started.
MAX_EXTENT_M = 100.0
MAX_HEIGHT_M = 5.0
#: An object may sink this far into the floor (rounding), no further (m).
FLOOR_SLACK_M = 1e-3


def _plausible(xyz: tuple[float, float, float], size: Vec3 | None) -> None:
    """Raise ValueError for a position or size no room holds."""
    x, y, z = xyz
    if max(abs(x), abs(y)) > MAX_EXTENT_M:
        raise ValueError(f"({x:g}, {y:g}) is more than {MAX_EXTENT_M:g} m from the origin: "
                         "no room is that large")
    if size is None:
        if not -FLOOR_SLACK_M <= z <= MAX_HEIGHT_M:
            raise ValueError(f"height {z:g} m is not between the floor and "
                             f"{MAX_HEIGHT_M:g} m")
        return
    if max(size.x, size.y) > MAX_EXTENT_M or size.z > MAX_HEIGHT_M:
        raise ValueError(f"{size.x:g} x {size.y:g} x {size.z:g} m is larger than any room "
                         f"holds ({MAX_EXTENT_M:g} m across, {MAX_HEIGHT_M:g} m high)")
    if z - size.z / 2 < -FLOOR_SLACK_M or z + size.z / 2 > MAX_HEIGHT_M:
        raise ValueError(f"it reaches from {z - size.z / 2:g} to {z + size.z / 2:g} m high: "
                         f"not between the floor and {MAX_HEIGHT_M:g} m")


def _size(values: list[Number], names: Mapping[str, Any],
          env: Mapping[str, str]) -> tuple[float, float]:
    if len(values) != 2:
        raise ValueError(f"a place's size is [x, y], not {len(values)} numbers")
    sx, sy = (_number(v, names, env) for v in values)
    if not (sx > 0 and sy > 0):
        raise ValueError(f"a place's size must be positive, got {[sx, sy]}")
    return sx, sy


def _rectangle(values: list[Number], names: Mapping[str, Any],
               env: Mapping[str, str]) -> tuple[float, float, float, float]:
    if len(values) != 4:
        raise ValueError(f"a region is [x_min, x_max, y_min, y_max], not {len(values)} numbers")
    x0, x1, y0, y1 = (_number(v, names, env) for v in values)
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"a region needs x_min < x_max and y_min < y_max, got "
                         f"{[x0, x1, y0, y1]}")
    return x0, x1, y0, y1


def _why(error: Exception) -> str:
    if isinstance(error, KeyError):
        return f"placeholder {{{error.args[0]}}} is not a foreach variable here"
    return str(error)


def _number(value: Number, names: Mapping[str, Any], env: Mapping[str, str]) -> float:
    """``value`` with its ``{placeholders}`` filled from ``env``, evaluated."""
    return evaluate(value.format_map(env) if isinstance(value, str) else value, names)


def _xyz(values: list[Number], names: Mapping[str, Any],
         env: Mapping[str, str]) -> tuple[float, float, float]:
    if len(values) != 3:
        raise ValueError(f"a position has 3 numbers (x, y, z), not {len(values)}")
    x, y, z = (_number(v, names, env) for v in values)
    return x, y, z


def _object(spec: ObjectSpec, k: int, env: Mapping[str, str],
            names: Mapping[str, Any]) -> ObjectState:
    shapes = [(kind, values) for kind, values in
              (("box", spec.box), ("cylinder", spec.cylinder), ("ring", spec.ring))
              if values is not None]
    if len(shapes) != 1:
        raise ValueError("give exactly one of box, cylinder and ring")
    kind, raw = shapes[0]
    dims = [_number(v, names, env) for v in raw]
    wanted = {"box": 3, "cylinder": 2, "ring": 3}[kind]
    if len(dims) != wanted or min(dims) <= 0:
        raise ValueError(f"a {kind} takes {wanted} positive sizes, got {dims}")
    shape: BoxShape | CylinderShape | RingShape
    if kind == "box":
        shape, size = BoxShape(Vec3(*(d / 2 for d in dims))), Vec3(*dims)
    elif kind == "cylinder":
        shape, size = CylinderShape(dims[0], dims[1]), Vec3(2 * dims[0], 2 * dims[0], dims[1])
    else:
        if dims[0] >= dims[1]:
            raise ValueError(f"a ring's inner radius {dims[0]} must be below its outer "
                             f"{dims[1]}")
        shape, size = RingShape(dims[0], dims[1], dims[2]), Vec3(2 * dims[1], 2 * dims[1],
                                                                dims[2])
    colour = spec.palette[k % len(spec.palette)] if spec.palette else spec.rgba
    rgba = tuple(_number(c, names, env) for c in colour)
    if len(rgba) != 4 or not all(0 <= c <= 1 for c in rgba):
        raise ValueError(f"a colour is 4 numbers in [0, 1] (r, g, b, a), got {list(rgba)}")
    yaw = _number(spec.yaw, names, env)
    orientation = Quat() if yaw == 0 else Quat(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return ObjectState(object_id=spec.id.format_map(env), category=spec.category,
                       pose=Pose(Vec3(*_xyz(spec.at, names, env)), orientation), size=size,
                       shape=shape, rgba=(rgba[0], rgba[1], rgba[2], rgba[3]))
