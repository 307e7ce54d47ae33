"""Foxglove's side of the viewer's tests: its JSON schemas, strict, and a minimal client of
its WebSocket protocol (``websockets``; the server speaks ``foxglove.sdk.v1``)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import struct
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import jsonschema

SCHEMAS = Path(__file__).parent / "foxglove_schemas"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def _strict(schema: Any) -> Any:
    """The schema with ``additionalProperties: false`` on every object: a field Foxglove's
    schema does not name is an error too (the shipped schemas allow them)."""
    if isinstance(schema, dict):
        out = {k: _strict(v) for k, v in schema.items()}
        if out.get("type") == "object" and "properties" in out:
            out.setdefault("additionalProperties", False)
        return out
    if isinstance(schema, list):
        return [_strict(v) for v in schema]
    return schema


@cache
def validator(name: str) -> jsonschema.protocols.Validator:
    """A validator of Foxglove's schema ``name`` (``foxglove.SceneUpdate``)."""
    schema = json.loads((SCHEMAS / f"{name.removeprefix('foxglove.')}.json").read_text())
    cls = jsonschema.validators.validator_for(schema)
    return cls(_strict(schema))


def problems(name: str, message: Any) -> list[str]:
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message[:200]}"
            for e in validator(name).iter_errors(message)]


async def _collect(url: str, done: Callable[[dict[str, list[Any]]], bool], timeout_s: float
                   ) -> tuple[dict[int, dict[str, Any]], dict[str, list[Any]]]:
    import websockets

    channels: dict[int, dict[str, Any]] = {}
    subscribed: dict[int, dict[str, Any]] = {}
    got: dict[str, list[Any]] = {}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        async def loop() -> None:
            async for frame in ws:
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message.get("op") == "advertise":
                        new = []
                        for channel in message["channels"]:
                            channels[channel["id"]] = channel
                            sub = len(subscribed) + 1
                            subscribed[sub] = channel
                            new.append({"id": sub, "channelId": channel["id"]})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif frame[0] == 0x01:  # message data: subscription id, log time, payload
                    sub, _ = struct.unpack_from("<IQ", frame, 1)
                    channel = subscribed[sub]
                    got.setdefault(channel["topic"], []).append(json.loads(frame[13:]))
                    if done(got):
                        return
        with contextlib.suppress(TimeoutError):  # what came so far is the answer
            await asyncio.wait_for(loop(), timeout_s)
    return channels, got


def watch(url: str, done: Callable[[dict[str, list[Any]]], bool], timeout_s: float
          ) -> tuple[dict[int, dict[str, Any]], dict[str, list[Any]]]:
    """Connect to a Foxglove WebSocket server, subscribe to every channel it advertises and
    collect messages by topic until ``done(got)`` or ``timeout_s``: (channels, got)."""
    return asyncio.run(_collect(url, done, timeout_s))
