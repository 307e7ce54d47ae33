"""The perception service: looks through the robot's head camera and tells the KB what it saw.

- Serves: ``perceive_req`` -> ``perceive_rep`` (``PerceiveRequest`` -> ``PerceiveResult``):
  one frame, detections, through the KB's gate; the reply comes once the KB has applied
  them, so whoever asked (the TMP Interface, after each executed hyper-arc) reads a world
  model that includes what was just seen.
- Calls: ``camera_req`` (robot), ``kb_detect_req`` and, once at start, ``kb_query_req`` for
  the catalogue of rings and rods to look for (their shapes; poses are never read).
- Liveliness: ``eaog/alive/perception``, once it knows the catalogue.

    eaog service perception --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import sys
import threading
import uuid
from collections.abc import Callable, Sequence
from typing import Final

from eaog.protocol.messages import (
    CameraImage,
    CameraRequest,
    Detections,
    KbDetectResult,
    KbQuery,
    KbSnapshot,
    Outcome,
    PerceiveRequest,
    PerceiveResult,
)
from eaog.services.perception.detector import Perception
from eaog.services.robot.sim import image_to_frame
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig
from eaog.services.transport.config import add_transport_arguments, transport_from_args
from eaog.services.transport.signals import run_until_stopped

SERVICE: Final = "perception"
#: What perception asks for: the camera and the KB.
NEEDS: Final = ("robot", "knowledge_base")
CATEGORIES: Final = ("disk", "rod")


class PerceptionService:
    def __init__(self, node: Node, perception: Perception) -> None:
        self._node = node
        self._perception = perception

    def perceive(self, request: PerceiveRequest) -> PerceiveResult:
        rid = request.request_id
        try:
            image = self._node.ask("camera_req", CameraRequest(f"{rid}/camera"), CameraImage)
            frame = image_to_frame(image)
            detections = self._perception.detect(frame, image.stamp)
            gated = self._node.ask(
                "kb_detect_req", Detections(detections.stamp, detections.camera,
                                            detections.detections, request_id=f"{rid}/kb"),
                KbDetectResult)
        except (DeadlineExceeded, ValueError) as exc:
            return PerceiveResult(request_id=rid, outcome=Outcome.FAILED, detail=str(exc))
        return PerceiveResult(request_id=rid, outcome=Outcome.SUCCEEDED, stamp=image.stamp,
                              detected=len(detections.detections),
                              accepted=len(gated.accepted), rejected=len(gated.rejected),
                              kb_revision=gated.revision)


def run(transport: TransportConfig, stop: threading.Event, start_timeout_s: float = 120.0,
        ready: Callable[[PerceptionService], None] | None = None) -> None:
    with Node(transport, name=SERVICE) as node:
        if not node.wait_for(NEEDS, start_timeout_s, stop):
            return
        snapshot = node.ask("kb_query_req", KbQuery(f"{SERVICE}-{uuid.uuid4().hex[:12]}"),
                            KbSnapshot)
        catalogue = [o for o in snapshot.objects if o.category in CATEGORIES]
        service = PerceptionService(node, Perception(catalogue))
        node.serve("perceive_req", service.perceive)
        node.declare_alive(SERVICE, detail=f"{len(catalogue)} objects catalogued")
        if ready is not None:
            ready(service)
        stop.wait()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="eaog service perception",
                                     description="Scene perception from the head camera.")
    add_transport_arguments(parser)
    args = parser.parse_args(argv)
    transport = transport_from_args(parser, args)
    return run_until_stopped(SERVICE, lambda stop: run(
        transport, stop, ready=lambda _: print("eaog perception ready", flush=True)))


if __name__ == "__main__":
    sys.exit(main())
