"""``eaog graph check`` of a scene file: what the expert approves of the world, by line.

A scene passes when it parses and matches the schema, names a graph file beside it, builds
with the graph's default parameters (every expression, place and shape valid), holds no two
initial objects inside each other (a ring threaded on a rod is not an overlap; touching is
not either) and no two robots' footprints on one spot, and has an object for every
``object=`` and a place or object for every ``at=`` that the graph's actions name.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping
from pathlib import Path

from eaog.graphs.binding import Binding, bind_agents, leftover_problems
from eaog.graphs.domains import DOMAINS
from eaog.graphs.instance import Instantiator
from eaog.graphs.model import ArcData
from eaog.graphs.scene import (
    LoadedScene,
    Scene,
    graph_of,
    instantiate,
    load_scene,
    robots_apart,
)
from eaog.graphs.spec import Diagnostic, SpecError, load
from eaog.protocol.messages import (
    Action,
    ActionKind,
    AgentKind,
    CylinderShape,
    ObjectState,
    RingShape,
)

#: Objects may touch (a disk on the table) within this much (m).
_TOUCH_M = 1e-6


def check_scene(path: str | Path, params: Mapping[str, int] | None = None,
                graph_file: Path | None = None, recoveries: bool = True) -> list[Diagnostic]:
    """Every problem of the scene with the graph's ``params`` (its defaults for any not
    given; ValueError for a parameter out of its range). ``graph_file``: the graph the
    scene is for (a scene chosen with ``--scene``, any name, anywhere: its ``[scene].task``
    is that graph's ``[task].name``); default ``TASK.toml`` beside ``TASK.scene.toml``.
    ``recoveries``: also the recoveries' categories, once all else holds (the TMP
    Interface's preflight asks for them last: an object of the wrong category is better
    named by what cannot be done with it)."""
    try:
        loaded = load_scene(path)
    except SpecError as error:
        return error.diagnostics
    named = Path(path).name.removesuffix(".scene.toml").split(".")[0]
    if graph_file is None and loaded.spec.scene.task != named:
        return [loaded.diagnostic(("scene", "task"), f"the scene's task is "
                                  f"{loaded.spec.scene.task!r} but its file is "
                                  f"{Path(path).name}: a task's scene is TASK.scene.toml, or "
                                  "TASK.VARIANT.scene.toml for another world of it, beside "
                                  "TASK.toml (or name it with --scene)")]
    graph_path = graph_file or graph_of(loaded)
    if not graph_path.exists():
        return [loaded.diagnostic(("scene", "task"), f"the scene's task "
                                  f"{loaded.spec.scene.task!r} has no graph file "
                                  f"{graph_path.name} beside it")]
    try:
        graph = Instantiator(load(graph_path))
    except SpecError:
        return [_graph_broken(loaded, graph_path)]
    if loaded.spec.scene.task != graph.spec.task.name:
        return [loaded.diagnostic(("scene", "task"), f"the scene's task is "
                                  f"{loaded.spec.scene.task!r}, not {graph_path.name}'s "
                                  f"{graph.spec.task.name!r}")]
    values = graph.parameters(params)
    try:
        scene = instantiate(loaded, values)
    except SpecError as error:
        return error.diagnostics
    try:
        unknown = _unknown_objects(loaded, scene, graph, values)
    except SpecError:  # the graph's own check says what (eaog graph check GRAPH)
        return [_graph_broken(loaded, graph_path)]
    robots = robots_apart(loaded, scene)
    if not robots:
        binding, robots = bind_agents(graph.loaded, loaded, scene)
        robots = (robots or leftover_problems(graph.loaded, values, binding)
                  or _one_robot_each(loaded, scene, graph, values, binding))
    problems = [*robots, *_outside(loaded, scene), *_overlaps(loaded, scene), *unknown,
                *_goals(loaded, scene), *_devices(loaded, scene, graph)]
    return problems or (_recoveries(loaded, scene, graph) if recoveries else [])


def _recoveries(loaded: LoadedScene, scene: Scene, graph: Instantiator) -> list[Diagnostic]:
    """Each category a ``[[recovery]]`` of the graph mends is one of the scene's objects'
    (a misspelt one would never apply, and a push would end the mission)."""
    have = {o.category for o in scene.objects}
    named = {c for r in graph.spec.recovery for c in r.category}
    missing = sorted(named - have)
    if not missing:
        return []
    return [loaded.diagnostic(("scene", "task"), "the graph's recoveries mend categories no "
                              f"object of the scene has: {', '.join(missing)} (the scene's: "
                              f"{', '.join(sorted(have))})")]


def _graph_broken(loaded: LoadedScene, graph: Path) -> Diagnostic:
    return loaded.diagnostic(("scene", "task"), f"not checked against {graph.name}: that "
                             f"graph has errors of its own (`eaog graph check {graph}`)")


def _goals(loaded: LoadedScene, scene: Scene) -> list[Diagnostic]:
    """A goal names an object of the scene and, with ``at``, one of its places."""
    ids = {o.object_id for o in scene.objects}
    problems = []
    for i, spec in enumerate(loaded.spec.goal):
        names = [g for g in scene.goals if g.object.startswith(spec.object.split("{", 1)[0])]
        for goal in names:
            if goal.object not in ids:
                problems.append(loaded.diagnostic(("goal", i, "object"),
                                                  f"goal on {goal.object!r}: no such object"))
            if goal.at is not None and goal.at not in scene.places:
                problems.append(loaded.diagnostic(("goal", i, "at"),
                                                  f"goal: {goal.object} at {goal.at!r}: no such "
                                                  "place"))
    return problems


def _devices(loaded: LoadedScene, scene: Scene, graph: Instantiator) -> list[Diagnostic]:
    """A device agent works on what is inside its place: one named after it, with a size."""
    problems = []
    for name, agent in graph.spec.agents.items():
        if agent.kind is AgentKind.DEVICE and name not in scene.regions:
            problems.append(loaded.diagnostic(("scene", "task"), f"device {name!r} of the "
                                              f"graph has no place {name!r} with a size here "
                                              "(its inside)"))
    return problems


def element_index(loaded: LoadedScene, kind: str, element_id: str) -> int:
    """The ``[[kind]]`` element (``object``, ``place``, ``area``) an instantiated id came
    from, by its id template (its first element if none matches)."""
    templates: dict[str, list[str]] = {
        "object": [e.id for e in loaded.spec.object], "place": [e.id for e in loaded.spec.place],
        "area": [e.id for e in loaded.spec.area]}
    for i, template in enumerate(templates[kind]):
        if element_id == template or ("{" in template
                                      and element_id.startswith(template.split("{", 1)[0])):
            return i
    return 0


def _outside(loaded: LoadedScene, scene: Scene) -> list[Diagnostic]:
    """Objects, places and areas that do not lie within the room's floor."""
    if scene.room is None:
        return []
    x0, x1, y0, y1 = scene.room
    problems = []

    def within(lo: tuple[float, float], hi: tuple[float, float]) -> bool:
        return x0 <= lo[0] and hi[0] <= x1 and y0 <= lo[1] and hi[1] <= y1

    for obj in scene.objects:
        lo, hi = _box(obj)
        if not within(lo[:2], hi[:2]):
            where = ("object", element_index(loaded, "object", obj.object_id))
            problems.append(loaded.diagnostic(where, f"{obj.object_id} is outside the room"))
    for name, (x, y, _) in scene.places.items():
        if not within((x, y), (x, y)):
            problems.append(loaded.diagnostic(("place", element_index(loaded, "place", name)),
                                              f"place {name} is outside the room"))
    for name, area in scene.areas.items():
        ax0, ax1, ay0, ay1 = area.region
        if not within((ax0, ay0), (ax1, ay1)):
            problems.append(loaded.diagnostic(("area", element_index(loaded, "area", name)),
                                              f"area {name} is outside the room"))
    return problems


def _box(obj: ObjectState) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    p, s = obj.pose.position, obj.size
    return ((p.x - s.x / 2, p.y - s.y / 2, p.z - s.z / 2),
            (p.x + s.x / 2, p.y + s.y / 2, p.z + s.z / 2))


def _overlaps(loaded: LoadedScene, scene: Scene) -> list[Diagnostic]:
    """Axis-aligned boxes that interpenetrate; a ring around a cylinder is threaded."""
    problems = []
    for a, b in itertools.combinations(scene.objects, 2):
        shapes = {type(a.shape), type(b.shape)}
        if shapes == {RingShape, CylinderShape}:
            continue
        (alo, ahi), (blo, bhi) = _box(a), _box(b)
        depth = min(min(ahi[k], bhi[k]) - max(alo[k], blo[k]) for k in range(3))
        if depth > _TOUCH_M:
            problems.append(loaded.diagnostic(
                ("object", element_index(loaded, "object", b.object_id)),
                f"{b.object_id} overlaps {a.object_id} by {depth * 1000:.1f} mm at the start"))
    return problems


def graph_arcs(graph: Instantiator, params: Mapping[str, int]) -> Iterator[ArcData]:
    """The graph's hyper-arcs with ``params`` (a staged task's: in the domain's example
    stages); SpecError when the graph does not instantiate."""
    domain = graph.spec.task.domain
    bindings = ([dict(s.binding) for s in DOMAINS[domain].example_stages(params)]
                if domain is not None else [{}])
    for binding in bindings:
        yield from graph.instantiate(params, binding).arcs


def graph_actions(graph: Instantiator, params: Mapping[str, int]) -> Iterator[Action]:
    """Every action of the graph's hyper-arcs with ``params`` (see :func:`graph_arcs`)."""
    for arc in graph_arcs(graph, params):
        yield from arc.actions


def _one_robot_each(loaded: LoadedScene, scene: Scene, graph: Instantiator,
                    params: Mapping[str, int], binding: Binding) -> list[Diagnostic]:
    """A hyper-arc runs on one robot (the TMP Interface's part for that robot drives its
    agents): the scene must not bind its arm and base agents to two robots. Said at the
    second robot's ``agents``, naming the first few such hyper-arcs."""
    split: dict[str, list[str]] = {}  # the later robot (the scene's order) -> its hyper-arcs
    order = [r.id for r in scene.robots]
    for arc in graph_arcs(graph, params):
        robots = sorted({binding.bodies[a.agent][0] for a in arc.actions
                         if a.agent in binding.bodies}, key=order.index)
        if len(robots) > 1:
            arcs = split.setdefault(robots[-1], [])
            if arc.name not in arcs:
                arcs.append(arc.name)
    problems = []
    for robot in scene.robots:
        shared = split.get(robot.id, [])
        if shared:
            shown = ", ".join(shared[:3]) + (f" and {len(shared) - 3} more"
                                             if len(shared) > 3 else "")
            problems.append(loaded.diagnostic(
                ("robot", robot.index, "agents"),
                f"robot {robot.id} plays agents of hyper-arcs that other robots' agents act "
                f"in too ({shown}): a hyper-arc runs on one robot, so bind each hyper-arc's "
                "arm and base agents to one robot (or split the hyper-arc in the graph)"))
    return problems


def _unknown_objects(loaded: LoadedScene, scene: Scene, graph: Instantiator,
                     params: Mapping[str, int]) -> list[Diagnostic]:
    """Every ``object=`` of the graph's actions (default parameters, the domain's example
    stages) must be an object of the scene, every ``at=`` a place or an object."""
    ids = {o.object_id for o in scene.objects}
    wheres = ids | set(scene.places)
    missing: set[str] = set()
    nowhere: set[str] = set()
    unreached: set[str] = set()
    for action in graph_actions(graph, params):
        obj, at = action.params.get("object"), action.params.get("at")
        if obj is not None and obj not in ids:
            missing.add(obj)
        if at is not None and at not in wheres:
            nowhere.add(at)
        to = action.params.get("to")
        if action.kind is ActionKind.NAVIGATE and to not in scene.areas:
            unreached.add(str(to))
    problems = []
    if missing:
        problems.append(loaded.diagnostic(("scene", "task"), "the graph's actions name objects "
                                          f"the scene does not have: {', '.join(sorted(missing))}"))
    if nowhere:
        problems.append(loaded.diagnostic(("scene", "task"), "the graph's actions name places "
                                          f"the scene does not have: {', '.join(sorted(nowhere))}"))
    if unreached:
        problems.append(loaded.diagnostic(("scene", "task"), "the graph's navigate actions "
                                          f"name areas the scene does not have: "
                                          f"{', '.join(sorted(unreached))}"))
    return problems
