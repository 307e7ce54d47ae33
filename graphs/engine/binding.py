"""Which robot's agent each of a graph's arm and base agents is: the scene's binding.

A graph names its agents by role (``right_arm``, ``base``); a scene places robots, and each
robot's agents play those roles. By default a graph agent is the robot's agent of the same
name. A robot's ``agents = { right_arm = "arm" }`` says it instead, and then says it all: a
graph agent it leaves out has no body in this scene, and the hyper-arcs that need it are
left out of the task (a one-armed TIAGo runs the Habitat lab's ``right_arm`` alternatives,
never its ``left_arm`` ones). The planner still acts only within the approved graph: fewer
alternatives, never others.

Inside the TMP Interface the robot is seen through its binding (:func:`bound_model`: its
arms named by the graph's agents); the robot's driver and its motion planners keep the
robot's own names, and the TMP Interface's clients translate at the boundary.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

from eaog.graphs.robot import BASE_AGENT, RobotModel
from eaog.graphs.scene_model import LoadedScene, Scene, SceneRobot
from eaog.graphs.spec import AgentSpec, Diagnostic, LoadedGraph
from eaog.protocol.messages import AgentKind

_MOVERS = (AgentKind.ARM, AgentKind.BASE)


@dataclass(frozen=True)
class Binding:
    """The graph's arm and base agents and their bodies."""

    #: Graph agent -> (robot id, the robot's agent), for each agent with a body.
    bodies: Mapping[str, tuple[str, str]] = dataclasses.field(default_factory=dict)
    #: The graph's arm and base agents the scene gives no body: their hyper-arcs are left out.
    absent: frozenset[str] = frozenset()

    def robot_agent(self, agent: str) -> str:
        """The robot's name of graph agent ``agent`` (a device, or an unbound name: as is)."""
        body = self.bodies.get(agent)
        return agent if body is None else body[1]


def _offers(model: RobotModel, kind: AgentKind, name: str) -> bool:
    if kind is AgentKind.ARM:
        return name in model.arm_agents
    return name == BASE_AGENT and BASE_AGENT in model.agents


def _listed(robot: SceneRobot) -> str:
    return f"the {robot.model.name}'s agents: {', '.join(robot.model.agents)}"


def bind_agents(graph: LoadedGraph, scene_file: LoadedScene, scene: Scene
                ) -> tuple[Binding, list[Diagnostic]]:
    """The binding of ``graph``'s arm and base agents to ``scene``'s robots, and every
    problem with it at its line (the scene's binding, or the graph's agent no robot has)."""
    movers = {n: a for n, a in graph.spec.agents.items() if a.kind in _MOVERS}
    bodies: dict[str, tuple[str, str]] = {}
    problems: list[Diagnostic] = []
    for robot in scene.robots:
        if robot.agents is None:
            for name, spec in movers.items():
                if _offers(robot.model, spec.kind, name) and name not in bodies:
                    bodies[name] = (robot.id, name)
        else:
            problems += _explicit(scene_file, robot, movers, bodies)
    explicit = any(robot.agents is not None for robot in scene.robots)
    absent = frozenset(movers) - bodies.keys()
    if not explicit:
        first = scene.robots[0] if scene.robots else None
        for name in sorted(absent, key=list(movers).index):
            kind = movers[name].kind.value
            has = "" if first is None else (
                f"the scene's robot {first.id!r} (model {first.model.name}) has no {kind} "
                f"{name}; its agents: {', '.join(first.model.agents)}; or bind the graph's "
                f"agents in the scene: [[robot]] agents = {{ {name} = \"AGENT\" }}")
            problems.append(graph.diagnostic(("agents", name), f"agent {name!r} ({kind}): "
                                             f"{has or 'no robot in the scene'}"))
    elif movers and not bodies:
        problems.append(scene_file.diagnostic(("robot",), "the scene's binding gives none of "
                                              f"the graph's agents ({', '.join(movers)}) a "
                                              "body"))
    return Binding(bodies, absent), problems


def _explicit(scene_file: LoadedScene, robot: SceneRobot, movers: Mapping[str, AgentSpec],
              bodies: dict[str, tuple[str, str]]) -> list[Diagnostic]:
    """Record ``robot``'s own binding in ``bodies``; its problems at its ``agents`` line."""
    where = ("robot", robot.index, "agents")
    problems = []
    taken: dict[str, str] = {}
    for name, own in (robot.agents or {}).items():
        spec = movers.get(name)
        if spec is None:
            why = f"{name!r} is no arm or base agent of the graph (its: {', '.join(movers)})"
        elif not _offers(robot.model, spec.kind, own):
            why = f"{name} = {own!r}: no {spec.kind.value} {own!r} ({_listed(robot)})"
        elif own in taken:
            why = f"{name} = {own!r}: {own} is {taken[own]} already"
        elif name in bodies:
            why = f"{name}: another robot is {name} already"
        else:
            bodies[name] = (robot.id, own)
            taken[own] = name
            continue
        problems.append(scene_file.diagnostic(where, f"robot {robot.id!r}: {why}"))
    for arm in robot.model.arm_agents:  # an arm that plays no role keeps its own name
        if arm not in taken and arm in taken.values():
            problems.append(scene_file.diagnostic(where, f"robot {robot.id!r}: its {arm}, which "
                                                  f"plays no agent, has the name of the graph "
                                                  f"agent another arm plays: bind it too"))
    return problems


def bound_model(model: RobotModel, binding: Binding, robot_id: str) -> RobotModel:
    """``model`` as the graph sees it: each arm that plays a graph agent named by it. An arm
    that plays none keeps its own name, and stays where it is; where another robot's arm
    plays the graph agent of that name, it is ``ROBOT:ARM`` instead (no graph agent has a
    ``:``), so that what that agent holds is never taken for what this arm holds."""
    names = {own: agent for agent, (rid, own) in binding.bodies.items() if rid == robot_id}
    for arm in model.arm_agents:
        if arm not in names and arm in binding.bodies:
            names[arm] = f"{robot_id}:{arm}"
    if all(own == agent for own, agent in names.items()):
        return model
    arms = tuple(dataclasses.replace(arm, agent=names.get(arm.agent, arm.agent))
                 for arm in model.arms)
    return dataclasses.replace(model, arms=arms)


def leftover_problems(graph: LoadedGraph, params: dict[str, int],
                      binding: Binding) -> list[Diagnostic]:
    """What keeps the graph without the hyper-arcs of its absent agents from being a task
    (its root no longer reached): each problem said to come from the binding."""
    if not binding.absent:
        return []
    from eaog.graphs.check import structure_problems
    from eaog.graphs.instance import Instantiator

    left_out = ", ".join(sorted(binding.absent))
    return [dataclasses.replace(d, message=f"without {left_out} (the scene's binding gives "
                                f"it no body): {d.message}")
            for d in structure_problems(Instantiator(graph, binding.absent), params)]
