"""The semantic fuzz's probes: plausible requests of the running task, each with one value
at an extreme of its schema.

``eaog bench fuzz --semantic`` (``fuzz_semantic``) sends these and sorts the replies; this is
how they are made: the task's own values for what a request names (:class:`World`,
:func:`task_world`), a request built from the schema's types around them, and each value it
holds set in turn to the edges of its bounds and past them (:func:`probes`), the codec
deciding which are in bounds. It needs no running stack, so it is apart from the sending.
"""

from __future__ import annotations

import copy
import math
import random
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import msgspec
import msgspec.inspect as mi

from eaog.protocol import codec, keys
from eaog.protocol.keys import Rpc

#: The longest list a probe materialises (a trajectory's 20 000 points of 7 joints is 1.4 MB
#: of JSON): longer bounds are probed at their length and one past it only if within this.
_LONGEST: Final = 20_001



@dataclass(frozen=True)
class World:
    """What a plausible request of the running task names."""

    task: str
    params: Mapping[str, int]
    agent: str  # the key's agent, or the first arm
    robot: str  # that agent's robot's id
    home: Sequence[float]  # that agent's configuration at start
    joint_names: Sequence[str]
    object_id: str  # an object the skills pick up
    place: str
    device: str
    graph_sha256: str
    hyperarc: str
    actions: list[dict[str, Any]]
    #: That object as the KB holds it at start (builtins): an update's or a detection's.
    object_state: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Probe:
    """One request to send: the value changed (its path and what it was set to), and
    whether the codec accepts it."""

    path: str
    label: str
    payload: bytes
    request_id: str
    in_bounds: bool


# --- building requests from the schema -------------------------------------------------------


def _plausible(t: mi.Type, name: str, world: World) -> Any:
    """A value of type ``t`` for a field called ``name`` that the running task could hold."""
    named = _named(t, name, world)
    if named is not None:
        return named
    match t:
        case mi.StructType():
            value = {f.encode_name: _plausible(f.type, f.name, world) for f in t.fields
                     if f.required or _named(f.type, f.name, world) is not None}
            if t.tag_field is not None:
                value[t.tag_field] = t.tag
            return value
        case mi.FloatType():
            low = t.ge if t.ge is not None else (t.gt * 2 + 1e-3 if t.gt is not None else 0.0)
            return min(max(0.0, low), t.le if t.le is not None else math.inf)
        case mi.IntType():
            return max(0, t.ge or 0) if t.gt is None else t.gt + 1
        case mi.StrType():
            return "x"
        case mi.BoolType():
            return False
        case mi.ListType() | mi.SetType() | mi.FrozenSetType() | mi.VarTupleType():
            return [_plausible(t.item_type, name, world)] if t.min_length else []
        case mi.TupleType():
            return [_plausible(item, name, world) for item in t.item_types]
        case mi.DictType():
            return {}
        case mi.UnionType():
            chosen = next(u for u in t.types if not isinstance(u, mi.NoneType))
            return _plausible(chosen, name, world)
        case mi.EnumType():
            return next(iter(t.cls)).value
        case mi.LiteralType():
            return t.values[0]
        case mi.BytesType() | mi.ByteArrayType() | mi.MemoryViewType():
            return ""
    return None


def _named(t: mi.Type, name: str, world: World) -> Any:
    """The task's own value for the fields a request names it by (None: build by type)."""
    if isinstance(t, mi.UnionType):
        kinds = [u for u in t.types if not isinstance(u, mi.NoneType)]
        t = kinds[0] if len(kinds) == 1 else t
    if isinstance(t, mi.StrType):
        return {"agent": world.agent, "robot": world.robot, "object_id": world.object_id,
                "object": world.object_id, "task": world.task, "device": world.device,
                "camera": "head",
                "graph_sha256": world.graph_sha256, "hyperarc": world.hyperarc,
                "source": "fuzz", "mission": "fuzz-mission", "frame": "world"}.get(name)
    if isinstance(t, mi.ListType):
        if name in ("start", "positions", "joint_positions"):
            return list(world.home)
        if name == "joint_names":
            return list(world.joint_names)
        if name == "points":
            return [list(world.home)]
        if name == "actions":
            return copy.deepcopy(world.actions)
        if name == "objects" and isinstance(t.item_type, mi.StrType):
            return [world.object_id]
    if isinstance(t, mi.DictType) and name == "parameters":
        return dict(world.params)
    if isinstance(t, mi.StructType) and world.object_state:
        from eaog.protocol.messages import Detection, ObjectState

        if t.cls is ObjectState:
            return copy.deepcopy(world.object_state)
        if t.cls is Detection:
            held = world.object_state
            return {"object_id": held["object_id"], "category": held["category"],
                    "pose": copy.deepcopy(held["pose"]), "size": dict(held["size"]),
                    "position_sigma_m": 0.001}
    if name == "budgets":  # a mission that may take no action: asked, it changes nothing
        return {"actions": 0}
    return None


def _default(f: mi.Field, world: World) -> Any:
    """An optional field's value in a plausible request: the task's own, else its default,
    else (a None default) a plausible value of its type, so that it has a value to change."""
    named = _named(f.type, f.name, world)
    if named is not None:
        return named
    default = f.default if f.default is not msgspec.NODEFAULT else (
        f.default_factory() if f.default_factory is not msgspec.NODEFAULT else None)
    if default is None:
        return _plausible(f.type, f.name, world)
    return msgspec.to_builtins(default)


def _extremes(t: mi.Type) -> list[tuple[str, Any]]:
    """The values at the edges of what ``t`` allows, and past them."""
    match t:
        case mi.FloatType():
            out: list[tuple[str, Any]] = [("1e308", 1e308), ("-1e308", -1e308),
                                          ("-0.0", -0.0), ("tiny", 5e-324)]
            for label, bound, inward in (("ge", t.ge, math.inf), ("gt", t.gt, math.inf),
                                         ("le", t.le, -math.inf), ("lt", t.lt, -math.inf)):
                if bound is not None:
                    out += [(label, bound), (f"{label} past", math.nextafter(bound, -inward)),
                            (f"{label} inside", math.nextafter(bound, inward))]
            return out
        case mi.IntType():
            out = [("2**63-1", 2**63 - 1), ("-2**63", -(2**63))]  # as wide as msgspec reads
            for label, bound, step in (("ge", t.ge, -1), ("gt", t.gt, 1), ("le", t.le, 1),
                                       ("lt", t.lt, -1)):
                if bound is not None:
                    out += [(label, bound), (f"{label} past", bound + step)]
            return out
        case mi.StrType():
            out = [("empty", ""), ("NUL", "a\x00b"), ("escape", "\x1b[2J"),
                   ("unknown id", "ghost-7f3a"), ("unicode", "ré\u202eversed")]
            if t.max_length is not None:
                out += [("longest", "x" * t.max_length), ("too long", "x" * (t.max_length + 1))]
            return out
        case mi.BoolType():
            return [("true", True), ("false", False)]
        case mi.UnionType():
            return [("null", None)] if any(isinstance(u, mi.NoneType) for u in t.types) else []
    return []


def _list_extremes(t: mi.ListType, item: Any) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = [("empty list", [])]
    if t.max_length is not None and t.max_length + 1 <= _LONGEST:
        out += [("longest list", [item] * t.max_length),
                ("list too long", [item] * (t.max_length + 1))]
    return out


def _leaves(value: Any, t: mi.Type, path: str, world: World
            ) -> Iterator[tuple[str, mi.Type, Any, Any]]:
    """Every place a value can be changed: (path, its type, the container, its key)."""
    if isinstance(t, mi.UnionType):
        inner = [u for u in t.types if not isinstance(u, mi.NoneType)]
        if len(inner) == 1 and not isinstance(inner[0], mi.StructType | mi.ListType):
            return  # an optional scalar: its container yields it
        tagged = [u for u in inner if isinstance(u, mi.StructType)]
        if isinstance(value, dict) and tagged:
            t = next((u for u in tagged if u.tag == value.get(u.tag_field or "")), tagged[0])
        elif inner:
            t = inner[0]
    match t:
        case mi.StructType():
            if not isinstance(value, dict):
                return
            for f in t.fields:
                if f.encode_name == "request_id":
                    continue  # the probe's own handle
                if f.encode_name not in value:  # an optional field: probed at its extremes
                    value[f.encode_name] = _default(f, world)
                yield f"{path}.{f.encode_name}", f.type, value, f.encode_name
                yield from _leaves(value[f.encode_name], f.type, f"{path}.{f.encode_name}",
                                   world)
        case mi.ListType() | mi.VarTupleType():
            if isinstance(value, list) and not value:  # an empty default: probe an item
                value.append(_plausible(t.item_type, "", world))
            if isinstance(value, list) and value:
                yield f"{path}[0]", t.item_type, value, 0
                yield from _leaves(value[0], t.item_type, f"{path}[0]", world)
        case mi.TupleType():
            if isinstance(value, list):
                for k, item in enumerate(t.item_types):
                    yield f"{path}[{k}]", item, value, k
        case mi.DictType():
            if isinstance(value, dict):
                for k in list(value)[:1]:
                    yield f"{path}[{k}]", t.value_type, value, k


def probes(rpc: Rpc[Any, Any], world: World, prefix: str, count: int, rng: random.Random
           ) -> list[Probe]:
    """Up to ``count`` probes of ``rpc``'s request type, each one value at an extreme."""
    request_type = mi.type_info(rpc.request)
    assert isinstance(request_type, mi.StructType)
    base = _plausible(request_type, "", world)  # required fields; optional ones at default
    changes: list[tuple[str, str, Any]] = []  # path, label, new value
    shape = copy.deepcopy(base)  # every optional field given a value: where to probe
    for path, t, container, key in _leaves(shape, request_type, "", world):
        values = _extremes(t)
        if isinstance(t, mi.ListType):
            values += _list_extremes(t, container[key][0] if container[key] else
                                     _plausible(t.item_type, "", world))
        changes += [(path, label, value) for label, value in values]
    if rpc is keys.MISSION:  # a mission let to act is `eaog run`'s to measure, not a probe's
        changes = [c for c in changes if c[0] not in (".budgets", ".budgets.actions")]
    rng.shuffle(changes)
    out = []
    for n, (path, label, value) in enumerate(changes[:count]):
        request = copy.deepcopy(base)
        _set(request, shape, path, value)
        request_id = f"{prefix}-{n}"
        request["request_id"] = request_id
        payload = msgspec.json.encode(request)
        try:
            codec.decode(payload, rpc.request)
            in_bounds = True
        except msgspec.DecodeError:
            in_bounds = False
        out.append(Probe(path, label, payload, request_id, in_bounds))
    return out


_STEP = re.compile(r"\.([^.\[]+)|\[([^\]]*)\]")


def _set(value: Any, shape: Any, path: str, new: Any) -> None:
    """Set ``path`` of ``value`` to ``new``; what ``value`` lacks on the way (an optional
    field at its default) comes from ``shape``: only the probed field is given one."""
    steps = [name or _index(value, index) for name, index in _STEP.findall(path)]
    for step in steps[:-1]:
        shape = shape[step]
        if isinstance(value, dict) and value.get(step) in (None, []):
            value[step] = copy.deepcopy(shape)
        value = value[step]
    value[steps[-1]] = new


def _index(container: Any, index: str) -> Any:
    return int(index) if index.isdigit() else index


# --- the running task's values ---------------------------------------------------------------


def task_world(task: Any, agent: str | None) -> World:
    """A plausible request's values for ``task`` (a loaded ``Task``), addressed to ``agent``
    (a key's agent; None: the first arm)."""
    from eaog.graphs.approval import digest
    from eaog.graphs.domains import DOMAINS
    from eaog.graphs.instance import Instantiator
    from eaog.graphs.spec import load
    from eaog.protocol.messages import ActionKind, AgentKind

    graph = Instantiator(load(task.graph))
    domain = graph.spec.task.domain
    binding = (dict(DOMAINS[domain].example_stages(task.params)[0].binding)
               if domain is not None else {})
    arcs = graph.instantiate(task.params, binding).arcs
    first = arcs[0]
    picks = [a for arc in arcs for a in arc.actions if a.kind is ActionKind.PICK]
    arms = [task.robot_agent(a) for a in task.agents_of(AgentKind.ARM)]
    held = next((o for o in task.scene.objects if picks
                 and o.object_id == picks[0].params.get("object")), None)
    devices = task.agents_of(AgentKind.DEVICE)
    agent = agent or arms[0]  # the robot's name: what its keys and planners answer to
    base = agent not in arms
    model = task.robot.model
    return World(task=task.name, params=dict(task.params), agent=agent,
                 robot=task.robot.id,
                 home=list(task.robot.pose) if base else list(model.arm(agent).home),
                 joint_names=(list(model.base_joints) if base
                              else list(model.arm(agent).joints)),
                 object_id=picks[0].params.get("object", "x") if picks else "x",
                 place=picks[0].params.get("at", "x") if picks else "x",
                 device=devices[0] if devices else "none",
                 graph_sha256=digest(task.graph), hyperarc=first.name,
                 actions=[msgspec.to_builtins(a) for a in first.actions],
                 object_state={} if held is None else msgspec.to_builtins(held))


__all__ = ["Probe", "World", "probes", "task_world"]
