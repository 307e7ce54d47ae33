"""The TMP Interface service: :class:`TmpInterface` served over a Node.

- Serves: ``keys.ACTION`` (``ActionRequest`` -> ``ActionResult``): ground, plan and execute
  one hyper-arc.
- Calls: ``keys.KB_QUERY``/``keys.KB_UPDATE`` (the world model), ``keys.PLAN`` of each arm's
  motion planner, ``keys.EXECUTE`` and ``keys.ROBOT_STATE`` (robot), ``keys.PERCEIVE``
  (perception, after every executed hyper-arc). Each with the deadline and retries of its
  key-table entry (or ``TransportConfig.deadlines``); a peer that stays silent past its
  deadline makes the hyper-arc fail with ``timeout`` (the Task Planner then looks for
  another way) instead of leaving the caller waiting.
- Liveliness: ``eaog/alive/tmp_interface``, after the KB holds the robot's measured joints
  and a first look of perception (what ``eaog run --in-process`` does before planning).

    eaog service tmp_interface --connect tcp/127.0.0.1:7447 --disks 3 --seed 0
"""

from __future__ import annotations

import argparse
import itertools
import threading
import uuid
from collections.abc import Callable
from typing import Final

import msgspec

from eaog.protocol import keys
from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
    Outcome,
    PerceiveRequest,
    PlanRequest,
    PlanResult,
    RobotState,
    RobotStateQuery,
)
from eaog.services.pr2.model import ARM_AGENTS
from eaog.services.pr2.scene import hanoi_layout
from eaog.services.program import Program
from eaog.services.tmp_interface.interface import TmpConfig, TmpInterface
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig

SERVICE: Final = "tmp_interface"
#: Whom it calls, from the key table: the robot, the KB, perception, each arm's planner.
NEEDS: Final = (keys.EXECUTE.owner_of(), keys.KB_QUERY.owner_of(), keys.PERCEIVE.owner_of(),
                *(keys.PLAN.owner_of(agent=a) for a in ARM_AGENTS))


class _Ids:
    """Fresh request ids for calls that are not retries: unique per process and call."""

    def __init__(self, prefix: str) -> None:
        self._prefix = f"{prefix}-{uuid.uuid4().hex[:8]}"
        self._count = itertools.count()

    def __call__(self, what: str) -> str:
        return f"{self._prefix}/{what}{next(self._count)}"


class KbClient:
    """The Knowledge Base as :class:`TmpInterface` uses it, over Zenoh."""

    def __init__(self, node: Node, ids: _Ids) -> None:
        self._node, self._ids = node, ids

    def snapshot(self) -> KbSnapshot:
        return self._node.call(keys.KB_QUERY, KbQuery(self._ids("q")))

    def update(self, request: KbUpdate) -> KbUpdateResult:
        return self._node.call(keys.KB_UPDATE, request)


class PlannerClient:
    """One arm's motion planner over Zenoh. A planner that has not yet mirrored the
    request's KB revision after its own wait refuses with ``stale_revision``; that is asked
    once more under a new id (the old id's answer is cached as the refusal)."""

    def __init__(self, node: Node, agent: str) -> None:
        self._node, self._agent = node, agent

    def plan(self, request: PlanRequest) -> PlanResult:
        result = self._node.call(keys.PLAN, request, agent=self._agent)
        if result.reason is FailureReason.STALE_REVISION:
            again = msgspec.structs.replace(request, request_id=f"{request.request_id}~2")
            result = self._node.call(keys.PLAN, again, agent=self._agent)
        return result


class RobotClient:
    def __init__(self, node: Node, ids: _Ids) -> None:
        self._node, self._ids = node, ids

    def execute(self, request: ExecuteRequest) -> ExecuteAck:
        return self._node.call(keys.EXECUTE, request, agent=request.agent)

    def measured_state(self) -> RobotState:
        joints = self._node.call(keys.ROBOT_STATE, RobotStateQuery(self._ids("s")))
        return RobotState(joint_names=list(joints.names), joint_positions=list(joints.positions))


class Look:
    """Ask perception to look (after each executed hyper-arc); a failed look is logged by
    perception and leaves the KB as the executed plan made it."""

    def __init__(self, node: Node, ids: _Ids) -> None:
        self._node, self._ids = node, ids

    def __call__(self) -> None:
        self._node.call(keys.PERCEIVE, PerceiveRequest(self._ids("look")))


class TmpInterfaceService:
    """The handler: a peer silent past its deadline fails the hyper-arc with ``timeout``."""

    def __init__(self, tmpi: TmpInterface) -> None:
        self.tmpi = tmpi

    def attempt(self, request: ActionRequest) -> ActionResult:
        try:
            return self.tmpi.attempt(request)
        except DeadlineExceeded as exc:
            return ActionResult(request.request_id, Outcome.FAILED, FailureReason.TIMEOUT,
                                detail=str(exc))


def run(disks: int, tmp_config: TmpConfig, transport: TransportConfig, stop: threading.Event,
        start_timeout_s: float = 180.0,
        ready: Callable[[TmpInterfaceService], None] | None = None) -> None:
    layout = hanoi_layout(disks)  # the scene file's rods, table and rings
    with Node(transport, name=SERVICE) as node:
        if not node.wait_for(NEEDS, start_timeout_s, stop):
            return
        ids = _Ids(SERVICE)
        kb, robot, look = KbClient(node, ids), RobotClient(node, ids), Look(node, ids)
        kb.update(KbUpdate(request_id=ids("init"), source=SERVICE,
                           robot=robot.measured_state()))
        look()
        planners = {a: PlannerClient(node, a) for a in ARM_AGENTS}
        tmpi = TmpInterface(kb, planners, robot, tmp_config, layout=layout,
                            after_execution=look)
        try:
            service = TmpInterfaceService(tmpi)
            node.serve(keys.ACTION, service.attempt)
            node.declare_alive(SERVICE, parameters={"disks": disks, "seed": tmp_config.seed})
            if ready is not None:
                ready(service)
            stop.wait()
        finally:
            tmpi.close()


def _arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--disks", type=int, default=3, help="Hanoi disks (the scene's layout)")
    parser.add_argument("--seed", type=int, default=0, help="seed of IK restarts and planners")


def _configure(args: argparse.Namespace) -> tuple[int, TmpConfig]:
    hanoi_layout(args.disks)  # refuses disk counts the scene cannot build
    return args.disks, TmpConfig(seed=args.seed)


PROGRAM = Program(
    SERVICE, "The TMP Interface: grounds, plans and executes hyper-arcs.", _arguments,
    _configure, lambda config, transport, stop, ready: run(*config, transport, stop,
                                                          ready=ready),
    lambda config, service: f"disks={config[0]} seed={config[1].seed}")
