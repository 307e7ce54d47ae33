"""The perception service: looks through the robot's head camera and tells the KB what it saw.

- Serves: ``keys.PERCEIVE`` (``PerceiveRequest`` -> ``PerceiveResult``): one frame,
  detections, through the KB's gate; the reply comes once the KB has applied them, so
  whoever asked (the TMP Interface, after each executed hyper-arc) reads a world model that
  includes what was just seen.
- Calls: ``keys.CAMERA`` (robot), ``keys.KB_DETECT`` and, once at start, ``keys.KB_QUERY``
  for the catalogue of rings and rods to look for (their shapes; poses are never read).
- Liveliness: ``eaog/alive/perception``, once it knows the catalogue.

    eaog service perception --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import secrets
import threading
from collections.abc import Callable
from typing import Final

from eaog.protocol import keys
from eaog.protocol.messages import (
    CameraRequest,
    Detections,
    KbQuery,
    Outcome,
    PerceiveRequest,
    PerceiveResult,
)
from eaog.services.perception.detector import Perception
from eaog.services.program import Program
from eaog.services.robot.sim import image_to_frame
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig

SERVICE: Final = "perception"
#: Whom it calls, from the key table: the camera (the robot) and the KB.
NEEDS: Final = (keys.CAMERA.owner_of(), keys.KB_DETECT.owner_of())


class PerceptionService:
    def __init__(self, node: Node, perception: Perception, catalogued: int) -> None:
        self._node = node
        self._perception = perception
        self.catalogued = catalogued

    def perceive(self, request: PerceiveRequest) -> PerceiveResult:
        rid = request.request_id
        try:
            image = self._node.call(keys.CAMERA, CameraRequest(f"{rid}/camera"))
            frame = image_to_frame(image)
            detections = self._perception.detect(frame, image.stamp)
            gated = self._node.call(
                keys.KB_DETECT, Detections(detections.stamp, detections.camera,
                                           detections.detections, request_id=f"{rid}/kb"))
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
        snapshot = node.call(keys.KB_QUERY, KbQuery(f"{SERVICE}-{secrets.token_hex(8)}"))
        perception = Perception(snapshot.objects)
        service = PerceptionService(node, perception, perception.catalogued)
        node.serve(keys.PERCEIVE, service.perceive)
        node.declare_alive(SERVICE, detail=f"{perception.catalogued} objects catalogued")
        if ready is not None:
            ready(service)
        stop.wait()


PROGRAM = Program(
    SERVICE, "Scene perception: head-camera RGB-D frames to detections, into the KB.",
    lambda parser: None, lambda args: None,
    lambda config, transport, stop, ready: run(transport, stop, ready=ready),
    lambda config, service: f"{service.catalogued} objects catalogued")
