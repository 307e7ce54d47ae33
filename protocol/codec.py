"""Encoding of wire messages, and their JSON Schemas for MCAP.

JSON on the wire lets the recorder store each payload byte for byte as it travelled and
still have Foxglove decode it (it reads ``json`` + ``jsonschema``, not msgpack).
"""

from __future__ import annotations

import functools
from typing import Any, TypeVar

import msgspec

T = TypeVar("T", bound=msgspec.Struct)

_ENCODER = msgspec.json.Encoder()


def encode(message: msgspec.Struct) -> bytes:
    return _ENCODER.encode(message)


@functools.cache
def _decoder(message_type: type[Any]) -> msgspec.json.Decoder[Any]:
    return msgspec.json.Decoder(message_type)


def decode(data: bytes | bytearray | memoryview, message_type: type[T]) -> T:
    """Decode ``data`` as ``message_type``; raises ``msgspec.ValidationError`` on bad input."""
    result: T = _decoder(message_type).decode(data)
    return result


def schema_name(message_type: type[msgspec.Struct]) -> str:
    """The name a recording gives the type's schema: Foxglove's well-known name where the
    type has one (``foxglove.RawImage``), else the class name."""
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
