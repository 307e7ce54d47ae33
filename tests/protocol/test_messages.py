"""Every wire message round-trips, evolves compatibly, and has a Foxglove-ready schema."""

from __future__ import annotations

import enum
import types
import typing
from typing import Any

import msgspec
import pytest

from eaog.protocol import codec
from eaog.protocol import messages as m


def _sample(tp: Any, depth: int = 0) -> Any:
    """A non-default value of type ``tp``, built from its annotations (so a new message type
    is covered without writing a sample by hand)."""
    origin = typing.get_origin(tp)
    if tp is int:
        return 7
    if tp is float:
        return 0.25
    if tp is str:
        return "x-1"
    if tp is bool:
        return True
    if tp is bytes:
        return b"\x00\xffpixels"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return list(tp)[-1]
    if origin is list or (origin is tuple and ... in typing.get_args(tp)):
        return [_sample(typing.get_args(tp)[0], depth + 1)]
    if origin is tuple:
        return tuple(_sample(item, depth + 1) for item in typing.get_args(tp))
    if origin is dict:
        key, value = typing.get_args(tp)
        return {_sample(key, depth + 1): _sample(value, depth + 1)}
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        return _sample(options[-1], depth + 1)
    if tp is m.Quat:  # a rotation: of unit norm, every component off its default
        return m.Quat(0.5, 0.5, 0.5, 0.5)
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        hints = typing.get_type_hints(tp)
        return tp(**{f: _sample(hints[f], depth + 1) for f in tp.__struct_fields__})
    raise TypeError(f"no sample for {tp!r}")


@pytest.mark.parametrize("message_type", m.WIRE_TYPES, ids=lambda t: t.__name__)
def test_every_wire_message_round_trips(message_type: type[msgspec.Struct]) -> None:
    message = _sample(message_type)
    data = codec.encode(message)
    assert codec.decode(data, message_type) == message
    # Every field was given a non-default value, so the round trip checked all of them.
    assert all(f in data.decode() for f in message_type.__struct_fields__)


@pytest.mark.parametrize("message_type", m.WIRE_TYPES, ids=lambda t: t.__name__)
def test_wire_types_accept_unknown_fields(message_type: type[msgspec.Struct]) -> None:
    assert not message_type.__struct_config__.forbid_unknown_fields


def test_an_older_decoder_reads_a_message_with_an_added_field() -> None:
    class PlanResultV2(msgspec.Struct, frozen=True, tag="plan_result"):
        request_id: str
        agent: str
        outcome: m.Outcome
        path_length_rad: float = 0.0  # added in "v2"

    newer = PlanResultV2("r1", "left_arm", m.Outcome.SUCCEEDED, path_length_rad=1.5)
    older = codec.decode(codec.encode(newer), m.PlanResult)
    assert older.request_id == "r1" and older.agent == "left_arm"
    assert older.outcome is m.Outcome.SUCCEEDED
    assert older.trajectory is None  # defaults fill what v2 did not send


def test_a_newer_decoder_reads_an_older_message_through_defaults() -> None:
    data = b'{"type":"plan_request","request_id":"r","agent":"base","start":[0,0,0],' \
           b'"goal":{"type":"joint_goal","positions":[1,2,3]}}'
    request = codec.decode(data, m.PlanRequest)
    assert request.planner == "RRTConnect" and request.attached is None
    assert isinstance(request.goal, m.JointGoal)


def test_decoding_rejects_a_wrong_type_with_a_path() -> None:
    with pytest.raises(msgspec.ValidationError, match=r"\$\.time_limit_s"):
        codec.decode(b'{"type":"plan_request","request_id":"r","agent":"a","start":[],'
                     b'"goal":{"type":"joint_goal","positions":[]},"time_limit_s":"soon"}',
                     m.PlanRequest)


@pytest.mark.parametrize("message_type", m.WIRE_TYPES, ids=lambda t: t.__name__)
def test_schemas_have_an_object_root_and_resolve_their_refs(
        message_type: type[msgspec.Struct]) -> None:
    schema = codec.json_schema(message_type)
    assert schema["type"] == "object"
    assert "$ref" not in schema
    text = msgspec.json.encode(schema).decode()
    for ref in {part.split('"')[0] for part in text.split('"$ref":"#/$defs/')[1:]}:
        assert ref in schema["$defs"], f"dangling $ref {ref}"


def test_stamp_keeps_nanoseconds_exact() -> None:
    ns = 1_765_000_000_123_456_789
    assert m.Stamp.from_ns(ns).to_ns() == ns


def test_action_labels_are_stable_and_sorted() -> None:
    action = m.Action(m.ActionKind.PICK, "right_arm", {"object": "disk1", "at": "rodA"})
    assert action.label() == "pick(at=rodA,object=disk1)@right_arm"


def test_every_action_kind_has_a_signature() -> None:
    assert set(m.ACTION_SIGNATURES) == set(m.ActionKind)


@pytest.mark.parametrize(("message", "field", "value"), [
    (m.ExecuteRequest("e", "base", m.Trajectory(["base_x", "base_y", "base_yaw"],
                                                [[0.5, 0.0, 0.0]])), "0.5", "1e308"),
    (m.PlanRequest("p", "base", [0.0, 0.0, 0.0], m.JointGoal([0.25, 0.0, 0.0])),
     "0.25", "-1e5"),
    (m.PlanRequest("p", "right_arm", [0.0], m.JointGoal([0.0]), time_limit_s=5.0),
     '"time_limit_s":5.0', '"time_limit_s":1e9'),
    (m.KbUpdate("u", "tmp_interface", objects=[m.ObjectState(
        "box", "box", m.Pose(m.Vec3(0.5, 0.0, 0.5)), m.Vec3(0.1, 0.1, 0.1))]),
     '"size":{"x":0.1', '"size":{"x":-0.1'),
    (m.KbUpdate("u", "tmp_interface", objects=[m.ObjectState(
        "box", "box", m.Pose(m.Vec3(0.5, 0.0, 0.5), m.Quat(0.0, 0.0, 0.0, 1.0)),
        m.Vec3(0.1, 0.1, 0.1))]), '"w":1.0', '"w":7.0'),
    (m.MissionRequest("r", "hanoi", {"disks": 3}), '"task":"hanoi"', '"task":"hanoi\\u0000"'),
    (m.Detections(m.Stamp(1, 0), "head"), '"sec":1', '"sec":-1'),
    (m.KbUpdate("u", "tmp_interface", objects=[m.ObjectState(
        "box", "box", m.Pose(m.Vec3(0.5, 0.0, 0.5)), m.Vec3(0.1, 0.1, 0.1))]),
     '"w":1.0', '"w":-0.0'),
    (m.KbUpdate("u", "tmp_interface", robots={"pr2": m.RobotState(["a", "b"], [0.0, 1.0])}),
     '"joint_positions":[0.0,1.0]', '"joint_positions":[0.0]'),
    (m.JointStates(m.Stamp(1, 0), ["a", "b"], [0.0, 1.0]), '"names":["a","b"]',
     '"names":["a","a"]'),
])
def test_well_formed_values_no_world_holds_do_not_decode(message: msgspec.Struct, field: str,
                                                         value: str) -> None:
    """Bounds live in the catalogue: a coordinate of 1e308, a joint 100 km along, a planning
    time of 30 years, a negative size, a quaternion component of 7 or of norm 0, a NUL in an
    id, a time before 1970, a configuration with a joint named twice or a position missing
    are refused while decoding."""
    good = codec.encode(message)
    assert type(codec.decode(good, type(message))) is type(message)
    bad = good.replace(field.encode(), value.encode(), 1)
    assert bad != good
    with pytest.raises(msgspec.ValidationError):
        codec.decode(bad, type(message))
