"""The TMP Interface service: :class:`TmpInterface` served over a Node.

- Serves: ``keys.ACTION`` (``ActionRequest`` -> ``ActionResult``): ground, plan and execute
  one hyper-arc; ``keys.SAFE_STOP``: stop between hyper-arcs, arms to their safe pose;
  ``keys.VERIFY``: at the goal, look at every goal of the scene again and check it.
- Calls: ``keys.KB_QUERY``/``keys.KB_UPDATE`` (the world model), ``keys.PLAN`` of the
  motion planner of each arm and base agent of the task's graph, ``keys.EXECUTE`` and
  ``keys.ROBOT_STATE`` (robot), ``keys.DEVICE`` of each device agent, ``keys.PERCEIVE``
  (perception, after every executed hyper-arc). Each with the deadline and retries of its
  key-table entry (or ``TransportConfig.deadlines``); a peer that stays silent past its
  deadline makes the hyper-arc fail with ``timeout`` (the Task Planner then looks for
  another way) instead of leaving the caller waiting.
- Liveliness: ``eaog/alive/tmp_interface``, after the KB holds the robot's measured joints
  and a first look of perception (what ``eaog run --in-process`` does before planning).

    eaog service tmp_interface --connect tcp/127.0.0.1:7447 --task hanoi --params disks=3 --seed 0
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import logging
import secrets
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Final, Literal, get_args

import msgspec

from eaog.graphs.approval import GraphRules
from eaog.graphs.scene_model import SceneRobot
from eaog.graphs.task import add_task_arguments, task_choice
from eaog.protocol import keys
from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    ActionResult,
    AgentKind,
    Alike,
    DeviceAck,
    DeviceRequest,
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    GoalVerification,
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
    SafeStopRequest,
    SafeStopResult,
    VerifyRequest,
)
from eaog.services.persist import state_file
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.pr2.others import names_a_robot
from eaog.services.pr2.scene import PR2Task, rod_layout
from eaog.services.program import Program
from eaog.services.tmp_interface import PlanAhead
from eaog.services.tmp_interface.interface import TmpConfig, TmpInterface
from eaog.services.tmp_interface.journal import ActionJournal
from eaog.services.tmp_interface.reserve import Reservations
from eaog.services.transport import DeadlineExceeded, Node, RequestRejected, TransportConfig

_log = logging.getLogger(__name__)

SERVICE: Final = "tmp_interface"
#: The hyper-arc under way, in the state folder (see ``journal``).
JOURNAL: Final = "tmp_interface.journal.json"
#: Whom it always calls, from the key table: the KB, perception; and (``needs``) the task's
#: robot, and per agent of the task its motion planner or its device.
NEEDS: Final = (keys.KB_QUERY.owner_of(), keys.PERCEIVE.owner_of())
#: How often a request refused for robots in its way is tried again once they got out of it,
#: and how long in all it waits for busy ones' motions to end (s): a busy robot's hyper-arc
#: mostly drives it off within seconds (after a tuck of its arms); one that works where it
#: stands is waited for no longer.
OUT_OF_THE_WAY_TRIES: Final = 8
MOVE_WAIT_S: Final = 15.0
#: How often a request waiting for a busy robot in its way looks whether it is idle (s).
IDLE_POLL_S: Final = 0.5


class TmpNodeConfig(PR2Task, frozen=True, kw_only=True, forbid_unknown_fields=True):
    tmp: TmpConfig = msgspec.field(default_factory=TmpConfig)
    #: ``required``: act only on hyper-arcs of the task's graph as approved (refused at
    #: start when no approval matches it); ``unapproved``: of the graph as it is.
    approval: Literal["required", "unapproved"] = "required"

    def moving_agents(self) -> list[str]:
        """The agents with a motion planner: the graph's arms and base."""
        return self.load().agents_of(AgentKind.ARM, AgentKind.BASE)

    def devices(self) -> list[str]:
        return self.load().agents_of(AgentKind.DEVICE)

    def needs(self) -> tuple[str, ...]:
        task = self.load()
        return (*NEEDS, *(keys.EXECUTE.owner_of(robot=r.id) for r in task.robots_acting()),
                *(keys.PLAN.owner_of(robot=task.robot_of(a).id, agent=task.robot_agent(a))
                  for a in self.moving_agents()),
                *(keys.DEVICE.owner_of(agent=d) for d in self.devices()))


class _Ids:
    """Fresh request ids for calls that are not retries: unique per process and call."""

    def __init__(self, prefix: str) -> None:
        # 64 random bits: ids no other process can guess (every call derives from one).
        self._prefix = f"{prefix}-{secrets.token_hex(8)}"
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
    """One agent's motion planner over Zenoh, asked in the robot's name of the agent
    (``own``: a graph's ``right_arm`` may be a TIAGo's ``arm``) and answering in the graph's.
    A planner that has not yet mirrored the request's KB revision after its own wait refuses
    with ``stale_revision``; that is asked once more under a new id (the old id's answer is
    cached as the refusal)."""

    def __init__(self, node: Node, robot: str, agent: str, own: str | None = None) -> None:
        self._node, self._robot, self._agent = node, robot, agent
        self._own = own or agent

    def plan(self, request: PlanRequest) -> PlanResult:
        request = msgspec.structs.replace(request, agent=self._own)
        result = self._node.call(keys.PLAN, request, robot=self._robot, agent=self._own)
        if result.reason is FailureReason.STALE_REVISION:
            again = msgspec.structs.replace(request, request_id=f"{request.request_id}~2")
            result = self._node.call(keys.PLAN, again, robot=self._robot, agent=self._own)
        return msgspec.structs.replace(result, agent=self._agent)


class DeviceClient:
    """The task's devices over Zenoh, each at its own key."""

    def __init__(self, node: Node) -> None:
        self._node = node

    def command(self, request: DeviceRequest) -> DeviceAck:
        return self._node.call(keys.DEVICE, request, agent=request.device)


class RobotClient:
    """The robot over Zenoh. The joints an execute ack carries are the robot's measured
    state until the next command (only this service moves the robot), so asking for them
    costs a round trip only when no ack brought them: a slow link pays per round trip."""

    def __init__(self, node: Node, ids: _Ids, robot: str,
                 own: Mapping[str, str] | None = None) -> None:
        """``own``: the robot's name of each graph agent whose name is not its own."""
        self._node, self._ids, self._robot = node, ids, robot
        self._own = dict(own or {})
        self._joints: JointStates | None = None

    def execute(self, request: ExecuteRequest) -> ExecuteAck:
        self._joints = None
        agent = self._own.get(request.agent, request.agent)
        request = msgspec.structs.replace(request, agent=agent)
        ack = self._node.call(keys.EXECUTE, request, robot=self._robot, agent=agent)
        self._joints = ack.joints
        return ack

    def measured_state(self) -> RobotState:
        joints = self._joints
        if joints is None:
            joints = self._node.call(keys.ROBOT_STATE, RobotStateQuery(self._ids("s")),
                                     robot=self._robot)
        return RobotState(joint_names=list(joints.names), joint_positions=list(joints.positions))


class Look:
    """Ask perception to look through the robot's camera (after each executed hyper-arc); a
    failed look is logged by perception and leaves the KB as the executed plan made it."""

    def __init__(self, node: Node, ids: _Ids, robot: str) -> None:
        self._node, self._ids, self._robot = node, ids, robot

    def __call__(self) -> PerceiveResult:
        return self._node.call(keys.PERCEIVE, PerceiveRequest(self._ids("look"), self._robot))


@dataclass(frozen=True)
class _Verdict:
    """A hyper-arc found out of reach, and the robot that found it."""

    robot: str
    result: ActionResult


class TmpInterfaceService:
    """The handler: a request that names another graph than the task's approved one, or a
    hyper-arc that graph does not contain, is refused before anything moves; a peer silent
    past its deadline fails the hyper-arc with ``timeout``. Each robot of the scene that
    acts has its own interface (``cores``, by robot id; the first is the scene's first): a
    hyper-arc goes to the one whose robot its arm and base agents are (a devices' hyper-arc
    to the first), with the hints of what follows that concern that robot."""

    def __init__(self, cores: Mapping[str, TmpInterface], robot_of: Mapping[str, str],
                 rules: GraphRules | None = None,
                 base_names: Mapping[str, str] | None = None, *,
                 alike: Mapping[str, str] | None = None,
                 own_agents: Mapping[str, str] | None = None,
                 space: Reservations | None = None) -> None:
        """``robot_of``: the robot id of each arm and base agent of the graph;
        ``base_names``: the graph's base agents named otherwise than ``base`` (two robots'
        ``a_base`` and ``b_base``), which each part knows as its robot's ``base``;
        ``alike``: each robot's first robot of the same robot file (two PR2s: the first
        PR2), and ``own_agents`` each graph agent's name on its robot, for geometric
        verdicts shared between robots alike (``_same_as``); ``space``: the robots' claims
        (a busy robot in another's way is waited for until one of its motions ends)."""
        self.cores = dict(cores)
        #: The first robot's id and interface (of one robot, the interface).
        self._first = next(iter(self.cores))
        self.tmpi = self.cores[self._first]
        self.rules = rules
        self._robot_of = dict(robot_of)
        self._bases = dict(base_names or {})
        #: One hyper-arc at a time per robot (its lane); a safe stop or a look at the goal
        #: takes every robot's, so neither runs beside a hyper-arc.
        self._locks = {robot: threading.Lock() for robot in self.cores}
        self._alike = dict(alike or {})
        self._own = dict(own_agents or {})
        self._space = space
        #: Hyper-arcs found out of reach (``no_ik``), by what decided it (``_same_as``), and
        #: the robot that found it (another robot alike takes the verdict; that one asks
        #: again, as a new graph of the network asks).
        self._out_of_reach: dict[tuple[object, ...], _Verdict] = {}
        self._verdicts_lock = threading.Lock()
        self.shared_verdicts = 0  # answers a robot alike had found already

    def _robot(self, actions: Sequence[Action]) -> str:
        """The robot whose part ``actions`` go to: the robot their agents move, else (a
        devices' hyper-arc) the first."""
        return next((self._robot_of[a.agent] for a in actions if a.agent in self._robot_of),
                    self._first)

    def _as_parts_name(self, actions: Sequence[Action]) -> list[Action]:
        """``actions`` with each base agent named as its robot's part knows it (``base``)."""
        return [msgspec.structs.replace(a, agent=self._bases[a.agent])
                if a.agent in self._bases else a for a in actions]

    def lane(self, request: ActionRequest) -> str:
        """The lane ``keys.ACTION`` serves ``request`` in: its robot's. Hyper-arcs of
        different robots run at the same time; which may is the Task Planner's to decide
        (different robots, no object or place in common)."""
        return self._robot(request.actions)

    def attempt(self, request: ActionRequest) -> ActionResult:
        """Ground, plan and execute ``request`` on its robot. Refused for no room where
        other robots stand, each gets out of the way and the request is tried again (at
        most ``OUT_OF_THE_WAY_TRIES`` times): an idle one (its lane free) drives off
        (``make_way``: to where the scene stood it, or an area the request does not drive
        to; two robots each parked where the other must go would otherwise wait for each
        other); a busy one is waited for until one of its motions has ended (its hyper-arc
        takes it elsewhere, mostly with its first drive), ``MOVE_WAIT_S`` in all. The time
        spent so is the answer's ``waited_s``; the whole attempt's, its ``wall_s``."""
        robot = self._robot(request.actions)
        with self._locks[robot]:
            started = time.monotonic()
            result, waited = self._attempt(request), 0.0
            deadline = time.monotonic() + MOVE_WAIT_S
            for _ in range(OUT_OF_THE_WAY_TRIES):
                if result.reason is not FailureReason.NO_ROOM or robot not in self.cores:
                    break
                waits_for = [r for r in self.cores[robot].in_the_way if r in self.cores]
                began = time.monotonic()
                out = bool(waits_for) and all(
                    self._out_of_the_way(r, request, deadline) for r in waits_for)
                waited += time.monotonic() - began
                if not out:
                    break
                result = self._attempt(request)
            if waited >= 0.001:  # ms: not the checks that found nobody to wait for
                result = msgspec.structs.replace(result, waited_s=result.waited_s + waited)
            return msgspec.structs.replace(result, wall_s=time.monotonic() - started)

    def _out_of_the_way(self, robot: str, request: ActionRequest, deadline: float) -> bool:
        """Whether ``robot`` got out of ``request``'s way before ``deadline`` (of
        ``time.monotonic``): drove off once idle (``way``: to its start, or an area
        ``request`` does not drive to), or ended a motion while busy. Busy, it is looked at
        again every ``IDLE_POLL_S``: a robot whose hyper-arcs fail before they move (out of
        reach, one after the other) never ends a motion, and its lane is free between them
        (habitat2 at six samples: the other robot waited 15 s for it, again and again)."""
        lock = self._locks[robot]
        while not lock.acquire(blocking=False):  # busy: its hyper-arc takes it elsewhere
            left = deadline - time.monotonic()
            if self._space is None or left <= 0:
                return False
            if self._space.wait_moved(robot, self._space.moves(robot), min(left, IDLE_POLL_S)):
                return True
        try:
            made = self.cores[robot].make_way(request.request_id, [
                a.params["to"] for a in request.actions if a.kind is ActionKind.NAVIGATE])
        except (DeadlineExceeded, RequestRejected) as exc:
            _log.warning("%s could not make way for %s: %s", robot, request.request_id, exc)
            return False
        finally:
            lock.release()
        _log.info("%s made way for %s: %s %s", robot, request.request_id, made.outcome.value,
                  made.detail)
        return made.outcome is Outcome.SUCCEEDED

    @contextlib.contextmanager
    def _all_robots(self) -> Iterator[None]:
        """Every robot's lock, in the scene's order (so two holders never deadlock)."""
        with contextlib.ExitStack() as stack:
            for lock in self._locks.values():
                stack.enter_context(lock)
            yield

    def safe_stop(self, request: SafeStopRequest) -> SafeStopResult:
        """Every robot stops safely; the result holds what each agent holds after, and is
        the first that did not succeed, if one did not."""
        with self._all_robots():
            results = []
            for core in self.cores.values():
                try:
                    results.append(core.safe_stop(request))
                except DeadlineExceeded as exc:
                    results.append(SafeStopResult(request.request_id, Outcome.FAILED,
                                                  detail=str(exc)))
            held = {agent: oid for r in results for agent, oid in r.held.items()}
            worst = next((r for r in results if r.outcome is not Outcome.SUCCEEDED),
                         results[0])
            return msgspec.structs.replace(worst, held=held)

    def verify(self, request: VerifyRequest) -> GoalVerification:
        """The first robot looks at the goal, every robot's lane held: an area another
        robot stands in through that one's camera; another robot standing where the first
        must drive to look makes way (``make_way``)."""
        with self._all_robots():
            try:
                return self.tmpi.verify(request, self._make_room, {
                    r: core for r, core in self.cores.items() if r != self._first})
            except DeadlineExceeded as exc:
                return GoalVerification(request.request_id, Outcome.FAILED,
                                        detail=f"a peer did not answer: {exc}")

    def _make_room(self, robots: Sequence[str], request_id: str, avoid: Sequence[str]) -> bool:
        """Whether ``robots`` (idle: their lanes are held) all drove out of the way of
        request ``request_id``, whose drives go to ``avoid``."""
        others = [r for r in robots if r in self.cores and r != self._first]
        return bool(others) and all(
            self.cores[r].make_way(request_id, avoid).outcome is Outcome.SUCCEEDED
            for r in others)

    def _attempt(self, request: ActionRequest) -> ActionResult:
        if self.rules is not None:
            refused = self.rules.refusal(request.graph_sha256, request.hyperarc,
                                         request.actions)
            if refused is not None:
                return ActionResult(request.request_id, Outcome.REJECTED,
                                    FailureReason.INVALID_REQUEST,
                                    detail=f"outside the approved graph: {refused}")
        robot = self._robot(request.actions)
        alike = self._alike_of(robot, request.actions)
        hints = [msgspec.structs.replace(n, actions=self._as_parts_name(n.actions))
                 for n in request.next if self._robot(n.actions) == robot]
        request = msgspec.structs.replace(request, next=hints,
                                          actions=self._as_parts_name(request.actions))
        try:
            same = self._same_as(robot, request.actions)
            with self._verdicts_lock:
                known = self._out_of_reach.get(same) if same is not None else None
            if known is not None and known.robot != robot:
                self.shared_verdicts += 1
                found = known.result
                return ActionResult(request.request_id, found.outcome, found.reason,
                                    found.failed_action, f"as for {found.request_id}, on a "
                                    f"robot alike: {found.detail}", alike=alike)
            result = self.cores[robot].attempt(request)
            if (same is not None and result.reason is FailureReason.NO_IK
                    and not names_a_robot(result.detail, self.cores)
                    and not self.cores[robot].crowded):
                with self._verdicts_lock:
                    self._out_of_reach[same] = _Verdict(robot, result)
                return msgspec.structs.replace(result, alike=alike)
            return result
        except DeadlineExceeded as exc:
            return ActionResult(request.request_id, Outcome.FAILED, FailureReason.TIMEOUT,
                                detail=str(exc))
        except RequestRejected as exc:  # a peer refused what this asked (a bug here)
            return ActionResult(request.request_id, Outcome.FAILED, exc.reason,
                                detail=str(exc))

    def _alike_of(self, robot: str, actions: Sequence[Action]) -> list[Alike]:
        """The other robots of ``robot``'s robot file, each with its agents of the same
        parts as ``actions``' (the graph's names): for whom a verdict shared by
        ``_same_as`` holds as well."""
        twins: list[Alike] = []
        for other in self.cores if robot in self._alike else ():
            if other == robot or self._alike.get(other) != self._alike[robot]:
                continue
            parts = {self._own.get(g, g): g for g, r in self._robot_of.items() if r == other}
            agents = {a.agent: parts.get(self._own.get(a.agent, a.agent), "")
                      for a in actions if a.agent in self._robot_of}
            if all(agents.values()):
                twins.append(Alike(other, agents))
        return twins

    def _same_as(self, robot: str, actions: Sequence[Action]) -> tuple[object, ...] | None:
        """What decides whether ``actions`` are out of reach of ``robot``: its robot file,
        the actions as its own agents name them, and every object and fact of the KB (None:
        one robot, nothing to share). A robot alike (the same robot file) asked the same in
        the same world finds the same: no collision-free IK where the same arm reaches
        from the same area's base poses (a sample behind its container, for either PR2),
        so the second is answered at once, not searched again. Only a ``no_ik`` found with
        no other robot in it is shared (none named, none standing on a base pose the drives
        weighed): a robot in the way is not there for the other."""
        if len(self.cores) < 2 or robot not in self._alike:
            return None
        snapshot = self.cores[robot].kb.snapshot()
        world = (tuple(sorted((o.object_id, msgspec.json.encode(o.pose))
                              for o in snapshot.objects)),
                 tuple(sorted((f.predicate, *f.args) for f in snapshot.facts)))
        named = tuple((str(a.kind), self._own.get(a.agent, a.agent),
                       tuple(sorted(a.params.items()))) for a in actions)
        return self._alike[robot], named, world


def run(config: TmpNodeConfig, transport: TransportConfig, stop: threading.Event,
        start_timeout_s: float = 180.0,
        ready: Callable[[TmpInterfaceService], None] | None = None) -> None:
    task = config.load()
    rules = GraphRules(task.graph, task.params, config.approval, scene=task.scene_file)
    with Node(transport, name=SERVICE) as node:
        if not node.wait_for(config.needs(), start_timeout_s, stop):
            return
        ids = _Ids(SERVICE)
        kb = KbClient(node, ids)
        devices = DeviceClient(node) if config.devices() else None
        cores: dict[str, TmpInterface] = {}
        try:
            for robot in task.robots_acting():
                cores[robot.id] = _core(node, ids, config, robot, kb, devices,
                                        first=not cores)
            reservations = None
            if len(cores) > 1:  # one world: each robot moves only in space it claimed
                reservations = Reservations()
                for rid, core in cores.items():
                    core.share_space(reservations, {other: cores[other].standing_boxes
                                                    for other in cores if other != rid})
            service = TmpInterfaceService(
                cores, {a: task.robot_of(a).id for a in config.moving_agents()}, rules,
                {a: BASE_AGENT for a in config.moving_agents()
                 if a != BASE_AGENT and task.robot_agent(a) == BASE_AGENT},
                alike={r: next(o.id for o in task.scene.robots
                               if o.model == task.robot_named(r).model) for r in cores},
                own_agents={a: task.robot_agent(a) for a in config.moving_agents()},
                space=reservations)
            node.serve(keys.ACTION, service.attempt, lanes=service.lane)
            node.serve(keys.SAFE_STOP, service.safe_stop)
            node.serve(keys.VERIFY, service.verify)
            node.declare_alive(SERVICE, parameters={**task.params, "seed": config.tmp.seed})
            if ready is not None:
                ready(service)
            stop.wait()
        finally:
            for core in cores.values():
                core.close()


def _core(node: Node, ids: _Ids, config: TmpNodeConfig, robot: SceneRobot, kb: KbClient,
          devices: DeviceClient | None, first: bool) -> TmpInterface:
    """The interface of one robot: its agents' planners, its driver, its camera, its
    journal (the first robot's is ``JOURNAL``, another's carries its id), its measured
    joints in the KB and a first look."""
    task = config.load()
    rid = robot.id
    agents = [a for a in config.moving_agents() if task.robot_of(a).id == rid]
    # The part names the arms as the graph does (its bound model) and the base "base", as
    # the robot does: the service renames a graph's other name for it (``base_names``).
    core = {a: BASE_AGENT if task.robot_agent(a) == BASE_AGENT else a for a in agents}
    own = {core[a]: task.robot_agent(a) for a in agents}
    look = Look(node, ids, rid)
    driver = RobotClient(node, ids, rid, own)
    kb.update(KbUpdate(request_id=ids("init"), source=SERVICE,
                       robots={rid: driver.measured_state()}))
    look()
    planners = {core[a]: PlannerClient(node, rid, core[a], own[core[a]]) for a in agents}
    journal = state_file(None, JOURNAL if first else f"{SERVICE}.{rid}.journal.json")
    return TmpInterface(kb, planners, driver, config.tmp, model=task.model_of(rid),
                        pose=robot.pose, robot_id=rid, layout=rod_layout(task.scene.objects),
                        scene=task.scene, devices=devices, after_execution=look,
                        journal=None if journal is None else ActionJournal(journal))


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_task_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="seed of IK restarts and planners")
    parser.add_argument("--plan-ahead", choices=get_args(PlanAhead), default="next",
                        help="hyperarc: send a hyper-arc's first-choice motions to the "
                        "planners before deciding in order; next (the default): and plan the "
                        "hyper-arcs the Task Planner names next while the robot executes; "
                        "off: ask each motion when reached. The decisions are the same")
    parser.add_argument("--approval", choices=("required", "unapproved"), default="required",
                        help="required (the default): act only on hyper-arcs of the task's "
                        "graph as an approval in graphs/approvals.json has it, and refuse to "
                        "start otherwise; unapproved: of the graph file as it is "
                        "(development)")


def _configure(args: argparse.Namespace) -> TmpNodeConfig:
    return TmpNodeConfig(**task_choice(args), approval=args.approval,
                         tmp=TmpConfig(seed=args.seed, plan_ahead=args.plan_ahead))


PROGRAM = Program(
    SERVICE, "The TMP Interface: grounds, plans and executes hyper-arcs.", _arguments,
    _configure, lambda config, transport, stop, ready: run(config, transport, stop,
                                                          ready=ready),
    lambda config, service: f"{config.task} {dict(config.load().params)} "
                            f"seed={config.tmp.seed}")
