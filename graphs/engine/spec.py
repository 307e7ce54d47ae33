"""Graph files: their schema, and where each element stands in the file.

A graph file (TOML) is a *template*: node and hyper-arc ids and texts may hold placeholders
``{name}`` filled from the file's parameters, from the stage binding of a staged task (one
graph per stage, e.g. one per Hanoi move), and from ``foreach`` variables. ``foreach`` makes
one copy of a node or hyper-arc per value (copies of a hyper-arc into one parent are OR
alternatives); ``for_all`` expands the children that use a variable over all of its values
(an AND over them). Every error carries the line it comes from. Filling a loaded file
in is :mod:`eaog.graphs.instance`'s.
"""

from __future__ import annotations

import itertools
import re
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

import msgspec

from eaog.protocol.messages import AgentKind, Budgets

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
    return shipped_or_path(name_or_path, GRAPHS_DIR, "graph", shipped_tasks())


def shipped_or_path(name_or_path: str | Path, folder: Path, noun: str,
                    known: list[str]) -> Path:
    """``name_or_path`` as a path when it names a .toml or an existing file (a folder of that
    name in the working directory is not one), else ``folder/NAME.toml`` when shipped;
    FileNotFoundError naming the ``known`` shipped names."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        return path
    shipped = folder / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped
    raise FileNotFoundError(f"no {noun} named {str(name_or_path)!r} (shipped: "
                            f"{', '.join(known)}; or give a path to a .toml file)")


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
    #: A device's verb: the action its cycle is, as the graph's actions name it (``do =
    #: "sterilise"``: a cycle on one object inside it).
    does: str | None = None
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
            if match and match.group(1) == head and (len(where) == 1 or self._top_level(i)):
                return i + 1
        return 1

    def _top_level(self, line: int) -> bool:
        """Whether ``line`` comes before the first table header (a top-level key's place)."""
        return not self.blocks or line < self.blocks[0][1]


_MSGSPEC_PATH = re.compile(r"`\$((?:\.[A-Za-z0-9_\-]+|\[[0-9]+\]|\[\"[^\"]*\"\])*)`")
_PATH_PART = re.compile(r"\.([A-Za-z0-9_\-]+)|\[([0-9]+)\]|\[\"([^\"]*)\"\]")
_UNKNOWN_FIELD = re.compile(r"unknown field `([^`]+)`")


_INVALID_VALUE = re.compile(r"Invalid (?:enum )?value '([^']+)'")


def where_from_msgspec(message: str) -> Where:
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
        where = where_from_msgspec(str(error))
        line = locator.line(where)
        value = _INVALID_VALUE.search(str(error))
        if "[...]" in str(error) and value is not None:
            # A table's key is elided in msgspec's path (`$.agents[...].kind`): the line is
            # the first that holds the refused value.
            line = next((i for i, row in enumerate(text.splitlines(), 1)
                         if f'"{value.group(1)}"' in row or f"'{value.group(1)}'" in row), line)
        raise SpecError([Diagnostic(name, line, str(error))]) from None
    return Loaded(name, spec, locator)


# --- foreach ----------------------------------------------------------------------------------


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
