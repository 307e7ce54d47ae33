"""The TMP Interface service: :class:`TmpInterface` served over Zenoh.

- Serves: ``action_req`` -> ``action_rep`` (``ActionRequest`` -> ``ActionResult``): ground,
  plan and execute one hyper-arc.
- Calls: ``kb_query_req``/``kb_update_req`` (the world model), ``plan_req`` of each arm's
  motion planner, ``execute_req`` and ``robot_state_req`` (robot), ``perceive_req``
  (perception, after every executed hyper-arc). Each with the deadline and retries of
  ``TransportConfig.deadlines``; a peer that stays silent past its deadline makes the
  hyper-arc fail with ``timeout`` (the Task Planner then looks for another way) instead of
  leaving the caller waiting.
- Liveliness: ``eaog/alive/tmp_interface``, after the KB holds the robot's measured joints
  and a first look of perception (what ``eaog run --in-process`` does before planning).

    eaog service tmp_interface --connect tcp/127.0.0.1:7447 --disks 3 --seed 0
"""

from __future__ import annotations

import argparse
import itertools
import sys
import threading
import uuid
from collections.abc import Callable, Sequence
from typing import Final

import msgspec

from eaog.protocol.messages import (
    ActionRequest,
    ActionResult,
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    JointStates,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
    Outcome,
    PerceiveRequest,
    PerceiveResult,
    PlanRequest,
    PlanResult,
    RobotState,
    RobotStateQuery,
)
from eaog.services.motion_planner.node import service_name
from eaog.services.pr2.model import ARM_AGENTS
from eaog.services.pr2.scene import HanoiLayout
from eaog.services.tmp_interface.interface import TmpConfig, TmpInterface
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig
from eaog.services.transport.config import add_transport_arguments, transport_from_args
from eaog.services.transport.signals import run_until_stopped

SERVICE: Final = "tmp_interface"
NEEDS: Final = ("robot", "knowledge_base", "perception",
                *(service_name(a) for a in ARM_AGENTS))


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
        return self._node.ask("kb_query_req", KbQuery(self._ids("q")), KbSnapshot)

    def update(self, request: KbUpdate) -> KbUpdateResult:
        return self._node.ask("kb_update_req", request, KbUpdateResult)


class PlannerClient:
    """One arm's motion planner over Zenoh. A planner that has not yet mirrored the
    request's KB revision after its own wait refuses with ``stale_revision``; that is asked
    once more under a new id (the old id's answer is cached as the refusal)."""

    def __init__(self, node: Node, agent: str) -> None:
        self._node, self._agent = node, agent

    def plan(self, request: PlanRequest) -> PlanResult:
        result = self._node.ask("plan_req", request, PlanResult, agent=self._agent)
        if result.reason is FailureReason.STALE_REVISION:
            again = msgspec.structs.replace(request, request_id=f"{request.request_id}~2")
            result = self._node.ask("plan_req", again, PlanResult, agent=self._agent)
        return result


class RobotClient:
    def __init__(self, node: Node, ids: _Ids) -> None:
        self._node, self._ids = node, ids

    def execute(self, request: ExecuteRequest) -> ExecuteAck:
        return self._node.ask("execute_req", request, ExecuteAck, agent=request.agent)

    def measured_state(self) -> RobotState:
        joints = self._node.ask("robot_state_req", RobotStateQuery(self._ids("s")), JointStates)
        return RobotState(joint_names=list(joints.names), joint_positions=list(joints.positions))


class Look:
    """Ask perception to look (after each executed hyper-arc); a failed look is logged by
    perception and leaves the KB as the executed plan made it."""

    def __init__(self, node: Node, ids: _Ids) -> None:
        self._node, self._ids = node, ids

    def __call__(self) -> None:
        self._node.ask("perceive_req", PerceiveRequest(self._ids("look")), PerceiveResult)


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
    layout = HanoiLayout(disks)
    with Node(transport, name=SERVICE) as node:
        if not node.wait_for(NEEDS, start_timeout_s, stop):
            return
        ids = _Ids(SERVICE)
        kb, robot, look = KbClient(node, ids), RobotClient(node, ids), Look(node, ids)
        kb.update(KbUpdate(request_id=ids("init"), source=SERVICE,
                           robot=robot.measured_state()))
        look()
        planners = {a: PlannerClient(node, a) for a in ARM_AGENTS}
        tmpi = TmpInterface(layout, kb, planners, robot, tmp_config, after_execution=look)
        try:
            service = TmpInterfaceService(tmpi)
            node.serve("action_req", service.attempt)
            node.declare_alive(SERVICE, detail=f"disks={disks} seed={tmp_config.seed}")
            if ready is not None:
                ready(service)
            stop.wait()
        finally:
            tmpi.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="eaog service tmp_interface",
                                     description="Grounds, plans and executes hyper-arcs.")
    parser.add_argument("--disks", type=int, default=3, help="Hanoi disks (the scene's layout)")
    parser.add_argument("--seed", type=int, default=0, help="seed of IK restarts and planners")
    add_transport_arguments(parser)
    args = parser.parse_args(argv)
    try:
        HanoiLayout(args.disks)
    except ValueError as exc:
        parser.error(str(exc))
    transport = transport_from_args(parser, args)
    return run_until_stopped(SERVICE, lambda stop: run(
        args.disks, TmpConfig(seed=args.seed), transport, stop,
        ready=lambda _: print("eaog tmp_interface ready", flush=True)))


if __name__ == "__main__":
    sys.exit(main())
