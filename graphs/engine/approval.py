"""Approvals: which exact graph and scene files an expert approved (and the robot models the
scene places), kept beside them.

Controlled autonomy means the robot acts only within rules someone checked. ``eaog graph
approve FILE --by NAME`` runs ``eaog graph check`` on the graph and its scene and, when both
pass, records in the folder's ``approvals.json`` the SHA-256 of each file's bytes, who
approved them, when, and what the check said. The Task Planner runs a graph only when an
approval there matches both files as they are now (:func:`verify`); one edit to either,
a comment included, and the graph must be approved again. Approvals are appended, never
rewritten: the file is the history of what was approved.

JSON, not TOML: ``eaog graph check graphs/`` checks every ``*.toml`` there as a graph.
"""

from __future__ import annotations

import hashlib
import os
import re
import string
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

import msgspec

from eaog.protocol.messages import Action

#: The approvals of a folder's graphs, in that folder.
APPROVALS_FILE = "approvals.json"

_SHA256 = re.compile(r"[0-9a-f]{64}")


class Approval(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One approval: the files by name (in the approvals file's folder) and content."""

    graph: str
    graph_sha256: str
    scene: str | None
    scene_sha256: str | None
    by: str
    at: str  # UTC, ISO 8601
    check: str
    #: The robots the scene places, by id: the SHA-256 of each one's robot file with the
    #: URDF and SRDF it names. A robot's model is part of what was approved: an edited
    #: gripper or chain changes what every hyper-arc does.
    robots: dict[str, str] = {}

    def describe(self) -> str:
        return f"approved by {self.by} at {self.at}"


class Approvals(msgspec.Struct, forbid_unknown_fields=True):
    approvals: list[Approval] = []


class NotApproved(Exception):
    """A graph or scene whose content no approval matches; the message says which file and
    what changed since the last approval of that graph."""


def digest(path: Path) -> str:
    """The SHA-256 of the file's bytes, hex."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def scene_of(graph: Path) -> Path | None:
    """The scene that goes with a graph file: ``NAME.scene.toml`` beside it, if any."""
    scene = graph.with_name(graph.stem + ".scene.toml")
    return scene if scene.exists() else None


def robot_digests(scene: Path | None) -> dict[str, str]:
    """Each robot the scene places, by id: the SHA-256 of its robot file and of the URDF and
    SRDF that file names (none for a scene that does not load: its check says why)."""
    from eaog.graphs.robot import model_reference, robot_at
    from eaog.graphs.scene import load_scene
    from eaog.graphs.spec import SpecError

    if scene is None:
        return {}
    try:
        robots = load_scene(scene).spec.robot
    except SpecError:
        return {}
    out: dict[str, str] = {}
    for spec in robots:
        try:
            path = model_reference(spec.model, scene)
        except FileNotFoundError:
            continue
        hashed = hashlib.sha256(path.read_bytes())
        model, _ = robot_at(path)
        for file in (() if model is None else (model.source_urdf, model.srdf)):
            if file is not None and file.is_file():
                hashed.update(file.read_bytes())
        out[spec.id] = hashed.hexdigest()
    return out


def read_approvals(path: Path) -> Approvals:
    """The approvals file (none yet: no approvals); raises ValueError naming the file for
    one that does not parse or holds a malformed hash."""
    if not path.exists():
        return Approvals()
    try:
        approvals = msgspec.json.decode(path.read_bytes(), type=Approvals)
    except (msgspec.ValidationError, msgspec.DecodeError) as error:
        raise ValueError(f"{path}: not an approvals file: {error}") from None
    for k, a in enumerate(approvals.approvals):
        for name, value in (("graph_sha256", a.graph_sha256), ("scene_sha256", a.scene_sha256)):
            if value is not None and not _SHA256.fullmatch(value):
                raise ValueError(f"{path}: approval {k + 1} ({a.graph}): {name} is not a "
                                 f"SHA-256 in hex: {value[:80]!r}")
        for robot, value in a.robots.items():
            if not _SHA256.fullmatch(value):
                raise ValueError(f"{path}: approval {k + 1} ({a.graph}): robot {robot}'s hash "
                                 f"is not a SHA-256 in hex: {value[:80]!r}")
        if (a.scene is None) != (a.scene_sha256 is None):
            raise ValueError(f"{path}: approval {k + 1} ({a.graph}): a scene needs its hash")
    return approvals


def verify(graph: Path, scene: Path | None, approvals_path: Path | None = None) -> Approval:
    """The latest approval of exactly these files; raises NotApproved saying what changed
    since the last approval of ``graph`` (or that it never was)."""
    path = approvals_path or graph.parent / APPROVALS_FILE
    mine = [a for a in read_approvals(path).approvals if a.graph == graph.name]
    now = digest(graph)
    scene_now = digest(scene) if scene is not None else None
    robots_now = robot_digests(scene)
    for approval in reversed(mine):
        if (approval.graph_sha256 == now and approval.scene == (scene.name if scene else None)
                and approval.scene_sha256 == scene_now and approval.robots == robots_now):
            return approval
    if not mine:
        raise NotApproved(f"{graph} has never been approved (no approval of it in {path}; "
                          f"`eaog graph approve {graph} --by NAME`)")
    last = mine[-1]
    changed = []
    if last.graph_sha256 != now:
        changed.append(f"{graph} (sha256 {last.graph_sha256[:12]}… then, {now[:12]}… now)")
    if last.scene != (scene.name if scene else None):
        changed.append(f"its scene ({last.scene} then, {scene.name if scene else 'none'} now)")
    elif scene is not None and last.scene_sha256 != scene_now:
        assert scene_now is not None and last.scene_sha256 is not None
        changed.append(f"{scene} (sha256 {last.scene_sha256[:12]}… then, "
                       f"{scene_now[:12]}… now)")
    for robot in sorted(set(last.robots) | set(robots_now)):
        then, current = last.robots.get(robot), robots_now.get(robot)
        if then != current:
            changed.append(f"robot {robot}'s model (its robot file, URDF and SRDF: sha256 "
                           f"{then[:12] + '…' if then else 'not approved'} then, "
                           f"{current[:12] + '…' if current else 'none'} now)")
    raise NotApproved(f"{graph} is not approved as it is: changed since it was last "
                      f"{last.describe()}: {'; '.join(changed)} (approve it again after "
                      "review: `eaog graph approve`)")


def approve(graph: Path, scene: Path | None, by: str, check: str,
            approvals_path: Path | None = None, now: datetime | None = None) -> Approval:
    """Record an approval of the files as they are (the caller has checked them)."""
    if not by.strip():
        raise ValueError("an approval needs the name of who approves (--by NAME)")
    path = approvals_path or graph.parent / APPROVALS_FILE
    for file in (graph, scene):
        if file is not None and file.parent.resolve() != path.parent.resolve():
            raise ValueError(f"{file} is not in {path.parent}, the folder of its approvals")
    approvals = read_approvals(path)
    at = (now or datetime.now(UTC)).strftime("%Y-%m-%dT%H:%M:%SZ")
    approval = Approval(graph.name, digest(graph), scene.name if scene else None,
                        digest(scene) if scene else None, by.strip(), at, check,
                        robot_digests(scene))
    approvals.approvals.append(approval)
    data = msgspec.json.format(msgspec.json.encode(approvals), indent=2) + b"\n"
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_bytes(data)
    os.replace(temporary, path)
    return approval


class GraphRules:
    """What the TMP Interface lets the robot do: the hyper-arcs of one graph file, checked
    against its approval when it loads (``required``: with none, every request is refused,
    saying why) or taken as they are (``unapproved``, development). A request must name
    that file's SHA-256 and a
    hyper-arc the file contains: its name and its actions, in order, one instance of an
    arc's templates with every placeholder bound to one value throughout: a parameter to
    its value, a ``foreach``/``for_all`` variable to one of its values (a stage's bindings,
    the disk and rods of a Hanoi move, are the domain's to choose)."""

    def __init__(self, graph: Path, parameters: Mapping[str, int] | None = None,
                 approval: str = "required", approvals_path: Path | None = None,
                 scene: Path | None = None) -> None:
        from eaog.graphs.instance import Instantiator
        from eaog.graphs.spec import ForEach, foreach_values, load

        self.graph = graph
        self.not_approved: str | None = None  # why nothing may run
        try:
            self.approval = verify(graph, scene or scene_of(graph), approvals_path).describe()
        except NotApproved as error:
            self.approval = f"UNAPPROVED: {error}"
            if approval == "required":
                self.not_approved = str(error)
        self.sha256 = digest(graph)
        loaded = load(graph)
        self._params = {k: str(v) for k, v in
                        Instantiator(loaded).parameters(parameters).items()}
        self._arcs: list[tuple[re.Pattern[str], dict[str, set[str]]]] = []
        numbers = {k: int(v) for k, v in self._params.items()}

        def allowed(*tables: ForEach) -> dict[str, set[str]]:
            """Each foreach/for_all variable's values."""
            out: dict[str, set[str]] = {}
            for table in tables:
                for values in foreach_values(table, numbers):
                    for name, value in values.items():
                        out.setdefault(name, set()).add(value)
            return out

        for arc in loaded.spec.hyperarc:  # a join's (no actions) too: the planner asks it
            self._arcs.append((_arc_pattern(arc.id, arc.actions),
                               allowed(arc.foreach, arc.for_all)))
        categories = self._categories(scene or scene_of(graph), parameters or {}) \
            if loaded.spec.recovery else {}
        for recovery in loaded.spec.recovery:  # {place}, {seen_at}, {area}: what was seen
            # ...but {object} only an object of the scene of a category it mends.
            objects = {oid for oid, category in categories.items()
                       if category in recovery.category}
            self._arcs.append((_arc_pattern(recovery.id, recovery.actions),
                               allowed(recovery.foreach) | {"object": objects}))

    def _categories(self, scene: Path | None, parameters: Mapping[str, int]
                    ) -> dict[str, str]:
        """The scene's objects and their categories (none without a scene)."""
        if scene is None:
            return {}
        from eaog.graphs.scene import instantiate, load_scene

        values = {k: int(v) for k, v in self._params.items()} | dict(parameters)
        return {o.object_id: o.category for o in instantiate(load_scene(scene), values).objects}

    def refusal(self, graph_sha256: str, hyperarc: str, actions: Sequence[Action]
                ) -> str | None:
        """Why a request for ``hyperarc`` may not run, or None when the graph holds it."""
        if self.not_approved is not None:
            return self.not_approved
        if graph_sha256 != self.sha256:
            return (f"the request comes from graph sha256 {graph_sha256[:12] or 'none'}…, "
                    f"not from {self.graph.name} as approved here ({self.sha256[:12]}…)")
        text = _arc_text(hyperarc, actions)
        if not any(self._bound(pattern.fullmatch(text), allowed)
                   for pattern, allowed in self._arcs):
            labels = ", ".join(a.label() for a in actions) or "no actions"
            return (f"no hyper-arc of {self.graph.name} is {hyperarc[:80]!r} with "
                    f"{labels[:200]}")
        return None

    def _bound(self, match: re.Match[str] | None, allowed: Mapping[str, set[str]]) -> bool:
        if match is None:
            return False
        for group, value in match.groupdict().items():
            name = group.removeprefix("p_")
            if name in self._params and value != self._params[name]:
                return False
            if name in allowed and value not in allowed[name]:
                return False
        return True


_UNIT, _RECORD = "\x1f", "\x1e"  # between actions; between an action's fields


def _arc_text(hyperarc: str, actions: Sequence[Action]) -> str:
    return _UNIT.join([hyperarc, *(
        _RECORD.join([str(a.kind), a.agent, *(f"{k}={v}" for k, v in sorted(a.params.items()))])
        for a in actions)])


def _arc_pattern(name: str, actions: Sequence[Mapping[str, str]]) -> re.Pattern[str]:
    """A hyper-arc template as a regular expression over ``_arc_text``: a placeholder is a
    group the first time and the same text every time after (a backreference)."""
    seen: set[str] = set()

    def part(template: str) -> str:
        out = []
        for literal, field, spec, conversion in string.Formatter().parse(template):
            out.append(re.escape(literal))
            if field is None:
                continue
            group = f"p_{field}" if field.isidentifier() and not (spec or conversion) else None
            if group is None:
                out.append(f"[^{_UNIT}{_RECORD}]*")
            elif group in seen:
                out.append(f"(?P={group})")
            else:
                seen.add(group)
                out.append(f"(?P<{group}>[^{_UNIT}{_RECORD}]*)")
        return "".join(out)

    pieces = [part(name)]
    for raw in actions:
        fields = dict(raw)
        kind, agent = fields.pop("do", ""), fields.pop("agent", "")
        pieces.append(_RECORD.join([re.escape(kind), part(agent),
                                    *(re.escape(f"{k}=") + part(v)
                                      for k, v in sorted(fields.items()))]))
    return re.compile(_UNIT.join(pieces))
