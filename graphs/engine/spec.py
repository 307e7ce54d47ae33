"""Graph files: their schema, where each element stands in the file, and instantiation.

A graph file (TOML) is a *template*: node and hyper-arc ids and texts may hold placeholders
``{name}`` filled from the file's parameters, from the stage binding of a staged task (one
graph per stage, e.g. one per Hanoi move), and from ``foreach`` variables. ``foreach`` makes
one copy of a node or hyper-arc per value (copies of a hyper-arc into one parent are OR
alternatives); ``for_all`` expands the children that use a variable over all of its values
(an AND over them). Every error carries the line it comes from.
"""

from __future__ import annotations

import itertools
import math
import re
import string
import tomllib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Generic, TypeVar

import msgspec

from eaog.graphs.model import ArcData, NodeData
from eaog.protocol.messages import ACTION_SIGNATURES, Action, ActionKind, AgentKind, Budgets

#: Where the shipped graph files live: the ``graphs/`` folder around this package.
GRAPHS_DIR = Path(__file__).resolve().parent.parent


def shipped_tasks() -> list[str]:
    """The tasks of the graph folder, by name (``hanoi``, ``habitat``...)."""
    return sorted(p.stem for p in GRAPHS_DIR.glob("*.toml") if not p.name.endswith(".scene.toml"))


def served_tasks() -> dict[str, Path]:
    """The shipped tasks' graph files, by task name."""
    return {name: GRAPHS_DIR / f"{name}.toml" for name in shipped_tasks()}


def resolve_graph(name_or_path: str) -> Path:
    """A shipped graph by task name (``hanoi``), or a path to any graph file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    shipped = GRAPHS_DIR / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped
    known = ", ".join(shipped_tasks())
    raise FileNotFoundError(f"no graph named {name_or_path!r} (shipped: {known}; or give a "
                            "path to a .toml file)")


# --- schema (config files forbid unknown fields; wire types never do) -----------------------


class _Spec(msgspec.Struct, forbid_unknown_fields=True):
    pass


class TaskHeader(_Spec):
    name: str
    title: str
    description: str
    goal: str
    domain: str | None = None
    #: The mission's limits (``[task.budgets]``); the command line overrides each.
    budgets: Budgets | None = None


class ParameterSpec(_Spec):
    default: int
    doc: str
    min: int = 0
    max: int = 1_000


class StageSpec(_Spec):
    bind: list[str]
    doc: str


class AgentSpec(_Spec):
    kind: AgentKind
    doc: str
    #: A device's: the predicate a cycle makes true of each object it ran on
    #: (``sterilised``); its process enters it into the KB when the cycle ends.
    effect: str | None = None


ForEach = dict[str, str | list[str]]


class NodeSpec(_Spec):
    id: str
    doc: str
    leaf: bool = False
    root: bool = False
    foreach: ForEach = {}


class HyperArcSpec(_Spec):
    id: str
    parent: str
    children: list[str]
    actions: list[dict[str, str]]
    doc: str
    cost: float = 1.0
    consumes: list[str] = []
    foreach: ForEach = {}
    for_all: ForEach = {}


class RecoverySpec(_Spec):
    """A hyper-arc the expert approves for when perception sees an object of ``category``
    off the place the symbolic state holds it at (a disk off its rod's axis, a container
    pushed off its home). ``{object}`` and ``{place}`` are that object and that place, and
    ``{seen_at}`` the place it stands at now (``{place}`` when at no other), ``{area}``
    the scene's area from which ``{place}`` is worked (where a base drives); the recovery
    graph made of these hyper-arcs starts from ``displaced/{object}`` and reaches
    ``recovered/{object}``, then the task's own hyper-arcs go on. An object no recovery
    applies to ends the mission safely."""

    id: str
    category: list[str]
    actions: list[dict[str, str]]
    doc: str
    cost: float = 1.0
    foreach: ForEach = {}


#: What a recovery hyper-arc's placeholders are bound to beside parameters and foreach.
RECOVERY_BINDS = ("object", "place", "seen_at", "area")


class GraphFile(_Spec):
    task: TaskHeader
    agents: dict[str, AgentSpec]
    node: list[NodeSpec]
    hyperarc: list[HyperArcSpec]
    parameters: dict[str, ParameterSpec] = {}
    stage: StageSpec | None = None
    recovery: list[RecoverySpec] = []


# --- diagnostics ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Diagnostic:
    path: str
    line: int
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}"


class SpecError(Exception):
    """One or more problems in a graph file, each with its line."""

    def __init__(self, diagnostics: list[Diagnostic]) -> None:
        super().__init__("\n".join(str(d) for d in diagnostics))
        self.diagnostics = diagnostics


Where = tuple[str | int, ...]
_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.\-\"]+)\s*\]\]?")
_KEY = re.compile(r"^\s*\"?([A-Za-z0-9_\-]+)\"?\s*=")


class Locator:
    """Maps a place in the parsed document, e.g. ``("hyperarc", 3, "cost")``, to its line.

    TOML parsers give no positions for values, so this reads the table headers and keys
    from the text: the k-th ``[[node]]`` header starts node k, and a key is found as the
    first ``key =`` line of its block.
    """

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()
        self.blocks: list[tuple[str, int]] = []  # (header name, 0-based line) in order
        for i, line in enumerate(self.lines):
            match = _HEADER.match(line)
            if match:
                self.blocks.append((match.group(1).replace('"', ""), i))

    def _block_end(self, start: int) -> int:
        for _, i in self.blocks:
            if i > start:
                return i
        return len(self.lines)

    def _find_key(self, start: int, key: str) -> int | None:
        for i in range(start, self._block_end(start)):
            match = _KEY.match(self.lines[i])
            if match and match.group(1) == key:
                return i
        return None

    def line(self, where: Where) -> int:
        """1-based line of ``where``, falling back to the nearest enclosing element."""
        if not where:
            return 1
        head, rest = str(where[0]), where[1:]
        if rest and isinstance(rest[0], int):
            starts = [i for name, i in self.blocks if name == head]
            if rest[0] < len(starts):
                start = starts[rest[0]]
                key = str(rest[1]) if len(rest) > 1 else "id"  # an element: its id line
                found = self._find_key(start + 1, key)
                return (found if found is not None else start) + 1
        dotted = ".".join(str(p) for p in where)
        for depth in range(len(where), 0, -1):
            name = ".".join(str(p) for p in where[:depth])
            for header, i in self.blocks:
                if header == name:
                    if depth < len(where):
                        found = self._find_key(i + 1, str(where[depth]))
                        return (found if found is not None else i) + 1
                    return i + 1
        for i, text in enumerate(self.lines):  # a top-level key such as `task = {...}`
            match = _KEY.match(text)
            if match and match.group(1) == head and not dotted.count("."):
                return i + 1
        return 1


_MSGSPEC_PATH = re.compile(r"`\$((?:\.[A-Za-z0-9_\-]+|\[[0-9]+\]|\[\"[^\"]*\"\])*)`")
_PATH_PART = re.compile(r"\.([A-Za-z0-9_\-]+)|\[([0-9]+)\]|\[\"([^\"]*)\"\]")
_UNKNOWN_FIELD = re.compile(r"unknown field `([^`]+)`")


_INVALID_VALUE = re.compile(r"Invalid (?:enum )?value '([^']+)'")


def _where_from_msgspec(message: str) -> Where:
    """Turn msgspec's ``- at `$.node[3].cost``` into ``("node", 3, "cost")``."""
    match = _MSGSPEC_PATH.search(message)
    parts: list[str | int] = []
    if match:
        for name, index, quoted in _PATH_PART.findall(match.group(1)):
            parts.append(int(index) if index else (name or quoted))
    unknown = _UNKNOWN_FIELD.search(message)
    if unknown:
        parts.append(unknown.group(1))
    return tuple(parts)


S = TypeVar("S", bound=msgspec.Struct)


@dataclass
class Loaded(Generic[S]):
    """A parsed, schema-valid file (graph or scene) and the means to point at its lines."""

    path: str
    spec: S
    locator: Locator

    def diagnostic(self, where: Where, message: str) -> Diagnostic:
        return Diagnostic(self.path, self.locator.line(where), message)


LoadedGraph = Loaded[GraphFile]


def load(path: str | Path) -> LoadedGraph:
    """Parse and schema-check a graph file; raise :class:`SpecError` with lines on failure."""
    return read_spec(path, GraphFile)


def read_spec(path: str | Path, kind: type[S]) -> Loaded[S]:
    """Parse and schema-check a file of ``kind``; :class:`SpecError` with lines on failure."""
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise SpecError([Diagnostic(name, 1, f"cannot read the file: {error}")]) from None
    return parse_spec(text, name, kind)


def loads(text: str, name: str = "<graph>") -> LoadedGraph:
    return parse_spec(text, name, GraphFile)


def parse_spec(text: str, name: str, kind: type[S]) -> Loaded[S]:
    locator = Locator(text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        match = re.search(r"line (\d+)", str(error))
        line = int(match.group(1)) if match else 1
        raise SpecError([Diagnostic(name, line, f"TOML syntax: {error}")]) from None
    except RecursionError:  # tomllib parses nested arrays recursively
        line = next((i for i, row in enumerate(text.splitlines(), 1) if "[[[[" in row), 1)
        raise SpecError([Diagnostic(name, line, "TOML nested too deeply")]) from None
    try:
        spec = msgspec.convert(data, kind)
    except RecursionError:
        raise SpecError([Diagnostic(name, 1, "nested too deeply")]) from None
    except msgspec.ValidationError as error:
        where = _where_from_msgspec(str(error))
        line = locator.line(where)
        value = _INVALID_VALUE.search(str(error))
        if "[...]" in str(error) and value is not None:
            # A table's key is elided in msgspec's path (`$.agents[...].kind`): the line is
            # the first that holds the refused value.
            line = next((i for i, row in enumerate(text.splitlines(), 1)
                         if f'"{value.group(1)}"' in row or f"'{value.group(1)}'" in row), line)
        raise SpecError([Diagnostic(name, line, str(error))]) from None
    return Loaded(name, spec, locator)


# --- instantiation --------------------------------------------------------------------------


def foreach_values(spec: ForEach, params: Mapping[str, int]) -> Iterator[dict[str, str]]:
    """Every assignment of a ``foreach`` table: a parameter's name ranges over 1..its value,
    a list over its values. Raises ValueError (before yielding) for anything else."""
    names = list(spec)
    ranges: list[list[str]] = []
    for name in names:
        values = spec[name]
        if isinstance(values, list):
            ranges.append(list(values))
        elif values in params:
            ranges.append([str(i) for i in range(1, params[values] + 1)])
        else:
            raise ValueError(f"foreach {name} = {values!r}: not a parameter name or a list "
                             "of values")
    for combo in itertools.product(*ranges):
        yield dict(zip(names, combo, strict=True))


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

    def __init__(self, loaded: LoadedGraph) -> None:
        self.loaded = loaded
        self.spec = loaded.spec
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
                if built is None:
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
                if name is None or doc is None:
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

    def _build_action(self, raw: dict[str, str], env: dict[str, str], fill: Any, where: Where,
                      errors: list[Diagnostic]) -> Action | None:
        diag = self.loaded.diagnostic
        fields = dict(raw)
        kind_name, agent_t = fields.pop("do", None), fields.pop("agent", None)
        if kind_name is None or agent_t is None:
            errors.append(diag((*where, "actions"), f"action {raw} needs `do` and `agent`"))
            return None
        try:
            kind = ActionKind(kind_name)
        except ValueError:
            known = ", ".join(k.value for k in ActionKind)
            errors.append(diag((*where, "actions"), f"unknown action {kind_name!r} (the TMP "
                               f"Interface grounds: {known})"))
            return None
        agent = fill(agent_t, env, (*where, "actions"))
        if agent is None:
            return None
        agent_spec = self.spec.agents.get(agent)
        signature = ACTION_SIGNATURES[kind]
        if agent_spec is None:
            errors.append(diag((*where, "actions"), f"unknown agent {agent!r} (declared: "
                               f"{', '.join(sorted(self.spec.agents))})"))
            return None
        if agent_spec.kind not in signature.agent_kinds:
            errors.append(diag((*where, "actions"), f"agent {agent!r} is a {agent_spec.kind} "
                               f"and cannot {kind.value}"))
        if set(fields) != set(signature.params):
            errors.append(diag((*where, "actions"), f"{kind.value} takes "
                               f"{', '.join(signature.params)}; got {', '.join(sorted(fields))}"))
            return None
        params = {key: fill(value, env, (*where, "actions")) for key, value in fields.items()}
        if any(v is None for v in params.values()):
            return None
        return Action(kind=kind, agent=agent, params={k: str(v) for k, v in params.items()})
