"""Graph instances: a graph file's template filled with parameters and a stage binding.

Apart from :mod:`eaog.graphs.spec` (what a graph file may say, and where each element of it
stands) because this is what is done with a loaded file, many times over a mission: one
instance per stage, or one recovery graph per object seen off its place, every problem
reported by the line it comes from.
"""

from __future__ import annotations

import math
import string
from collections.abc import Callable, Iterator, Mapping, Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from eaog.graphs.model import ArcData, NodeData
from eaog.graphs.spec import (
    RECOVERY_BINDS,
    AgentSpec,
    Diagnostic,
    ForEach,
    HyperArcSpec,
    LoadedGraph,
    SpecError,
    Where,
    foreach_values,
)
from eaog.protocol.messages import (
    ACTION_SIGNATURES,
    DEVICE_SIGNATURE,
    Action,
    ActionKind,
    ActionSignature,
    AgentKind,
)


class _Strict(dict[str, str]):
    def __missing__(self, key: str) -> str:
        raise KeyError(key)


def placeholders(template: str) -> set[str]:
    return {f for _, f, _, _ in string.Formatter().parse(template) if f}


def _fill(template: str, env: Mapping[str, str]) -> str:
    return template.format_map(_Strict(env))


@dataclass(frozen=True)
class Instance:
    """One graph instantiated from a file: plain data for :class:`AndOrGraph`, and the
    index of the file element each node and hyper-arc came from."""

    nodes: tuple[NodeData, ...]
    root: str
    arcs: tuple[ArcData, ...]
    node_origin: Mapping[str, int]
    arc_origin: Mapping[str, int]

    @property
    def leaves(self) -> tuple[str, ...]:
        return tuple(n.name for n in self.nodes if n.leaf)


class Instantiator:
    """Fills a loaded template with parameters and a stage binding, reporting by line."""

    def __init__(self, loaded: LoadedGraph, absent: AbstractSet[str] = frozenset()) -> None:
        """``absent``: agents of the graph without a body in the scene (its binding leaves
        them out): the hyper-arcs and recoveries that need one are left out."""
        self.loaded = loaded
        self.spec = loaded.spec
        self.absent = frozenset(absent)
        self._cache: dict[tuple[Any, ...], Instance] = {}

    def parameters(self, overrides: Mapping[str, int] | None = None) -> dict[str, int]:
        """The file's defaults with ``overrides`` applied, each checked against its range."""
        values = {name: p.default for name, p in self.spec.parameters.items()}
        for name, value in (overrides or {}).items():
            if name not in values:
                known = ", ".join(sorted(values)) or "none"
                raise ValueError(f"unknown parameter {name!r} (this graph takes: {known})")
            values[name] = value
        for name, value in values.items():
            p = self.spec.parameters[name]
            if not p.min <= value <= p.max:
                raise ValueError(f"parameter {name}={value} is outside {p.min}..{p.max}")
        return values

    def _domain_of(self, spec: ForEach, env: Mapping[str, str], where: Where,
                   errors: list[Diagnostic]) -> Iterator[dict[str, str]]:
        """Every assignment of a ``foreach`` table (see :func:`foreach_values`)."""
        params = {name: int(env[name]) for name in self.spec.parameters}
        try:
            yield from foreach_values(spec, params)
        except ValueError as error:
            errors.append(self.loaded.diagnostic((*where, "foreach"), str(error)))

    def instantiate(self, params: Mapping[str, int],
                    binding: Mapping[str, str] | None = None) -> Instance:
        """Build the instance; raise :class:`SpecError` listing every problem by line.

        Instances are immutable and a staged task meets the same stage many times (Hanoi:
        6N distinct moves in 2^N - 1), so they are kept by their parameters and binding."""
        key = (tuple(sorted(params.items())), tuple(sorted((binding or {}).items())))
        cached = self._cache.get(key)
        if cached is None:
            cached = self._cache[key] = self._instantiate(params, binding)
        return cached

    def _instantiate(self, params: Mapping[str, int],
                     binding: Mapping[str, str] | None) -> Instance:
        errors: list[Diagnostic] = []
        base = {k: str(v) for k, v in params.items()} | dict(binding or {})
        diag = self.loaded.diagnostic

        fill = self._filler(errors)

        nodes: list[NodeData] = []
        node_origin: dict[str, int] = {}
        roots: list[str] = []
        for k, node in enumerate(self.spec.node):
            for extra in self._domain_of(node.foreach, base, ("node", k), errors):
                env = base | extra
                name = fill(node.id, env, ("node", k, "id"))
                doc = fill(node.doc, env, ("node", k, "doc"))
                if name is None or doc is None:
                    continue
                if name in node_origin:
                    first = self.loaded.locator.line(("node", node_origin[name]))
                    errors.append(diag(("node", k, "id"), f"duplicate node id {name!r} (first "
                                       f"at line {first})"))
                    continue
                if node.leaf and node.root:
                    errors.append(diag(("node", k), f"node {name!r} cannot be both leaf and "
                                       "root"))
                node_origin[name] = k
                nodes.append(NodeData(name, doc, node.leaf))
                if node.root:
                    roots.append(name)
        if len(roots) != 1:
            where: Where = ("node", node_origin[roots[1]]) if len(roots) > 1 else ("node",)
            errors.append(diag(where, f"a graph has exactly one root, found {len(roots)}"
                               + (f": {', '.join(roots)}" if roots else "")))

        arcs: list[ArcData] = []
        arc_origin: dict[str, int] = {}
        for k, arc in enumerate(self.spec.hyperarc):
            all_values = list(self._domain_of(arc.for_all, base, ("hyperarc", k), errors))
            for extra in self._domain_of(arc.foreach, base, ("hyperarc", k), errors):
                env = base | extra
                built = self._build_arc(k, arc, env, all_values, fill, errors, node_origin)
                if built is None or self._needs_absent(built.actions):
                    continue
                if built.name in arc_origin:
                    errors.append(diag(("hyperarc", k, "id"), f"duplicate hyper-arc id "
                                       f"{built.name!r}: put every foreach variable in the id"))
                    continue
                arc_origin[built.name] = k
                arcs.append(built)
        if errors:  # one line per problem, not one per foreach copy of it
            raise SpecError(list(dict.fromkeys(errors)))
        return Instance(tuple(nodes), roots[0], tuple(arcs), MappingProxyType(node_origin),
                        MappingProxyType(arc_origin))

    def _needs_absent(self, actions: Sequence[Action]) -> bool:
        return any(action.agent in self.absent for action in actions)

    def _filler(self, errors: list[Diagnostic], known: str = ""
                ) -> Callable[[str, Mapping[str, str], Where], str | None]:
        """Fills a template, or records why not at its line in ``errors`` (None then);
        ``known`` says, after an unknown placeholder, which ones there are."""
        def fill(template: str, env: Mapping[str, str], where: Where) -> str | None:
            try:
                return _fill(template, env)
            except KeyError as missing:
                errors.append(self.loaded.diagnostic(
                    where, f"unknown placeholder {{{missing.args[0]}}} in {template!r}{known}"))
            except (ValueError, IndexError) as bad:
                errors.append(self.loaded.diagnostic(where, f"bad placeholder in {template!r}: "
                                                     f"{bad}"))
            return None
        return fill

    def recovers(self, category: str) -> bool:
        """Whether some recovery hyper-arc of the file applies to objects of ``category``."""
        return any(category in r.category for r in self.spec.recovery)

    def recovery(self, params: Mapping[str, int], obj: str, category: str, place: str,
                 seen_at: str = "", area: str = "") -> Instance | None:
        """The recovery graph for ``obj`` (of ``category``) seen off ``place``, standing at
        ``seen_at`` (default: ``place``): leaf ``displaced/OBJ``, root ``recovered/OBJ``,
        and an OR of every recovery hyper-arc of that category (None: the file approves
        none). :class:`SpecError` by line."""
        seen_at = seen_at or place
        key = ("recovery", tuple(sorted(params.items())), obj, category, place, seen_at, area)
        cached = self._cache.get(key)
        if cached is not None:
            return cached
        errors: list[Diagnostic] = []
        base = {k: str(v) for k, v in params.items()} | {"object": obj, "place": place,
                                                          "seen_at": seen_at, "area": area}
        leaf, root = f"displaced/{obj}", f"recovered/{obj}"
        nodes = (NodeData(leaf, f"{obj} is seen off {place}, where the state holds it", True),
                 NodeData(root, f"{obj} stands at {place} again", False))

        fill = self._filler(errors, f" (a recovery knows {', '.join(RECOVERY_BINDS)}, the "
                                    "parameters and its foreach)")

        arcs: list[ArcData] = []
        arc_origin: dict[str, int] = {}
        for k, spec in enumerate(self.spec.recovery):
            if category not in spec.category:
                continue
            where: Where = ("recovery", k)
            for extra in self._domain_of(spec.foreach, base, where, errors):
                env = base | extra
                name, doc = fill(spec.id, env, (*where, "id")), fill(spec.doc, env, (*where, "doc"))
                actions = [a for raw in spec.actions
                           if (a := self._build_action(raw, env, fill, where, errors))]
                if name is None or doc is None or self._needs_absent(actions):
                    continue
                if name in arc_origin:
                    errors.append(self.loaded.diagnostic((*where, "id"), f"duplicate recovery "
                                                         f"id {name!r}: put every foreach "
                                                         "variable in the id"))
                    continue
                if not actions and not errors:
                    errors.append(self.loaded.diagnostic((*where, "actions"), "a recovery "
                                                         "needs at least one action"))
                if not math.isfinite(spec.cost) or spec.cost < 0:
                    errors.append(self.loaded.diagnostic((*where, "cost"), f"cost {spec.cost} "
                                                         "is not a finite number >= 0"))
                arc_origin[name] = k
                arcs.append(ArcData(name, root, (leaf,), tuple(actions), spec.cost, doc,
                                    (leaf,)))
        if errors:
            raise SpecError(list(dict.fromkeys(errors)))
        if not arcs:
            return None
        instance = Instance(nodes, root, tuple(arcs), MappingProxyType({}),
                            MappingProxyType(arc_origin))
        self._cache[key] = instance
        return instance

    def _build_arc(self, k: int, arc: HyperArcSpec, env: dict[str, str],
                   all_values: list[dict[str, str]], fill: Any, errors: list[Diagnostic],
                   node_origin: dict[str, int]) -> ArcData | None:
        diag = self.loaded.diagnostic
        where: Where = ("hyperarc", k)
        name = fill(arc.id, env, (*where, "id"))
        parent = fill(arc.parent, env, (*where, "parent"))
        doc = fill(arc.doc, env, (*where, "doc"))
        children: list[str] = []
        for template in arc.children:
            expand = all_values if placeholders(template) & arc.for_all.keys() else [{}]
            for extra in expand:
                child = fill(template, env | extra, (*where, "children"))
                if child is not None and child not in children:
                    children.append(child)
        for node in ([parent] if parent else []) + children:
            if node not in node_origin:
                field = "parent" if node == parent else "children"
                errors.append(diag((*where, field), f"unknown node {node!r}"))
        actions: list[Action] = []
        for raw in arc.actions:
            action = self._build_action(raw, env, fill, where, errors)
            if action is not None:
                actions.append(action)
        if not children:
            errors.append(diag((*where, "children"), "a hyper-arc needs at least one child"))
        if not math.isfinite(arc.cost) or arc.cost < 0:
            errors.append(diag((*where, "cost"), f"cost {arc.cost} is not a finite number "
                                                 ">= 0"))
        consumes: list[str] = []
        for template in arc.consumes:
            node = fill(template, env, (*where, "consumes"))
            if node is not None and node not in children:
                errors.append(diag((*where, "consumes"), f"consumes {node!r}, which is not "
                                   "one of its children"))
            elif node is not None:
                consumes.append(node)
        if name is None or parent is None or doc is None:
            return None
        return ArcData(name, parent, tuple(children), tuple(actions), arc.cost, doc,
                       tuple(consumes))

    def _signature(self, kind: str, agent: str, spec: AgentSpec, where: Where,
                   errors: list[Diagnostic]) -> ActionSignature | None:
        """What ``agent`` doing ``kind`` takes: a skill of its kind, or the verb its device
        declares (``does``); None, with the error, for anything else."""
        diag = self.loaded.diagnostic
        skills = ", ".join(k.value for k in ActionKind)
        if kind in ACTION_SIGNATURES:
            signature = ACTION_SIGNATURES[ActionKind(kind)]
            if spec.kind not in signature.agent_kinds:
                errors.append(diag((*where, "actions"), f"agent {agent!r} is a {spec.kind} "
                                   f"and cannot {kind}"))
            return signature
        if spec.kind is AgentKind.DEVICE and kind == spec.does:
            return DEVICE_SIGNATURE
        if spec.kind is AgentKind.DEVICE:
            does = f"does {spec.does!r}" if spec.does else "declares no verb (`does`)"
            errors.append(diag((*where, "actions"), f"unknown action {kind!r}: device "
                               f"{agent!r} {does}"))
        else:
            errors.append(diag((*where, "actions"), f"unknown action {kind!r} (the TMP "
                               f"Interface grounds the skills {skills}, and each device the "
                               "verb it declares)"))
        return None

    def _build_action(self, raw: dict[str, str], env: dict[str, str], fill: Any, where: Where,
                      errors: list[Diagnostic]) -> Action | None:
        diag = self.loaded.diagnostic
        fields = dict(raw)
        kind_name, agent_t = fields.pop("do", None), fields.pop("agent", None)
        if kind_name is None or agent_t is None:
            errors.append(diag((*where, "actions"), f"action {raw} needs `do` and `agent`"))
            return None
        agent = fill(agent_t, env, (*where, "actions"))
        if agent is None:
            return None
        agent_spec = self.spec.agents.get(agent)
        if agent_spec is None:
            errors.append(diag((*where, "actions"), f"unknown agent {agent!r} (declared: "
                               f"{', '.join(sorted(self.spec.agents))})"))
            return None
        signature = self._signature(kind_name, agent, agent_spec, where, errors)
        if signature is None:
            return None
        if set(fields) != set(signature.params):
            errors.append(diag((*where, "actions"), f"{kind_name} takes "
                               f"{', '.join(signature.params)}; got {', '.join(sorted(fields))}"))
            return None
        params = {key: fill(value, env, (*where, "actions")) for key, value in fields.items()}
        if any(v is None for v in params.values()):
            return None
        return Action(kind=kind_name, agent=agent,
                      params={k: str(v) for k, v in params.items()})
