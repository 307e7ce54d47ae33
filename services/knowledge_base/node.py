"""The Knowledge Base service: :class:`KnowledgeBase` served over a Node.

- Publishes: ``keys.KB_SNAPSHOT`` (``eaog/kb/snapshot``, ``KbSnapshot``) once at start and
  after every revision change, so mirrors (motion planners) follow the world without polling.
- Serves: ``keys.KB_QUERY`` (``KbQuery`` -> ``KbSnapshot``), ``keys.KB_UPDATE`` (``KbUpdate``
  -> ``KbUpdateResult``) and ``keys.KB_DETECT`` (``Detections`` -> ``KbDetectResult``):
  perception through the gate, as a request so that whoever asked to look knows the KB has
  the result.
- Liveliness: ``eaog/alive/knowledge_base``, declared after everything above is served.
- State: with ``--state FILE`` (default ``$EAOG_STATE_DIR/knowledge_base.json``) the KB is
  saved atomically at every new revision, before the snapshot goes out or the update is
  answered, and resumed at start: a restarted KB goes on at its revision with its facts
  (not the scene's start, which would tell the planners the rings are back on rod A).

    eaog service knowledge_base --task hanoi --params disks=3
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable
from typing import Final

import msgspec

from eaog.graphs.task import add_task_arguments, task_choice
from eaog.protocol import keys
from eaog.protocol.messages import (
    Detections,
    KbDetectResult,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
)
from eaog.services.knowledge_base.kb import KbState, KnowledgeBase
from eaog.services.persist import STATE_DIR_ENV, read_state, state_file, write_atomic
from eaog.services.pr2.scene import PR2Task
from eaog.services.program import Program
from eaog.services.transport import Node, TransportConfig

SERVICE: Final = "knowledge_base"


class KnowledgeBaseConfig(PR2Task, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What the service starts with: the task whose world it holds, and where it keeps it."""

    state_file: str | None = None


def task_kb(config: PR2Task) -> KnowledgeBase:
    """The task's world at start, from its scene file (``graphs/TASK.scene.toml``): objects
    and facts, and the scene's robots, whose joints stay unknown until they are reported
    (mirrors keep each robot at home where the scene stands it)."""
    scene = config.load().scene
    return KnowledgeBase(list(scene.objects), list(scene.facts), room=scene.room,
                         fixed_categories=scene.fixtures,
                         robot_ids=[r.id for r in scene.robots])


class KnowledgeBaseService:
    """The KB behind a lock, with typed handlers that publish each new revision.

    Node runs each key's handler on its own worker thread, so queries, updates and detections
    may race: one lock serialises them. The snapshot is published *inside* the lock, so
    snapshots leave in revision order (a mirror never sees the world go back in time).
    """

    def __init__(self, kb: KnowledgeBase, publish: Callable[[KbSnapshot], None],
                 state_file: str | None = None) -> None:
        self._kb = kb
        self._state_file = state_file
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
                                  rejected=list(self._kb.last_rejected),
                                  pending=list(self._kb.last_pending),
                                  relocated=list(self._kb.last_relocated),
                                  disputed=list(self._kb.last_disputed),
                                  why=dict(self._kb.last_why))

    def _publish_if_changed(self) -> None:
        if self._kb.revision != self._published:
            self._publish_locked()

    def _publish_locked(self) -> None:
        if self._state_file is not None:  # before anyone hears of the revision
            write_atomic(self._state_file, msgspec.json.encode(self._kb.state()))
        snapshot = self._kb.snapshot()
        self._publish(snapshot)
        self._published = snapshot.revision


def run(config: KnowledgeBaseConfig, transport: TransportConfig, stop: threading.Event,
        ready: Callable[[KnowledgeBaseService], None] | None = None) -> None:
    """Serve the KB until ``stop`` is set; the Node is closed on every way out (a process
    that leaves a zenoh session open hangs at exit)."""
    kb = task_kb(config)
    saved = None if config.state_file is None else read_state(config.state_file, KbState,
                                                              "knowledge base state")
    if saved is not None:
        kb.restore(saved)
        print(f"eaog knowledge_base: resumed revision {kb.revision} of {config.state_file}",
              flush=True)
    with Node(transport, name=SERVICE) as node:
        service = KnowledgeBaseService(
            kb, lambda snapshot: node.publish(keys.KB_SNAPSHOT, snapshot), config.state_file)
        node.serve(keys.KB_QUERY, service.query)
        node.serve(keys.KB_UPDATE, service.update)
        node.serve(keys.KB_DETECT, service.detect)
        service.publish_snapshot()
        node.declare_alive(SERVICE)
        if ready is not None:
            ready(service)
        stop.wait()


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_task_arguments(parser)
    parser.add_argument("--state", metavar="FILE",
                        help="save the KB here at every revision and resume it at start "
                        f"(default ${STATE_DIR_ENV}/knowledge_base.json when that is set, as "
                        "the supervisor does)")


def _configure(args: argparse.Namespace) -> KnowledgeBaseConfig:
    return KnowledgeBaseConfig(**task_choice(args),
                               state_file=state_file(args.state, "knowledge_base.json"))


PROGRAM = Program(
    SERVICE, "The Knowledge Base: facts and poses under one revision, perception gated.",
    _arguments, _configure, run,
    lambda config, service: f"{config.task} {config.load().params}, revision "
                            f"{service.revision}")
