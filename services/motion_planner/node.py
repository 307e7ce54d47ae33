"""The motion planner service of one agent: an arm's :class:`MotionPlanner` (joint space) or
the base's :class:`BasePlanner` (SE(2)), served over a Node.

- Subscribes: ``keys.KB_SNAPSHOT`` (``eaog/kb/snapshot``, ``KbSnapshot``) ->
  :meth:`MotionPlanner.update_world` for each newer revision.
- Calls: ``keys.KB_QUERY`` once at start, so the planner has a world before it serves
  (snapshots are published only on change).
- Serves: ``keys.PLAN`` (``eaog/mp/{robot}/{agent}/plan/req`` -> ``…/rep``, ``PlanRequest``
  -> ``PlanResult``); a retried request id gets the cached result.
- Publishes: only the replies above.
- Liveliness: ``eaog/alive/motion_planner_{robot}_{agent}``, once it has a world and serves.

    eaog service motion_planner --task habitat --robot pr2 --agent base

``--robot`` is the id of the task's scene's robot whose agent this is (the profiles pass each
robot's, ``{robot}``), ``--agent`` one of that robot's agents (the robot file's name of it).
The robot's model is the scene's; the scene's other robots are obstacles planned around as
the KB measured them.

OMPL's ``solve`` holds the GIL (OMPL 2.0's Python bindings): while one request plans, this
process's other Python threads wait. That is why each agent is its own process on the stack.
"""

from __future__ import annotations

import argparse
import logging
import secrets
import threading
import time
from collections.abc import Callable
from typing import Protocol

import msgspec

from eaog.graphs.robot import RobotModel
from eaog.graphs.task import TaskChoice, add_task_arguments, task_choice
from eaog.protocol import keys
from eaog.protocol.keys import CallPolicy
from eaog.protocol.messages import KbQuery, KbSnapshot, PlanRequest, PlanResult
from eaog.services.motion_planner.base import BasePlanner, BasePlannerConfig
from eaog.services.motion_planner.service import MotionPlanner, MotionPlannerConfig
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.pr2.others import OtherRobot
from eaog.services.program import Program
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig

log = logging.getLogger(__name__)

class MotionPlannerNodeConfig(TaskChoice, frozen=True, kw_only=True,
                              forbid_unknown_fields=True):
    """One planner process (a config file: unknown keys are errors): the task whose world
    it plans in, and which robot's agent it plans for."""

    #: The robot's id in the task's scene (``[[robot]] id``): the ``{robot}`` of its keys.
    robot: str
    #: One of the robot's agents (an arm, or its base).
    agent: str
    planner: MotionPlannerConfig = msgspec.field(default_factory=MotionPlannerConfig)
    #: The base's planner (``agent = "base"``): its room and steps.
    base: BasePlannerConfig = msgspec.field(default_factory=BasePlannerConfig)
    #: Deadline of each start-up KB query (retried with the same id inside it); short, as
    #: SIGINT is noticed only between queries.
    kb_deadline_s: float = 2.0
    #: Give up if no KB answered within this long: the supervisor restarts us.
    start_timeout_s: float = 60.0
    #: A request may name a KB revision whose snapshot is still on its way (the TMP
    #: Interface read it from the KB a moment ago): wait this long for it before refusing
    #: with ``stale_revision``.
    revision_wait_s: float = 10.0

    def __post_init__(self) -> None:
        if not keys.ROBOT_ID.match(self.robot):
            raise ValueError(f"--robot {self.robot!r} is not a robot id (letters, digits and "
                             "'-')")
        super().__post_init__()
        model = self.robot_model()
        if self.agent not in model.agents:
            raise ValueError(f"no motion planner for {self.agent!r}: the {model.name}'s "
                             f"agents are {', '.join(model.agents)}")
        if self.kb_deadline_s <= 0 or self.start_timeout_s <= 0:
            raise ValueError("kb_deadline_s and start_timeout_s must be positive")


    def robot_model(self) -> RobotModel:
        """The robot's model, the scene's (ValueError naming the scene's robots for an id
        it does not place)."""
        return self.load().robot_named(self.robot).model

    def base_config(self) -> BasePlannerConfig:
        """The base's planner's: it drives within the scene's room where the scene has one
        (the world refuses a drive point outside it; the default bounds are wider)."""
        room = self.load().scene.room
        if room is None:
            return self.base
        return msgspec.structs.replace(self.base, bounds=room)

    def others(self) -> dict[str, OtherRobot]:
        """The scene's other robots, where it stands them."""
        return {r.id: OtherRobot(r.model, r.pose) for r in self.load().scene.robots
                if r.id != self.robot}

    @property
    def service(self) -> str:
        """Its identity and liveliness name: ``motion_planner_{robot}_{agent}``."""
        return keys.PLAN.owner_of(robot=self.robot, agent=self.agent)


class NoWorld(TimeoutError):
    """No knowledge base answered before the start-up timeout."""


class Planner(Protocol):
    """What the node needs of a planner core: an arm's (``MotionPlanner``, joint space) or
    the base's (``BasePlanner``, SE(2))."""

    revision: int

    def update_world(self, snapshot: KbSnapshot) -> None: ...

    def plan(self, request: PlanRequest) -> PlanResult: ...


class MotionPlannerService:
    """The planner behind a lock: snapshots (subscriber worker) and plan requests (server
    worker) run on different threads, and a world must not change under a running plan."""

    def __init__(self, planner: Planner, revision_wait_s: float = 10.0) -> None:
        self._planner = planner
        self._lock = threading.Lock()
        self._newer = threading.Condition(self._lock)
        self._has_world = threading.Event()
        self._revision_wait_s = revision_wait_s

    @property
    def revision(self) -> int:
        """The KB revision mirrored (-1 before the first snapshot)."""
        with self._lock:
            return self._planner.revision

    def wait_world(self, timeout_s: float) -> bool:
        return self._has_world.wait(timeout_s)

    def on_snapshot(self, snapshot: KbSnapshot) -> None:
        """Mirror ``snapshot`` unless it is not newer (a query reply and a published
        snapshot of one revision both arrive at start)."""
        with self._lock:
            if snapshot.revision <= self._planner.revision:
                return
            self._planner.update_world(snapshot)
            self._newer.notify_all()
        self._has_world.set()

    def plan(self, request: PlanRequest) -> PlanResult:
        with self._newer:
            self._newer.wait_for(lambda: self._planner.revision >= request.kb_revision,
                                 timeout=self._revision_wait_s)
            return self._planner.plan(request)


def fetch_world(node: Node, service: MotionPlannerService, config: MotionPlannerNodeConfig,
                stop: threading.Event) -> None:
    """Query the KB until the planner has a world, ``stop`` is set, or the start-up timeout
    passes (NoWorld). The id is new per process: the KB caches replies by id, so a restarted
    planner reusing an old id would be handed an old snapshot."""
    request = KbQuery(request_id=f"{config.service}-{secrets.token_hex(8)}")
    end = time.monotonic() + config.start_timeout_s
    while not stop.is_set() and not service.wait_world(0):
        if time.monotonic() >= end:
            raise NoWorld(f"no knowledge base answered within {config.start_timeout_s:g} s")
        try:
            service.on_snapshot(node.call(keys.KB_QUERY, request,
                                          policy=CallPolicy(deadline_s=config.kb_deadline_s)))
        except DeadlineExceeded:
            log.info("knowledge base not answering yet; asking again")


def run(config: MotionPlannerNodeConfig, transport: TransportConfig, stop: threading.Event,
        ready: Callable[[MotionPlannerService], None] | None = None) -> bool:
    """Serve ``config.agent``'s plans until ``stop``; False if stopped before a world came.
    Node and pybullet client are closed on every way out."""
    name = config.service
    model = config.robot_model()
    core: BasePlanner | MotionPlanner = (
        BasePlanner(model, config.base_config(), robot_id=config.robot, others=config.others())
        if config.agent == BASE_AGENT
        else MotionPlanner(model, config.agent, config.planner, robot_id=config.robot,
                           others=config.others()))
    with core as planner, Node(transport, name=name) as node:
        service = MotionPlannerService(planner, config.revision_wait_s)
        # Subscribe before asking, so no revision published in between is missed.
        node.subscribe(keys.KB_SNAPSHOT, service.on_snapshot)
        fetch_world(node, service, config, stop)
        if stop.is_set():
            return False
        node.serve(keys.PLAN, service.plan, robot=config.robot, agent=config.agent)
        node.declare_alive(name)
        if ready is not None:
            ready(service)
        stop.wait()
    return True


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_task_arguments(parser)
    parser.add_argument("--robot", required=True, metavar="ID",
                        help="the id of the task's scene's robot ([[robot]] id) whose agent "
                        "this plans for: its keys' {robot}")
    parser.add_argument("--agent", "--arm", required=True,
                        help="the robot's agent whose motions this process plans (an arm in "
                        "joint space, the base in SE(2)); one of the robot file's")


PROGRAM = Program(
    "motion_planner", "The motion planner of one agent (OMPL, collision checks in pybullet).",
    _arguments, lambda args: MotionPlannerNodeConfig(**task_choice(args), robot=args.robot,
                                                    agent=args.agent), run,
    lambda config, service: f"{config.agent} at KB revision {service.revision}")
