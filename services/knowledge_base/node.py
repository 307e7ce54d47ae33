"""The Knowledge Base service: :class:`KnowledgeBase` served over a Node.

- Publishes: ``keys.KB_SNAPSHOT`` (``eaog/kb/snapshot``, ``KbSnapshot``) once at start and
  after every revision change, so mirrors (motion planners) follow the world without polling.
- Serves: ``keys.KB_QUERY`` (``KbQuery`` -> ``KbSnapshot``), ``keys.KB_UPDATE`` (``KbUpdate``
  -> ``KbUpdateResult``) and ``keys.KB_DETECT`` (``Detections`` -> ``KbDetectResult``):
  perception through the gate, as a request so that whoever asked to look knows the KB has
  the result.
- Liveliness: ``eaog/alive/knowledge_base``, declared after everything above is served.

    eaog service knowledge_base --connect tcp/127.0.0.1:7447 --disks 3
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable
from typing import Final

import msgspec

from eaog.graphs.scene import scene_of
from eaog.protocol import keys
from eaog.protocol.messages import (
    Detections,
    KbDetectResult,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
)
from eaog.services.knowledge_base.kb import KnowledgeBase
from eaog.services.pr2.scene import hanoi_layout
from eaog.services.program import Program
from eaog.services.transport import Node, TransportConfig

SERVICE: Final = "knowledge_base"


class KnowledgeBaseConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What the service starts with (a config file: unknown keys are errors)."""

    #: Hanoi disks, all on rod A at start (largest at the bottom).
    disks: int = 3

    def __post_init__(self) -> None:
        hanoi_layout(self.disks)  # refuses disk counts the scene cannot build


def hanoi_kb(disks: int) -> KnowledgeBase:
    """The Hanoi world at start, from its scene file (``graphs/hanoi.scene.toml``): objects
    and facts. Robot joints stay unknown until the robot reports them (mirrors keep the PR2
    model's HOME pose)."""
    scene = scene_of("hanoi", {"disks": disks})
    return KnowledgeBase(list(scene.objects), list(scene.facts))


class KnowledgeBaseService:
    """The KB behind a lock, with typed handlers that publish each new revision.

    Node runs each key's handler on its own worker thread, so queries, updates and detections
    may race: one lock serialises them. The snapshot is published *inside* the lock, so
    snapshots leave in revision order (a mirror never sees the world go back in time).
    """

    def __init__(self, kb: KnowledgeBase, publish: Callable[[KbSnapshot], None]) -> None:
        self._kb = kb
        self._publish = publish
        self._lock = threading.Lock()
        self._published = -1

    @property
    def revision(self) -> int:
        with self._lock:
            return self._kb.revision

    def publish_snapshot(self) -> None:
        """Publish the current snapshot (at start, and whenever the revision moved)."""
        with self._lock:
            self._publish_locked()

    def query(self, request: KbQuery) -> KbSnapshot:
        with self._lock:
            return self._kb.query(request)

    def update(self, request: KbUpdate) -> KbUpdateResult:
        with self._lock:
            result = self._kb.update(request)
            self._publish_if_changed()
            return result

    def detect(self, detections: Detections) -> KbDetectResult:
        with self._lock:
            accepted = self._kb.apply_detections(detections)
            self._publish_if_changed()
            return KbDetectResult(request_id=detections.request_id,
                                  revision=self._kb.revision, accepted=accepted,
                                  rejected=list(self._kb.last_rejected))

    def _publish_if_changed(self) -> None:
        if self._kb.revision != self._published:
            self._publish_locked()

    def _publish_locked(self) -> None:
        snapshot = self._kb.snapshot()
        self._publish(snapshot)
        self._published = snapshot.revision


def run(config: KnowledgeBaseConfig, transport: TransportConfig, stop: threading.Event,
        ready: Callable[[KnowledgeBaseService], None] | None = None) -> None:
    """Serve the KB until ``stop`` is set; the Node is closed on every way out (a process
    that leaves a zenoh session open hangs at exit)."""
    with Node(transport, name=SERVICE) as node:
        service = KnowledgeBaseService(
            hanoi_kb(config.disks), lambda snapshot: node.publish(keys.KB_SNAPSHOT, snapshot))
        node.serve(keys.KB_QUERY, service.query)
        node.serve(keys.KB_UPDATE, service.update)
        node.serve(keys.KB_DETECT, service.detect)
        service.publish_snapshot()
        node.declare_alive(SERVICE)
        if ready is not None:
            ready(service)
        stop.wait()


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--disks", type=int, default=3, help="Hanoi disks on rod A at start")


PROGRAM = Program(
    SERVICE, "The Knowledge Base: facts and poses under one revision, perception gated.",
    _arguments, lambda args: KnowledgeBaseConfig(disks=args.disks), run,
    lambda config, service: f"revision {service.revision}")
