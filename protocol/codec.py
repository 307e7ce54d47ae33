"""Encoding of wire messages, and their JSON Schemas for MCAP.

JSON on the wire lets the recorder store each payload byte for byte as it travelled and
still have Foxglove decode it (it reads ``json`` + ``jsonschema``, not msgpack).
"""

from __future__ import annotations

import functools
from typing import Any, TypeVar, Union

import msgspec

from eaog.protocol.messages import Rejected

T = TypeVar("T", bound=msgspec.Struct)

_ENCODER = msgspec.json.Encoder()


class _Absent(msgspec.Struct, tag="__absent__"):
    """Never sent: in a union with a tagged type it makes msgspec require the ``type`` tag,
    which it does not check when decoding one tagged type alone (a payload without its tag
    was taken for whatever the key carries)."""


def encode(message: msgspec.Struct) -> bytes:
    return _ENCODER.encode(message)


def _tagged(message_type: type[Any]) -> bool:
    config = getattr(message_type, "__struct_config__", None)
    return config is not None and config.tag is not None


@functools.cache
def _decoder(message_type: type[msgspec.Struct], or_rejected: bool = False
             ) -> msgspec.json.Decoder[Any]:
    if not _tagged(message_type):
        return msgspec.json.Decoder(message_type)
    other = Rejected if or_rejected else _Absent
    return msgspec.json.Decoder(Union[message_type, other])  # noqa: UP007 (a runtime type)


def _decode(data: bytes | bytearray | memoryview, message_type: type[msgspec.Struct],
            or_rejected: bool,
            max_bytes: int | None) -> Any:
    if max_bytes is not None and len(data) > max_bytes:
        raise msgspec.DecodeError(f"payload of {len(data)} bytes is over the limit of "
                                  f"{max_bytes}")
    try:
        result = _decoder(message_type, or_rejected).decode(data)
    except RecursionError:
        raise msgspec.DecodeError("payload nested too deeply") from None
    if isinstance(result, _Absent):
        raise msgspec.ValidationError(f"expected a {message_type.__name__}")
    return result


def decode(data: bytes | bytearray | memoryview, message_type: type[T],
           max_bytes: int | None = None) -> T:
    """Decode ``data`` as ``message_type`` (its ``type`` tag required); raises
    ``msgspec.DecodeError`` (``ValidationError`` is one) on bad input, deep nesting and a
    payload over ``max_bytes``."""
    result: T = _decode(data, message_type, False, max_bytes)
    return result


def decode_reply(data: bytes | bytearray | memoryview, message_type: type[T],
                 max_bytes: int | None = None) -> T | Rejected:
    """A reply: ``message_type``, or the ``Rejected`` a server answers unreadable requests
    with (see :func:`decode`)."""
    result: T | Rejected = _decode(data, message_type, True, max_bytes)
    return result


def schema_name(message_type: type[msgspec.Struct]) -> str:
    """The name a recording gives the type's schema: Foxglove's well-known name where the
    type has one (``foxglove.CompressedImage``), else the class name."""
    name: str = getattr(message_type, "schema_name", message_type.__name__)
    return name


def json_schema(message_type: type[msgspec.Struct]) -> dict[str, Any]:
    """A self-contained JSON Schema whose root is ``"type": "object"`` (Foxglove needs that;
    msgspec puts the root behind a ``$ref``)."""
    schema = msgspec.json.schema(message_type)
    defs: dict[str, Any] = schema.get("$defs", {})
    ref = schema.get("$ref")
    if ref is None:
        return schema
    root_name = ref.rsplit("/", 1)[-1]
    root = dict(defs[root_name])
    remaining = {k: v for k, v in defs.items() if k != root_name or _refers_to(defs, root_name)}
    if remaining:
        root["$defs"] = remaining
    return root


def _refers_to(defs: dict[str, Any], name: str) -> bool:
    """Whether any definition refers to ``name`` (a recursive type keeps its own entry)."""
    needle = f'"#/$defs/{name}"'
    return any(needle in msgspec.json.encode(v).decode() for v in defs.values())
