"""What the TMP Interface can tell of a task from its files alone, before anything starts.

``eaog graph check`` finds what the files say wrong; this adds what the robot and the
skills cannot do with them, which would otherwise surface after the stack started, as
hyper-arcs failing one by one and expansions that cannot help: an object the graph's
actions pick that no skill acts on (fixed furniture, a shape no skill grasps) or that is
wider than the gripper opens. Each problem names the scene's line of the object.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Set as AbstractSet
from pathlib import Path

from eaog.graphs.binding import bind_agents
from eaog.graphs.check import check_file
from eaog.graphs.instance import Instantiator
from eaog.graphs.robot import RobotModel
from eaog.graphs.scene import graph_of, instantiate, load_scene
from eaog.graphs.scene_check import check_scene, element_index, graph_actions
from eaog.graphs.spec import Diagnostic, SpecError, load
from eaog.graphs.task import scene_file_of
from eaog.protocol.messages import ActionKind, BoxShape, CylinderShape, ObjectState, RingShape
from eaog.services.pr2.grasp import OPEN_MARGIN, fits_gripper, grip_width
from eaog.services.pr2.model import max_gripper_gap
from eaog.services.tmp_interface.skills.objects import GRASP_BELOW_TOP_M

#: The actions that hold an object in a gripper.
_HELD = frozenset({ActionKind.PICK, ActionKind.PLACE, ActionKind.GIVE, ActionKind.TAKE})


def check_task(graph: Path, params: Mapping[str, int] | None = None,
               scene: Path | None = None) -> list[Diagnostic]:
    """Every problem of the task ``graph`` in ``scene`` (default: the one beside it) with
    ``params``: the graph file's, its scene's, and what the skills cannot do there.
    ValueError for parameters out of their range."""
    if not graph.is_file():
        return [Diagnostic(str(graph), 1, "no such graph file")]
    problems = check_file(graph)
    scene_file = scene_file_of(graph, scene)
    if scene is not None and not scene.is_file():
        problems.append(Diagnostic(str(scene), 1, "no such scene file"))
    elif not scene_file.exists():
        problems.append(Diagnostic(str(graph), 1, f"the task has no scene: "
                                   f"{scene_file.name} is not beside it"))
    if problems:
        return problems
    chosen = None if scene is None else graph  # beside it: named TASK.scene.toml
    problems = check_scene(scene_file, params, chosen, recoveries=False)
    return problems or unfit(scene_file, params, chosen) or check_scene(scene_file, params,
                                                                        chosen)


def unfit(scene_file: Path, params: Mapping[str, int] | None = None,
          graph_file: Path | None = None) -> list[Diagnostic]:
    """The objects the graph's actions hold that the skills cannot act on, by the scene's
    line; a scene that does not build is :func:`check_scene`'s to report (nothing here).
    ``graph_file``: the scene's graph (default: ``TASK.toml`` beside the scene)."""
    try:
        loaded = load_scene(scene_file)
        spec = load(graph_file or graph_of(loaded))
        values = Instantiator(spec).parameters(params)
        scene = instantiate(loaded, values)
        binding, _ = bind_agents(spec, loaded, scene)  # its problems: check_scene's
        actions = list(graph_actions(Instantiator(spec, binding.absent), values))
    except (SpecError, ValueError, OSError):
        return []
    if not scene.robots:
        return []
    model = scene.robots[0].model
    held = {a.params["object"] for a in actions if a.kind in _HELD and "object" in a.params}
    by_id = {o.object_id: o for o in scene.objects}
    problems = []
    for obj in scene.objects:
        if obj.object_id not in held:
            continue
        where = ("object", element_index(loaded, "object", obj.object_id))
        why = _why_unfit(model, obj, scene.fixtures) \
            or _too_heavy(model, loaded.spec.object[where[1]].mass) \
            or _out_of_reach(model, obj, obj.pose.position.z - obj.size.z / 2,
                             "where it stands")
        if why is not None:
            problems.append(loaded.diagnostic(where, f"{obj.object_id}: {why}"))
    placed = {(a.params["object"], a.params["at"]) for a in actions
              if a.kind is ActionKind.PLACE and {"object", "at"} <= a.params.keys()}
    for oid, at in sorted(placed):
        target = by_id.get(oid)
        if target is None or at not in scene.places or \
                _why_unfit(model, target, scene.fixtures) is not None:
            continue
        why = _out_of_reach(model, target, scene.places[at][2], f"at {at}")
        if why is not None:
            where = ("place", element_index(loaded, "place", at))
            problems.append(loaded.diagnostic(where, f"place {at}: {oid} {why}"))
    return problems


def _out_of_reach(model: RobotModel, obj: ObjectState, bottom: float, where: str
                  ) -> str | None:
    """Why ``obj`` standing on a surface at height ``bottom`` cannot be held from above
    there (its grasp height outside every arm's reach, ``reach_z``), or None."""
    low = min(arm.reach_z[0] for arm in model.arms)
    high = max(arm.reach_z[1] for arm in model.arms)
    grasp = bottom + obj.size.z - (obj.size.z / 2 if isinstance(obj.shape, RingShape)
                                   else min(GRASP_BELOW_TOP_M, obj.size.z / 2))
    if low <= grasp <= high:
        return None
    return (f"is grasped {grasp:.2f} m high {where}: out of reach (the hand reaches "
            f"{low:g}-{high:g} m pointing down)")


def _too_heavy(model: RobotModel, mass: float | None) -> str | None:
    """Why an object of ``mass`` (kg; None: not given) cannot be lifted, or None."""
    if mass is None or mass <= model.payload_kg:  # a mass not positive: the scene's check
        return None
    return (f"the graph's actions pick it up, but it weighs {mass:g} kg: more than an arm "
            f"lifts ({model.payload_kg:g} kg)")


def _why_unfit(model: RobotModel, obj: ObjectState, fixtures: AbstractSet[str]) -> str | None:
    """Why no skill can hold ``obj`` in a gripper, or None when one can."""
    if obj.category in fixtures:
        return (f"the graph's actions pick it up, but a {obj.category!r} is fixed furniture "
                f"(the scene's fixtures, {', '.join(sorted(fixtures))}, never move)")
    if not isinstance(obj.shape, BoxShape | CylinderShape | RingShape):
        return "the graph's actions pick it up, but no skill grasps its shape"
    widest = max_gripper_gap(model)
    if not fits_gripper(obj.shape, widest):
        width = grip_width(obj.shape)
        held = "its wall is" if isinstance(obj.shape, RingShape) else "it is"
        return (f"{held} {width * 100:.1f} cm across where the fingers close: wider than the "
                f"gripper opens ({widest * 100:.0f} cm, {OPEN_MARGIN * 100:.0f} cm of "
                "it to spare around the object)")
    return None
