"""``eaog graph check``: everything an expert's approval relies on, reported by line.

A file passes when it parses, matches the schema, names only known agents and actions that
the TMP Interface grounds, and, instantiated with its default parameters (and the domain's
example stages), forms an acyclic AND/OR graph whose root is reachable from its leaves and
in which every node lies on some path to the root.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Sequence
from pathlib import Path

from eaog.graphs.domains import DOMAINS
from eaog.graphs.instance import Instance, Instantiator, placeholders
from eaog.graphs.model import AndOrGraph, GraphError
from eaog.graphs.spec import AgentSpec, Diagnostic, LoadedGraph, SpecError, load
from eaog.protocol.messages import Action, ActionKind, AgentKind


def check_file(path: str | Path) -> list[Diagnostic]:
    """All problems found in one graph file, scene file (``*.scene.toml``) or robot file (a
    ``[robot]`` table, no ``[task]``); an empty list means it is valid."""
    if str(path).endswith(".scene.toml"):
        from eaog.graphs.scene_check import check_scene

        return check_scene(path)
    if is_robot_file(path):
        from eaog.graphs.robot import check_robot_file

        return check_robot_file(path)
    try:
        loaded = load(path)
    except SpecError as error:
        return error.diagnostics
    problems = _check_header(loaded)
    if loaded.spec.task.name != Path(path).stem:
        problems.append(loaded.diagnostic(("task", "name"), f"the task is "
                                          f"{loaded.spec.task.name!r} but its file is "
                                          f"{Path(path).name}: a task's graph is TASK.toml "
                                          "(the name its missions, recordings and scene go "
                                          "by)"))
    if problems:
        return problems
    instantiator = Instantiator(loaded)
    params = instantiator.parameters()
    return (structure_problems(instantiator, params)
            or _check_recoveries(loaded, instantiator, params))


def structure_problems(instantiator: Instantiator, params: dict[str, int]) -> list[Diagnostic]:
    """The graph's instances with ``params`` (each example stage of a staged domain's) as
    AND/OR graphs: what keeps one from being one, or its root from being reached."""
    loaded = instantiator.loaded
    bindings: list[dict[str, str]] = [{}]
    domain_name = loaded.spec.task.domain
    if domain_name is not None:
        bindings = [dict(s.binding) for s in DOMAINS[domain_name].example_stages(params)]
    for binding in bindings:
        try:
            instance = instantiator.instantiate(params, binding)
        except SpecError as error:
            return error.diagnostics
        problems = _check_structure(loaded, instance)
        if problems:
            return problems
    return []


def is_robot_file(path: str | Path) -> bool:
    """Whether ``path`` holds a robot file (``eaog robot check`` checks it)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError):
        return False  # the graph's load reports why
    return "robot" in data and "task" not in data


def _check_recoveries(loaded: LoadedGraph, instantiator: Instantiator,
                      params: dict[str, int]) -> list[Diagnostic]:
    """Each ``[[recovery]]`` instantiates for each of its categories (placeholders, agents,
    actions as for hyper-arcs), names a category, and acts on ``{object}``."""
    problems: list[Diagnostic] = []
    for k, spec in enumerate(loaded.spec.recovery):
        if not spec.category:
            problems.append(loaded.diagnostic(("recovery", k, "category"), f"recovery "
                                              f"{spec.id!r} names no category of object"))
        if not spec.doc.strip():
            problems.append(loaded.diagnostic(("recovery", k, "doc"), f"{spec.id}: the doc is "
                                              "empty (say what this is, for the reviewer)"))
        if not any("{object}" in value for action in spec.actions for value in action.values()):
            problems.append(loaded.diagnostic(("recovery", k, "actions"), f"recovery "
                                              f"{spec.id!r}: no action names {{object}}, the "
                                              "object seen off its place"))
    for category in sorted({c for spec in loaded.spec.recovery for c in spec.category}):
        try:
            instantiator.recovery(params, f"{category}1", category, "place", "place", "area")
        except SpecError as error:
            problems.extend(error.diagnostics)
    return list(dict.fromkeys(problems))


def _check_header(loaded: LoadedGraph) -> list[Diagnostic]:
    spec, diag = loaded.spec, loaded.diagnostic
    problems: list[Diagnostic] = []
    domain = spec.task.domain
    if domain is not None and domain not in DOMAINS:
        problems.append(diag(("task", "domain"), f"unknown domain {domain!r} (known: "
                             f"{', '.join(sorted(DOMAINS))})"))
    if domain is not None and spec.stage is None:
        problems.append(diag(("task", "domain"), "a task with a domain needs a [stage] table"))
    if domain is None and spec.stage is not None:
        problems.append(diag(("stage",), "a [stage] table needs `domain` in [task]"))
    for name, p in spec.parameters.items():
        if not p.min <= p.default <= p.max:
            problems.append(diag(("parameters", name, "default"), f"default {p.default} of "
                                 f"parameter {name!r} is outside {p.min}..{p.max}"))
    documented: list[tuple[str, int, str, str]] = [
        *(("node", i, n.id, n.doc) for i, n in enumerate(spec.node)),
        *(("hyperarc", i, a.id, a.doc) for i, a in enumerate(spec.hyperarc))]
    for kind, i, element_id, doc in documented:
        if not doc.strip():
            problems.append(diag((kind, i, "doc"), f"{element_id}: the doc is empty (say "
                                 "what this is, for the reviewer)"))
    for name, agent in spec.agents.items():
        if not agent.doc.strip():
            problems.append(diag(("agents", name, "doc"), f"agent {name!r}: the doc is empty"))
        problems += _device_problems(loaded, name, agent)
    if spec.stage is not None:
        unknown = placeholders(spec.stage.doc) - set(spec.stage.bind) - set(spec.parameters)
        if unknown:
            problems.append(diag(("stage", "doc"), f"unknown placeholder(s) "
                                 f"{', '.join(sorted(unknown))} in the stage doc"))
    return problems


def _device_problems(loaded: LoadedGraph, name: str, agent: AgentSpec) -> list[Diagnostic]:
    """A device declares its verb (``does``, not a skill's name) and what a cycle makes
    true (``effect``); no other agent has either."""
    diag = loaded.diagnostic
    if agent.kind is not AgentKind.DEVICE:
        return [diag(("agents", name, field), f"only a device has {what}; {name!r} is a "
                     f"{agent.kind.value}")
                for field, what, value in (("does", "a verb", agent.does),
                                           ("effect", "an effect", agent.effect))
                if value is not None]
    problems = []
    if not agent.does:
        problems.append(diag(("agents", name), f"device {name!r} needs `does`: the verb of its "
                             "cycle, as its actions name it (e.g. \"sterilise\")"))
    elif agent.does in {k.value for k in ActionKind} or not _VERB.match(agent.does):
        problems.append(diag(("agents", name, "does"), f"device {name!r}: {agent.does!r} is "
                             "not a device's verb (one lower-case word, not a skill of arms "
                             f"and bases: {', '.join(k.value for k in ActionKind)})"))
    if not agent.effect:
        problems.append(diag(("agents", name), f"device {name!r} needs an `effect`: the "
                             "predicate its cycle makes true (e.g. \"sterilised\")"))
    return problems


#: A device's verb: a lower-case word (it names the device's action in labels and keys).
_VERB = re.compile(r"^[a-z][a-z0-9_]*$")


def _check_structure(loaded: LoadedGraph, instance: Instance) -> list[Diagnostic]:
    diag = loaded.diagnostic
    problems: list[Diagnostic] = []

    def at_node(name: str, field: str | None = None) -> tuple[str | int, ...]:
        where: tuple[str | int, ...] = ("node", instance.node_origin[name])
        return (*where, field) if field else where

    def at_arc(name: str, field: str | None = None) -> tuple[str | int, ...]:
        where: tuple[str | int, ...] = ("hyperarc", instance.arc_origin[name])
        return (*where, field) if field else where

    achieved: dict[str, list[str]] = {n.name: [] for n in instance.nodes}
    for arc in instance.arcs:
        achieved[arc.parent].append(arc.name)
        if arc.parent in arc.children:
            problems.append(diag(at_arc(arc.name, "children"), f"hyper-arc {arc.name!r} "
                                 f"needs its own parent {arc.parent!r}"))
        two = _two_at_once(arc.actions)
        if two is not None:
            problems.append(diag(at_arc(arc.name, "actions"), f"hyper-arc {arc.name!r}: "
                                 f"{two}"))
    for node in instance.nodes:
        if node.leaf and achieved[node.name]:
            problems.append(diag(at_arc(achieved[node.name][0], "parent"), f"leaf "
                                 f"{node.name!r} is the parent of a hyper-arc; leaves are "
                                 "initial conditions"))
        if not node.leaf and not achieved[node.name]:
            problems.append(diag(at_node(node.name), f"node {node.name!r} is not a leaf and "
                                 "no hyper-arc achieves it: it, and the root through it, "
                                 "cannot be reached from the leaves"))
    if not instance.leaves:
        problems.append(diag(("node",), "the graph has no leaves: nothing states the "
                             "initial conditions"))
    if problems:
        return problems
    cycle = _find_cycle(instance)
    if cycle:
        first = cycle[0]
        return [diag(at_arc(first), "cycle: " + " -> ".join(cycle) + " (an AND/OR graph "
                     "must be acyclic)")]
    try:
        graph = AndOrGraph(instance.nodes, instance.root, instance.arcs, instance.leaves)
    except GraphError as error:
        return [diag(("node",), str(error))]
    needed = _ancestors_of_root(instance)
    for node in instance.nodes:
        if node.name not in needed:
            problems.append(diag(at_node(node.name), f"node {node.name!r} is dangling: it "
                                 f"is on no path to the root {instance.root!r}"))
    for searched in graph.nodes:
        if math.isinf(searched.cost) and searched.name != instance.root \
                and searched.name in needed:
            problems.append(diag(at_node(searched.name), f"node {searched.name!r} can never be "
                                 "reached from the leaves"))
    if not graph.solvable:
        problems.append(diag(at_node(instance.root), f"root {instance.root!r} cannot be "
                             "reached from the leaves"))
    return problems


def _two_at_once(actions: Sequence[Action]) -> str | None:
    """Why ``actions`` ask one hand for two things at once (a second pick before the
    first is set down, a place of what another hand took), or None. What a hand holds
    when the hyper-arc starts is not known here: only what the hyper-arc itself took."""
    held: dict[str, str] = {}  # agent -> what it took in this hyper-arc
    for n, action in enumerate(actions, 1):
        obj = action.params.get("object")
        if action.kind in (ActionKind.PICK, ActionKind.TAKE):
            if action.agent in held:
                return (f"action {n} has {action.agent} {action.kind} {obj} while it "
                        f"holds {held[action.agent]} (taken earlier in the hyper-arc): a "
                        "hand holds one thing at a time")
            holder = next((a for a, o in held.items() if o == obj), None)
            if holder is not None and action.kind is ActionKind.PICK:
                return (f"action {n} has {action.agent} pick {obj}, which {holder} holds "
                        "(taken earlier in the hyper-arc)")
            held[action.agent] = str(obj)
        elif action.kind in (ActionKind.PLACE, ActionKind.GIVE):
            taken = held.pop(action.agent, None)
            if taken is not None and taken != obj:
                return (f"action {n} has {action.agent} {action.kind} {obj}, but it "
                        f"holds {taken} (taken earlier in the hyper-arc)")
    return None


def _find_cycle(instance: Instance) -> list[str]:
    """Hyper-arc names along one cycle (child -> parent direction), or []."""
    out: dict[str, list[tuple[str, str]]] = {n.name: [] for n in instance.nodes}
    for arc in instance.arcs:
        for child in arc.children:
            out[child].append((arc.name, arc.parent))
    colour: dict[str, int] = dict.fromkeys(out, 0)
    for start in out:
        if colour[start]:
            continue
        stack: list[tuple[str, int]] = [(start, 0)]
        trail: list[str] = []
        colour[start] = 1
        while stack:
            node, i = stack[-1]
            if i < len(out[node]):
                stack[-1] = (node, i + 1)
                via, nxt = out[node][i]
                if colour[nxt] == 1:
                    entry = [n for n, _ in stack].index(nxt)
                    return [*trail[entry:], via]
                if colour[nxt] == 0:
                    colour[nxt] = 1
                    trail.append(via)
                    stack.append((nxt, 0))
            else:
                colour[node] = 2
                stack.pop()
                if trail and stack:
                    trail.pop()
    return []


def _ancestors_of_root(instance: Instance) -> set[str]:
    """The root and every node some hyper-arc below it needs, transitively."""
    below: dict[str, list[str]] = {n.name: [] for n in instance.nodes}
    for arc in instance.arcs:
        below[arc.parent].extend(arc.children)
    seen = {instance.root}
    stack = [instance.root]
    while stack:
        for child in below[stack.pop()]:
            if child not in seen:
                seen.add(child)
                stack.append(child)
    return seen
