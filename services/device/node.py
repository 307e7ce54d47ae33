"""The device service: one piece of lab equipment (:class:`Device`) served over a Node.

- Serves: ``keys.DEVICE`` for its agent (``eaog/device/{agent}/cycle``, ``DeviceRequest`` ->
  ``DeviceAck``): start a cycle on what is inside (answered at once; the cycle runs on), or
  say how it is doing.
- Calls: ``keys.KB_QUERY`` (what is inside, at each start) and ``keys.KB_UPDATE`` (the facts
  a finished cycle makes true, e.g. ``sterilised(sample1)``).
- Liveliness: ``eaog/alive/device_{agent}``, once the knowledge base is there.

    eaog service device --agent steriliser --action sterilise --effect sterilised
"""

from __future__ import annotations

import argparse
import itertools
import secrets
import threading
from collections.abc import Callable

from eaog.protocol import keys
from eaog.protocol.messages import (
    DeviceAck,
    DeviceCommand,
    DeviceRequest,
    Fact,
    KbQuery,
    KbSnapshot,
    KbUpdate,
)
from eaog.services.device.device import Device, DeviceConfig
from eaog.services.persist import state_file
from eaog.services.program import Program
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig


def run(config: DeviceConfig, transport: TransportConfig, stop: threading.Event,
        ready: Callable[[Device], None] | None = None, start_timeout_s: float = 120.0) -> None:
    name = keys.DEVICE.owner_of(agent=config.name)
    with Node(transport, name=name) as node:
        if not node.wait_for([keys.KB_QUERY.owner_of()], start_timeout_s, stop):
            return
        prefix, count = f"{name}-{secrets.token_hex(8)}", itertools.count()

        def world() -> KbSnapshot | None:
            try:
                return node.call(keys.KB_QUERY, KbQuery(f"{prefix}/q{next(count)}"))
            except DeadlineExceeded:
                return None

        def commit(facts: list[Fact], request_id: str) -> int:
            done = node.call(keys.KB_UPDATE, KbUpdate(request_id=f"{request_id}/done",
                                                      source=name, add_facts=facts))
            return done.revision

        state = state_file(None, f"{name}.json")
        device = Device(config, commit, state)
        if device.resumed_cycle:
            print(f"eaog device: resumed the cycle of {state} under way", flush=True)

        def handle(request: DeviceRequest) -> DeviceAck:
            return device.handle(request, world() if request.command is DeviceCommand.START
                                 else None)

        try:
            node.serve(keys.DEVICE, handle, agent=config.name)
            node.declare_alive(name, detail=f"{config.action} -> {config.effect}")
            if ready is not None:
                ready(device)
            stop.wait()
        finally:
            device.close()


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agent", required=True, help="the device's agent in the graph")
    parser.add_argument("--action", required=True, help="the graph action it performs")
    parser.add_argument("--effect", required=True,
                        help="what a cycle makes true of each object, e.g. sterilised")
    parser.add_argument("--cycle-s", type=float, default=0.5, help="how long a cycle lasts")


PROGRAM = Program(
    "device", "Lab equipment: timed cycles on what is inside, their facts into the KB.",
    _arguments, lambda args: DeviceConfig(name=args.agent, action=args.action,
                                          effect=args.effect, cycle_s=args.cycle_s),
    run, lambda config, device: f"{config.name} ({config.action}, {config.cycle_s:g} s)")
