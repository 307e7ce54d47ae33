"""The perception service: looks through a robot's camera and tells the KB what it saw.

- Serves: ``keys.PERCEIVE`` (``PerceiveRequest`` -> ``PerceiveResult``): one frame,
  detections, through the KB's gate; the reply comes once the KB has applied them, so
  whoever asked (the TMP Interface, after each executed hyper-arc) reads a world model that
  includes what was just seen.
- Calls: ``keys.CAMERA`` (of the robot the request names), ``keys.KB_DETECT`` and, once at
  start, ``keys.KB_QUERY`` for the catalogue of rings and rods to look for (their shapes;
  poses are never read).
- Looks twice when the KB holds a sure detection outside its gate (``pending``): a second
  frame that agrees moves the belief (an object was moved), so the world model has it
  before the next hyper-arc is planned rather than after it.
- Disturbances: ``--disturb FILE`` (the robot's plan, ``services/disturb.py``) adds its
  ``noise`` to every detection; the other kinds are the robot's.
- Liveliness: ``eaog/alive/perception``, once it knows the catalogue.

    eaog service perception
"""

from __future__ import annotations

import argparse
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import msgspec

from eaog.protocol import keys
from eaog.protocol.messages import (
    CameraRequest,
    Detection,
    Detections,
    KbDetectResult,
    KbQuery,
    Outcome,
    PerceiveRequest,
    PerceiveResult,
    Pose,
    Stamp,
    Vec3,
)
from eaog.services.disturb import NONE, NoiseSource, load_plan
from eaog.services.perception.detector import Perception
from eaog.services.pr2.camera import image_to_frame
from eaog.services.program import Program
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig

SERVICE: Final = "perception"
#: Whom it waits for at start, from the key table: the KB (the camera it calls is the
#: robot's that each request names).
NEEDS: Final = (keys.KB_DETECT.owner_of(),)


@dataclass(frozen=True)
class PerceptionConfig:
    #: A disturbance plan file whose ``noise`` perception adds (None: none).
    disturb: str | None = None


class PerceptionService:
    def __init__(self, node: Node, perception: Perception, catalogued: int,
                 noise: NoiseSource | None = None) -> None:
        self._node = node
        self._perception = perception
        self.catalogued = catalogued
        self._noise = noise if noise else None
        self._lock = threading.Lock()  # the noise's draws, in the order frames are taken
        self._last: list[Detection] = []  # the last frame's detections

    def perceive(self, request: PerceiveRequest) -> PerceiveResult:
        rid = request.request_id
        try:
            stamp, seen, gated = self._look(rid, request.robot)
            if gated.pending:  # a sure detection the gate holds: the second frame decides
                stamp, seen, again = self._look(f"{rid}/again", request.robot)
                gated = msgspec.structs.replace(
                    again, accepted=sorted({*gated.accepted, *again.accepted}))
        except (DeadlineExceeded, ValueError) as exc:
            return PerceiveResult(request_id=rid, outcome=Outcome.FAILED, detail=str(exc))
        at = {d.object_id: d.pose.position for d in self._last}
        return PerceiveResult(request_id=rid, outcome=Outcome.SUCCEEDED, stamp=stamp,
                              detected=len(seen), accepted=len(gated.accepted),
                              rejected=len(gated.rejected), kb_revision=gated.revision,
                              seen=seen, disputed=list(gated.disputed),
                              disputed_at={o: at[o] for o in gated.disputed if o in at})

    def _look(self, rid: str, robot: str) -> tuple[Stamp, list[str], KbDetectResult]:
        image = self._node.call(keys.CAMERA, CameraRequest(f"{rid}/camera"), robot=robot)
        frame = image_to_frame(image)
        detections = self._perception.detect(frame, image.stamp)
        found = detections.detections
        if self._noise is not None:
            with self._lock:
                found = [_offset(d, *self._noise.offset()) for d in found]
        gated = self._node.call(
            keys.KB_DETECT, Detections(detections.stamp, detections.camera, found,
                                       request_id=f"{rid}/kb"))
        self._last = found
        return image.stamp, sorted(d.object_id for d in found), gated


def _offset(d: Detection, dx: float, dy: float) -> Detection:
    """``d`` off by (dx, dy): the noise of a disturbance plan (its sigma left as measured)."""
    at = d.pose.position
    return msgspec.structs.replace(d, pose=Pose(Vec3(at.x + dx, at.y + dy, at.z),
                                                d.pose.orientation, d.pose.frame))


def run(transport: TransportConfig, stop: threading.Event, start_timeout_s: float = 120.0,
        ready: Callable[[PerceptionService], None] | None = None,
        config: PerceptionConfig | None = None) -> None:
    noise = NoiseSource(load_plan((config or PerceptionConfig()).disturb))
    with Node(transport, name=SERVICE) as node:
        if not node.wait_for(NEEDS, start_timeout_s, stop):
            return
        snapshot = node.call(keys.KB_QUERY, KbQuery(f"{SERVICE}-{secrets.token_hex(8)}"))
        perception = Perception(snapshot.objects, frozenset(snapshot.fixed))
        service = PerceptionService(node, perception, perception.catalogued, noise)
        if noise:
            print(f"eaog perception: detections get {noise.sigma_m * 1e3:g} mm of noise "
                  "(a disturbance plan)", flush=True)
        node.serve(keys.PERCEIVE, service.perceive)
        node.declare_alive(SERVICE, detail=f"{perception.catalogued} objects catalogued")
        if ready is not None:
            ready(service)
        stop.wait()


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--disturb", metavar="FILE", default=NONE,
                        help="a disturbance plan (services/disturb.py) whose noise is "
                        f"added to every detection, or '{NONE}'")


def _configure(args: argparse.Namespace) -> PerceptionConfig:
    disturb = None if args.disturb == NONE else args.disturb
    load_plan(disturb)  # a plan that cannot be read: refused before anything starts
    return PerceptionConfig(disturb=disturb)


PROGRAM = Program(
    SERVICE, "Scene perception: head-camera RGB-D frames to detections, into the KB.",
    _arguments, _configure,
    lambda config, transport, stop, ready: run(transport, stop, ready=ready, config=config),
    lambda config, service: f"{service.catalogued} objects catalogued")
