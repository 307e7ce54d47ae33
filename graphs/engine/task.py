"""A task as the services run it: its graph file, its parameters, its agents and its scene.

Every service that needs the task's world (the robot's ground truth, the knowledge base's
start state, the TMP Interface's skills, the stack's per-agent processes) reads it through
:func:`load_task`, so a task is added by writing ``graphs/TASK.toml`` and
``graphs/TASK.scene.toml``, never Python. On the command line a task is ``--task NAME`` and
``--params k=v,k=v`` (the graph's ``[parameters]``, each checked against its range), with
``--scene FILE`` for a scene other than the one beside the graph.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import msgspec

from eaog.graphs.binding import Binding, bind_agents, bound_model, leftover_problems
from eaog.graphs.instance import Instantiator
from eaog.graphs.robot import RobotModel
from eaog.graphs.scene import Scene, SceneRobot, instantiate, load_scene, robots_apart
from eaog.graphs.spec import AgentSpec, SpecError, load, resolve_graph
from eaog.protocol.messages import AgentKind


@dataclass(frozen=True)
class Task:
    name: str
    graph: Path
    #: The graph's parameters: its defaults with the given ones applied, checked.
    params: Mapping[str, int]
    agents: Mapping[str, AgentSpec]
    scene: Scene
    #: The scene file the world was built from (beside the graph, or the one chosen).
    scene_file: Path
    #: The staged domain the graph's stages come from (``[task] domain``; None: none).
    domain: str | None = None
    #: Which robot's agent each arm and base agent of the graph is, and which have none
    #: (their hyper-arcs left out).
    binding: Binding = field(default_factory=Binding)

    @property
    def robot(self) -> SceneRobot:
        """The scene's first robot: its id, its model and where its base stands (of several,
        the one that verifies the goal and whose camera a run's report shows)."""
        return self.scene.robots[0]

    def robot_named(self, robot_id: str | None) -> SceneRobot:
        """The scene's robot of this id (None: the task's robot); ValueError naming the
        scene's robots for an id it does not place."""
        if robot_id is None:
            return self.robot
        for robot in self.scene.robots:
            if robot.id == robot_id:
                return robot
        raise ValueError(f"robot {robot_id!r}: the scene {self.scene_file} places no such "
                         f"robot (its robots: {', '.join(r.id for r in self.scene.robots)})")

    def robot_of(self, agent: str) -> SceneRobot:
        """The robot whose agent ``agent`` (an arm or base agent of the graph) is."""
        body = self.binding.bodies.get(agent)
        return self.robot if body is None else self.robot_named(body[0])

    def robot_agent(self, agent: str) -> str:
        """The robot's own name of the graph's agent ``agent`` (its keys', its planner's)."""
        return self.binding.robot_agent(agent)

    @property
    def model(self) -> RobotModel:
        """The first robot as the graph sees it (``model_of``)."""
        return self.model_of(self.robot.id)

    def model_of(self, robot_id: str) -> RobotModel:
        """Robot ``robot_id`` as the graph sees it: its arms named by the graph's agents they
        are (``robot.model`` is the robot file's, as its driver and planners see it)."""
        return bound_model(self.robot_named(robot_id).model, self.binding, robot_id)

    def robots_acting(self) -> list[SceneRobot]:
        """The scene's robots some arm or base agent of the graph is bound to, in the
        scene's order."""
        bound = {rid for rid, _ in self.binding.bodies.values()}
        return [r for r in self.scene.robots if r.id in bound]

    def agents_of(self, *kinds: AgentKind) -> list[str]:
        """The agents of these kinds that act in this scene, in the graph's order (an arm or
        base agent the scene's binding gives no body is none of them)."""
        return [name for name, spec in self.agents.items()
                if spec.kind in kinds and name not in self.binding.absent]


def parse_params(text: str) -> dict[str, int]:
    """``"samples=2,glassware=1"`` as a dict; raises ValueError saying what is wrong."""
    out: dict[str, int] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"parameter {item!r}: write NAME=VALUE")
        try:
            out[name.strip()] = int(value)
        except ValueError:
            raise ValueError(f"parameter {item!r}: {value!r} is not a whole number") from None
    return out


def format_params(params: Mapping[str, int]) -> str:
    return ",".join(f"{k}={v}" for k, v in params.items())


def scene_file_of(graph: Path, scene: str | Path | None = None) -> Path:
    """The scene of the task ``graph``: ``scene`` when given, else ``TASK.scene.toml``
    beside the graph file."""
    if scene is not None:
        return Path(scene)
    return graph.with_name(graph.stem + ".scene.toml")


def load_task(name: str, params: Mapping[str, int] | None = None,
              scene: str | Path | None = None) -> Task:
    """The task ``name`` (a shipped graph, or a graph file's path) with ``params`` in
    ``scene`` (default: the one beside the graph); raises FileNotFoundError for an unknown
    task or a missing scene and ValueError (naming the file) for parameters out of range,
    a graph or scene that does not load, or a scene of another task."""
    path = resolve_graph(name)
    try:
        loaded = load(path)
    except SpecError as error:
        raise ValueError(str(error)) from None
    try:
        values = Instantiator(loaded).parameters(params)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    scene_file = scene_file_of(path, scene)
    if not scene_file.is_file():
        raise FileNotFoundError(f"task {name!r} has no scene: {scene_file} does not exist")
    try:
        spec = load_scene(scene_file)
        built = instantiate(spec, values)
    except SpecError as error:
        raise ValueError(str(error)) from None
    if spec.spec.scene.task != loaded.spec.task.name:
        raise ValueError(f"{scene_file}: a scene of task {spec.spec.scene.task!r}, not of "
                         f"{loaded.spec.task.name!r} ({path})")
    problems = robots_apart(spec, built)
    binding, bound = bind_agents(loaded, spec, built)
    problems = problems or bound or leftover_problems(loaded, values, binding)
    if problems:
        raise ValueError("\n".join(str(d) for d in problems))
    return Task(name=loaded.spec.task.name, graph=path, params=values,
                agents=dict(loaded.spec.agents), scene=built, scene_file=scene_file,
                domain=loaded.spec.task.domain, binding=binding)


@lru_cache(maxsize=32)
def _cached(name: str, params: tuple[tuple[str, int], ...], scene: str | None) -> Task:
    return load_task(name, dict(params), scene)


class TaskChoice(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Which task a service serves (a base of the services' configs): refused at once, with
    the reason, when the task or its parameters are not right."""

    task: str = "hanoi"
    params: dict[str, int] = {}
    #: The scene file; None: the one beside the graph.
    scene: str | None = None

    def __post_init__(self) -> None:
        self.load()

    def load(self) -> Task:
        try:
            return _cached(self.task, tuple(sorted(self.params.items())), self.scene)
        except FileNotFoundError as error:
            raise ValueError(str(error)) from None


def add_task_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="hanoi",
                        help="the task: a graph of graphs/ by name, or a graph file (its "
                             "scene, TASK.scene.toml, beside it)")
    parser.add_argument("--params", default="", metavar="NAME=VALUE,...",
                        help="the graph's parameters (its defaults for any not given)")
    parser.add_argument("--scene", default="", metavar="FILE",
                        help="the task's scene file (default, or empty: TASK.scene.toml "
                             "beside the graph)")


def task_choice(args: argparse.Namespace) -> dict[str, Any]:
    """The task, parameters and scene of parsed ``--task``/``--params``/``--scene``, as a
    :class:`TaskChoice`'s fields (ValueError if bad)."""
    return {"task": args.task, "params": parse_params(args.params),
            "scene": args.scene or None}
