"""The scene's data: the schema a scene file is read into, and the Scene it instantiates to.

Apart from :mod:`eaog.graphs.scene` so that instantiation (:mod:`eaog.graphs.scene_instance`)
and the scene's loaders and goal checks share these types without importing each other.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import msgspec

from eaog.graphs.expression import Number
from eaog.graphs.robot import RobotModel
from eaog.graphs.spec import ForEach, Loaded
from eaog.protocol.messages import Fact, ObjectState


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
    #: The object categories that never move: furniture, fixtures, equipment. Nothing grasps
    #: them, perception does not move them, disturbances leave them. Default
    #: ``DEFAULT_FIXTURES``; ``obstacle`` (bodies put in the world unplanned) always is one.
    fixtures: list[str] | None = None


class RobotSpec(_Spec):
    """A robot the scene places (``[[robot]]``): its ``id``, its ``model`` (a shipped robot's
    name, ``"pr2"``, or a robot file's path relative to the scene file) and where its base
    stands, ``pose = [x, y, yaw]`` (m, rad)."""

    id: str
    model: str
    pose: list[Number] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Which of the graph's arm and base agents this robot's agents are: ``{ right_arm =
    #: "arm" }`` (graph agent = robot agent). None: each graph agent named as one of the
    #: robot's is that one. Given, it is the whole binding: a graph agent it leaves out has
    #: no body here, and the hyper-arcs that need it are left out of the task.
    agents: dict[str, str] | None = None
    doc: str = ""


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
    robot: list[RobotSpec] = []
    area: list[AreaSpec] = []
    place: list[PlaceSpec] = []
    object: list[ObjectSpec] = []
    fact: list[FactSpec] = []
    goal: list[GoalSpec] = []


#: The categories a scene's ``fixtures`` default to.
DEFAULT_FIXTURES = ("table", "rod", "device", "furniture")
#: The category of bodies put in the world unplanned (a test's, a disturbance's): a fixture.
OBSTACLE = "obstacle"
#: A scene's fixtures when it declares none.
STANDARD_FIXTURES = frozenset((*DEFAULT_FIXTURES, OBSTACLE))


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
    #: The robots the scene places (``[[robot]]``), in the file's order.
    robots: tuple[SceneRobot, ...] = ()
    #: The categories that never move (``[scene] fixtures``, and ``OBSTACLE``).
    fixtures: frozenset[str] = STANDARD_FIXTURES


@dataclass(frozen=True)
class SceneRobot:
    """A robot of a scene: its id, its checked model and where its base stands."""

    id: str
    model: RobotModel
    #: ``(x, y, yaw)`` on the floor (m, rad).
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: The scene's binding of graph agents to this robot's (``RobotSpec.agents``); None: by
    #: name.
    agents: Mapping[str, str] | None = None
    #: The line of the robot's table in the scene file (for problems of its binding).
    index: int = 0


@dataclass(frozen=True)
class Goal:
    object: str
    at: str | None
    facts: tuple[str, ...]
    restored: bool


@dataclass(frozen=True)
class Area:
    region: tuple[float, float, float, float]
    facing: float


LoadedScene = Loaded[SceneFile]
