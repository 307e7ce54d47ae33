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
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from eaog.graphs.spec import (
    GRAPHS_DIR,
    Diagnostic,
    ForEach,
    Loaded,
    LoadedGraph,
    SpecError,
    Where,
    foreach_values,
    read_spec,
)
from eaog.protocol.messages import (
    BoxShape,
    CylinderShape,
    Fact,
    GoalCheck,
    ObjectState,
    Pose,
    Quat,
    RingShape,
    Vec3,
)

Number = float | int | str


class _Spec(msgspec.Struct, forbid_unknown_fields=True):
    pass


class SceneHeader(_Spec):
    #: The graph this scene belongs to (``graphs/TASK.toml``).
    task: str
    title: str
    doc: str
    #: The room's floor, ``[x_min, x_max, y_min, y_max]`` (m): everything stands inside it,
    #: and the base drives only inside it.
    room: list[Number] | None = None


class AreaSpec(_Spec):
    """Where the base stands to serve a part of the room (``navigate(to=AREA)``): the
    region of floor its centre may take, ``[x_min, x_max, y_min, y_max]``, and the heading
    (rad) it faces there."""

    id: str
    region: list[Number]
    doc: str
    facing: Number = 0.0
    foreach: ForEach = {}


class PlaceSpec(_Spec):
    """A named point where things are put (``at``: x, y and the height of the surface). With
    a ``size`` ([x, y], m) it is a rectangle centred there, in which objects are set down
    wherever they fit (a table top, a receptacle's floor seen through its open top); with a
    ``capacity`` it holds at most that many objects. Without a size, an object is at the
    point when its centre is ``within`` that distance of it (m; default ``AT_POINT_M``)."""

    id: str
    at: list[Number]
    doc: str
    size: list[Number] | None = None
    capacity: int | None = None
    within: Number | None = None
    foreach: ForEach = {}


class ObjectSpec(_Spec):
    id: str
    category: str
    at: list[Number]
    doc: str
    yaw: Number = 0.0
    #: Exactly one shape: a box's full size, a cylinder's radius and height, a ring's inner
    #: radius, outer radius and thickness (m).
    box: list[Number] | None = None
    cylinder: list[Number] | None = None
    ring: list[Number] | None = None
    #: A colour (r, g, b, a in [0, 1]); or a ``palette``: copy k of a ``foreach`` takes
    #: colour k modulo its length.
    rgba: list[Number] = msgspec.field(default_factory=lambda: [0.7, 0.7, 0.7, 1.0])
    palette: list[list[Number]] = []
    foreach: ForEach = {}
    #: What it weighs (kg), if known: an object the graph's actions pick up is checked
    #: against what the robot's arm lifts before a run.
    mass: float | None = None


class GoalSpec(_Spec):
    """What must hold of an object when the task is done, checked on the robot's ground
    truth and the KB: it stands ``at`` a place, the ``facts`` (predicates of it) hold, and
    if ``restored`` it is back where it started (within ``RESTORED_M`` and ``RESTORED_DEG``,
    its heading compared modulo its shape's symmetry)."""

    object: str
    doc: str
    at: str | None = None
    facts: list[str] = []
    restored: bool = False
    foreach: ForEach = {}


class FactSpec(_Spec):
    predicate: str
    args: list[str]
    doc: str = ""
    foreach: ForEach = {}


class SceneFile(_Spec):
    scene: SceneHeader
    constants: dict[str, Number] = {}
    area: list[AreaSpec] = []
    place: list[PlaceSpec] = []
    object: list[ObjectSpec] = []
    fact: list[FactSpec] = []
    goal: list[GoalSpec] = []


@dataclass(frozen=True)
class Scene:
    """One scene instantiated: the objects and facts of the task's start, the places."""

    objects: tuple[ObjectState, ...]
    facts: tuple[Fact, ...]
    places: Mapping[str, tuple[float, float, float]]
    constants: Mapping[str, float]
    #: Each area's base region (x_min, x_max, y_min, y_max) and heading.
    areas: Mapping[str, Area] = field(default_factory=dict)
    room: tuple[float, float, float, float] | None = None
    #: The places that are rectangles, as (x_min, x_max, y_min, y_max); and how many objects
    #: the places with a capacity hold.
    regions: Mapping[str, tuple[float, float, float, float]] = field(default_factory=dict)
    capacities: Mapping[str, int] = field(default_factory=dict)
    #: What must hold at the end (``[[goal]]``), per object.
    goals: tuple[Goal, ...] = ()
    #: The point places with their own ``within`` (m): how near an object's centre is when
    #: it stands there (the others: ``AT_POINT_M``).
    within: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Goal:
    object: str
    at: str | None
    facts: tuple[str, ...]
    restored: bool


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


@dataclass(frozen=True)
class Area:
    region: tuple[float, float, float, float]
    facing: float


LoadedScene = Loaded[SceneFile]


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


# --- expressions ----------------------------------------------------------------------------

_BINARY: dict[type[ast.operator], Callable[[float, float], float]] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
    ast.Div: operator.truediv, ast.FloorDiv: operator.floordiv, ast.Mod: operator.mod,
    ast.Pow: operator.pow}
_FUNCTIONS: dict[str, Callable[..., float]] = {"min": min, "max": max, "abs": abs}


class ExpressionError(ValueError):
    pass


def evaluate(text: Number, names: Mapping[str, Any]) -> float:
    """A number, or an arithmetic expression over ``names`` (numbers, or places with
    ``.x .y .z``). Raises ExpressionError saying what is wrong."""
    if isinstance(text, int | float):
        return float(text)
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as error:
        raise ExpressionError(f"{text!r} is not an arithmetic expression: {error.msg}") \
            from None

    def value(node: ast.AST) -> float:
        match node:
            case ast.Constant(value=int() | float() as number) if not isinstance(number, bool):
                return float(number)
            case ast.Name(id=name):
                if name not in names:
                    raise ExpressionError(f"{text!r}: unknown name {name!r}")
                found = names[name]
                if not isinstance(found, float | int):
                    raise ExpressionError(f"{text!r}: {name!r} is a place; say {name}.x")
                return float(found)
            case ast.Attribute(value=ast.Name(id=name), attr=("x" | "y" | "z") as axis):
                place = names.get(name)
                if not isinstance(place, tuple):
                    raise ExpressionError(f"{text!r}: no place {name!r}")
                return float(place["xyz".index(axis)])
            case ast.BinOp(left=left, op=op, right=right) if type(op) in _BINARY:
                return _BINARY[type(op)](value(left), value(right))
            case ast.UnaryOp(op=ast.USub(), operand=operand):
                return -value(operand)
            case ast.Call(func=ast.Name(id=fn), args=args, keywords=[]) if fn in _FUNCTIONS:
                return float(_FUNCTIONS[fn](*(value(a) for a in args)))
        raise ExpressionError(f"{text!r}: only numbers, names, places' .x .y .z, "
                              f"+ - * / // % **, min, max and abs")

    try:
        result = value(tree.body)
    except ZeroDivisionError:
        raise ExpressionError(f"{text!r} divides by zero") from None
    except OverflowError:
        raise ExpressionError(f"{text!r} is too large") from None
    if not math.isfinite(result):
        raise ExpressionError(f"{text!r} is not a finite number")
    return result


# --- instantiation --------------------------------------------------------------------------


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
        if self.errors:
            raise SpecError(self.errors)
        return Scene(tuple(self.objects), tuple(self.facts), self.places,
                     {k: v for k, v in self.names.items() if isinstance(v, float)}, areas,
                     room, self.regions, self.capacities, tuple(goals), self.within)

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


def scene_of(task: str | Path, params: Mapping[str, int]) -> Scene:
    """The shipped scene of ``task`` (or a scene file) for ``params``."""
    return instantiate(load_scene(scene_path(str(task))), params)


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


__all__ = ["ExpressionError", "LoadedGraph", "LoadedScene", "Scene", "evaluate",
           "goal_checks", "graph_of", "instantiate", "load_scene", "scene_of", "scene_path"]
