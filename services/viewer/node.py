"""The viewer service: the mission drawn for people, live in Foxglove and in the recording.

- Reads (an observer, like the recorder): each robot's ``keys.JOINT_STATES`` and camera
  frames, ``keys.KB_SNAPSHOT``, each agent's ``keys.PLAN`` requests and replies,
  ``keys.PLANNER_STATUS`` and the operator decisions. Every robot of the scene is drawn in
  frames of its own (of several, ``ROBOT/LINK``). It only subscribes: no service waits for
  it, so it costs the mission nothing but the machine's cycles, and its absence or crash
  changes nothing.
- Calls: ``keys.TRUTH`` after each executed trajectory (evaluation only; at most one in
  flight), for the ground truth drawn beside the belief.
- Publishes (``draw.py``): ``keys.VIEW_ROBOT`` once, then ``keys.VIEW_TF``,
  ``keys.VIEW_BELIEF``, ``keys.VIEW_TRUTH``, ``keys.VIEW_MOTIONS``, ``keys.VIEW_NETWORK``.
  They are recorded like every message, with Foxglove's well-known schema names, so a
  recording opened in Foxglove draws the scene as it was.
- Serves Foxglove's WebSocket protocol on loopback (``foxglove-sdk``): those channels and
  the status, decision and camera topics as they travel; a client that subscribes late gets
  the latest message of each (the protocol does not keep them).
- Liveliness: ``eaog/alive/viewer``.

    eaog service viewer --task hanoi --port 8765
"""

from __future__ import annotations

import argparse
import itertools
import os
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import msgspec

from eaog.graphs.scene_model import SceneRobot
from eaog.graphs.task import TaskChoice, add_task_arguments, task_choice
from eaog.protocol import codec, keys
from eaog.protocol.keys import Channel
from eaog.protocol.messages import (
    AgentKind,
    CompressedImage,
    DecisionTaken,
    JointStates,
    KbSnapshot,
    PendingDecision,
    PlannerStatus,
    PlanRequest,
    PlanResult,
    SceneUpdate,
    Stamp,
    TruthRequest,
)
from eaog.services.program import Program
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig
from eaog.services.viewer.draw import (
    Kinematics,
    NetworkView,
    motion_entity,
    network_image,
    objects_update,
    robot_model,
    undrawable,
)

SERVICE: Final = "viewer"
#: Foxglove's own default port (its "Open connection" dialog proposes ws://localhost:8765).
DEFAULT_PORT: Final = 8765
LOOPBACK: Final = ("127.0.0.1", "::1", "localhost")
#: Plan requests remembered until their reply comes (the oldest forgotten beyond this).
_PENDING_PLANS: Final = 512
#: The network image is drawn at most this often (s).
NETWORK_EVERY_S: Final = 0.5
#: The viewer's CPU priority (``nice``): it draws with what the mission leaves of the
#: machine (measured: ``eaog bench viewer``).
NICE: Final = 10


class ViewerConfig(TaskChoice, frozen=True, kw_only=True, forbid_unknown_fields=True):
    host: str = "127.0.0.1"
    #: 0: any free port (printed at start).
    port: int = DEFAULT_PORT
    #: Serve the live WebSocket (False: only publish the channels the recorder records).
    live: bool = True
    nice: int = NICE

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.host not in LOOPBACK:
            raise ValueError(f"--host {self.host}: the viewer serves loopback only "
                             f"({', '.join(LOOPBACK)}); reach it from elsewhere through an SSH "
                             "tunnel")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"--port {self.port} is not a TCP port")


class Live:
    """Foxglove's WebSocket server with one channel per key, fed the bytes the stack carries;
    a late subscriber is sent the latest message of its channel."""

    def __init__(self, host: str, port: int, channels: Mapping[str, Channel[Any]]) -> None:
        """``channels``: each key it shows and the channel of its messages."""
        import foxglove
        from foxglove.websocket import ServerListener

        self._channels: dict[str, Any] = {}
        self._latest: dict[str, bytes] = {}
        self._lock = threading.Lock()
        for key, channel in channels.items():
            schema = foxglove.Schema(name=codec.schema_name(channel.message),
                                     encoding="jsonschema",
                                     data=msgspec.json.encode(codec.json_schema(
                                         channel.message)))
            self._channels[key] = foxglove.Channel(key, schema=schema,
                                                   message_encoding="json")
        live = self

        class Listener(ServerListener):
            def on_subscribe(self, client: Any, channel: Any) -> None:
                with live._lock:
                    latest = live._latest.get(channel.topic)
                if latest is not None:
                    live._channels[channel.topic].log(latest, log_time=time.time_ns())

        self.server = foxglove.start_server(name="eaog", host=host, port=port,
                                            server_listener=Listener())
        self.port: int = self.server.port

    def log(self, key: str, payload: bytes) -> None:
        channel = self._channels.get(key)
        if channel is None:
            return
        with self._lock:
            self._latest[key] = payload
        channel.log(payload, log_time=time.time_ns())

    def close(self) -> None:
        self.server.stop()


class Viewer:
    """Turns what the stack says into what people see (see the module docstring)."""

    def __init__(self, node: Node, live: Live | None, robots: Sequence[SceneRobot]) -> None:
        """``robots``: the scene's, each its model standing at its pose, drawn in its own
        frames (of several, each link's frame named ``ROBOT/LINK``)."""
        self._node = node
        #: The first robot's id (its frames' ground truth is asked for).
        self.robot = robots[0].id
        self._live = live
        prefix = len(robots) > 1
        self._bodies = {r.id: _Body(Kinematics(r.model, r.pose, f"{r.id}/" if prefix else ""))
                        for r in robots}
        self._lock = threading.Lock()  # one pybullet client, many subscriber threads
        self._plans: OrderedDict[str, PlanRequest] = OrderedDict()
        self._network = NetworkView()
        self._truth_busy = threading.Event()
        self._truth_again = threading.Event()
        self._ids = f"{SERVICE}-{secrets.token_hex(8)}"
        self._count = itertools.count()
        now = _now()
        self._robot = SceneUpdate(deletions=[], entities=[
            e for b in self._bodies.values()
            for e in robot_model(now, b.kinematics.model, b.kinematics.prefix).entities])
        self._believed: list[Any] = []
        self._truth: list[Any] = []
        self._drawn_at = 0.0
        self._draw_due = threading.Event()
        self._activity = threading.Lock()
        self._running = 0
        self._handled = 0
        self._followed: list[str] = []  # the keys subscribed to
        self._last_done = time.monotonic()

    def close(self) -> None:
        for body in self._bodies.values():
            body.kinematics.close()

    def follow(self, channel: Channel[Any], handler: Callable[[Any], None],
               **fields: str) -> None:
        """Subscribe ``handler`` to ``channel``, counted while it runs and once done (see
        :meth:`settle`): every subscription of the viewer is one."""
        self._followed.append(channel.key(**fields))

        def run(message: Any) -> None:
            with self._activity:
                self._running += 1
            try:
                handler(message)
            finally:
                with self._activity:
                    self._running -= 1
                    self._handled += 1
                    self._last_done = time.monotonic()
        self._node.subscribe(channel, run, **fields)

    def settle(self, quiet_s: float = 0.1, bound_s: float = 10.0) -> None:
        """Return once every message received is drawn and nothing came for ``quiet_s`` (or
        after ``bound_s``): the viewer draws after the fact, at a low priority, so its count
        of sends waits for the drawings of the mission's last messages."""
        end = time.monotonic() + bound_s
        while time.monotonic() < end:
            counters = self._node.counters()
            received = (sum(counters.received.get(key, 0) for key in self._followed)
                        - counters.backlog_drops - counters.decode_errors
                        - counters.rejected_replies_seen)  # never handled
            with self._activity:
                idle = (self._running == 0 and not self._truth_busy.is_set()
                        and not self._draw_due.is_set() and self._handled >= received
                        and time.monotonic() - self._last_done >= quiet_s)
            if idle:
                return
            time.sleep(0.02)

    def _publish(self, topic: keys.Topic[Any], message: msgspec.Struct) -> None:
        self._node.publish(topic, message)
        if self._live is not None:
            self._live.log(topic.template, codec.encode(message))

    def start(self) -> None:
        self._publish(keys.VIEW_ROBOT, self._robot)

    def forward(self, channel: Channel[Any]) -> Callable[[Any], None]:
        """Pass a topic on to the live view as it travels (status, decisions, camera)."""
        def on(message: Any) -> None:
            if self._live is not None:
                self._live.log(channel.template, codec.encode(message))
        return on

    def joints_of(self, robot: str) -> Callable[[JointStates], None]:
        """The handler of ``robot``'s joint states."""
        def on_joints(joints: JointStates) -> None:
            self._joints(robot, joints.names, joints.positions, joints.stamp)
        return on_joints

    def on_snapshot(self, snapshot: KbSnapshot) -> None:
        """A KB revision: the robots as the KB has them, and the objects if they moved (most
        revisions only confirm them: perception's deadband)."""
        for rid, measured in snapshot.robots.items():
            if rid in self._bodies and measured.joint_names:
                self._joints(rid, measured.joint_names, measured.joint_positions,
                             snapshot.stamp)
        if snapshot.objects != self._believed:
            self._believed = list(snapshot.objects)
            self._publish(keys.VIEW_BELIEF, objects_update(snapshot.stamp, snapshot.objects,
                                                           truth=False))

    def look_of(self, robot: str) -> Callable[[CompressedImage], None]:
        """The handler of ``robot``'s camera frames (perception looks after every
        hyper-arc): the truth asked for, and the frame passed on to the live view."""
        def on_look(image: CompressedImage) -> None:
            if self._live is not None:
                self._live.log(keys.CAMERA_IMAGE.key(robot=robot), codec.encode(image))
            self._ask_truth()
        return on_look

    def _joints(self, robot: str, names: list[str], positions: list[float],
                stamp: Stamp) -> None:
        body = self._bodies[robot]
        joints = dict(zip(names, positions, strict=True))
        with self._lock:
            if joints.items() <= body.posed.items():
                return  # nothing moved since the last frames sent
            body.posed.update(joints)
            body.kinematics.set(names, positions)
            transforms = body.kinematics.transforms(stamp)
        self._publish(keys.VIEW_TF, transforms)

    def on_plan_request(self, request: PlanRequest) -> None:
        with self._lock:
            self._plans[request.request_id] = request
            while len(self._plans) > _PENDING_PLANS:
                self._plans.popitem(last=False)

    def plans_of(self, robot: str) -> Callable[[PlanResult], None]:
        """The handler of ``robot``'s planners' results: each motion drawn as that robot's
        tool would sweep it."""
        kinematics = self._bodies[robot].kinematics

        def on_plan_result(result: PlanResult) -> None:
            with self._lock:
                request = self._plans.pop(result.request_id, None)
                if request is None or undrawable(request, result,
                                                 kinematics.model) is not None:
                    return
                entity = motion_entity(_now(), request, result, kinematics)
            self._publish(keys.VIEW_MOTIONS, SceneUpdate(deletions=[], entities=[entity]))
        return on_plan_result

    def on_status(self, status: PlannerStatus) -> None:
        self._network.add(status)
        self._draw_network()
        if self._live is not None:
            self._live.log(keys.PLANNER_STATUS.template, codec.encode(status))

    def on_pending(self, pending: PendingDecision) -> None:
        self.forward(keys.PENDING_DECISION)(pending)
        text = f"{pending.kind.value} {pending.proposal} ({pending.decision_id})"
        if self._network.pending != text:
            self._network.pending = text
            self._draw_network()

    def on_taken(self, taken: DecisionTaken) -> None:
        self.forward(keys.DECISION_TAKEN)(taken)
        self._network.pending = ""
        self._draw_network()

    def _draw_network(self) -> None:
        """Draw the network at most every ``NETWORK_EVERY_S`` (a mission decides faster than
        a person reads): a change within that is drawn once it is over, with what came."""
        if time.monotonic() - self._drawn_at < NETWORK_EVERY_S:
            if not self._draw_due.is_set():
                self._draw_due.set()
                timer = threading.Timer(NETWORK_EVERY_S, self._draw_late)
                timer.daemon = True  # never what keeps the process from its exit
                timer.start()
            return
        self._drawn_at = time.monotonic()
        image: CompressedImage = network_image(_now(), self._network)
        self._publish(keys.VIEW_NETWORK, image)

    def _draw_late(self) -> None:
        with self._activity:
            self._running += 1
        try:
            self._draw_due.clear()
            self._drawn_at = 0.0
            self._draw_network()
        except Exception:  # the node closed at the end: nothing left to draw for
            pass
        finally:
            with self._activity:
                self._running -= 1
                self._last_done = time.monotonic()

    def _ask_truth(self) -> None:
        """Ground truth after an execution: one call at a time, the last one asked again
        when executions came while it was out (it says where things are now)."""
        if self._truth_busy.is_set():
            self._truth_again.set()
            return
        self._truth_busy.set()
        threading.Thread(target=self._truth_loop, name="viewer:truth", daemon=True).start()

    def _truth_loop(self) -> None:
        try:
            while True:
                self._truth_again.clear()
                try:
                    truth = self._node.call(keys.TRUTH, TruthRequest(
                        f"{self._ids}/t{next(self._count)}"), robot=self.robot)
                except DeadlineExceeded:
                    return
                except Exception:  # the node closing under us at the end
                    return
                if truth.objects != self._truth:
                    self._truth = list(truth.objects)
                    self._publish(keys.VIEW_TRUTH, objects_update(truth.stamp, truth.objects,
                                                                  truth=True))
                if not self._truth_again.is_set():
                    return
        finally:
            self._truth_busy.clear()


@dataclass
class _Body:
    """One robot as drawn: its kinematics, and the joints its frames were last sent at."""

    kinematics: Kinematics
    posed: dict[str, float] = field(default_factory=dict)


def _now() -> Stamp:
    return Stamp.from_ns(time.time_ns())


#: What the live view passes on as it travels, besides the viewer's own channels.
FORWARDED: Final = (keys.PLANNER_STATUS, keys.PENDING_DECISION, keys.DECISION_TAKEN,
                    keys.CAMERA_IMAGE, keys.MISSION_GRAPH)
OWN: Final = (keys.VIEW_ROBOT, keys.VIEW_TF, keys.VIEW_BELIEF, keys.VIEW_TRUTH,
              keys.VIEW_MOTIONS, keys.VIEW_NETWORK)


def run(config: ViewerConfig, transport: TransportConfig, stop: threading.Event,
        ready: Callable[[Viewer], None] | None = None) -> None:
    if config.nice and threading.current_thread() is threading.main_thread():
        os.nice(config.nice)  # a process of its own (not a composed run's thread)
    task = config.load()
    agents = task.agents_of(AgentKind.ARM, AgentKind.BASE)
    robots = task.scene.robots
    shown = {c.key(**{"robot": r.id}) if c.fields else c.key(): c
             for c in (*OWN, *FORWARDED) for r in robots}
    live = Live(config.host, config.port, shown) if config.live else None
    try:
        with Node(transport, name=SERVICE) as node:
            viewer = Viewer(node, live, robots)
            try:
                follow = viewer.follow
                for r in robots:
                    follow(keys.JOINT_STATES, viewer.joints_of(r.id), robot=r.id)
                    follow(keys.CAMERA_IMAGE, viewer.look_of(r.id), robot=r.id)
                follow(keys.KB_SNAPSHOT, viewer.on_snapshot)
                for agent in agents:
                    rid = task.robot_of(agent).id
                    key = {"robot": rid, "agent": task.robot_agent(agent)}
                    follow(keys.PLAN.requests, viewer.on_plan_request, **key)
                    follow(keys.PLAN.replies, viewer.plans_of(rid), **key)
                follow(keys.PLANNER_STATUS, viewer.on_status)
                follow(keys.PENDING_DECISION, viewer.on_pending)
                follow(keys.DECISION_TAKEN, viewer.on_taken)
                follow(keys.MISSION_GRAPH, viewer.forward(keys.MISSION_GRAPH))
                viewer.start()
                url = f"ws://{config.host}:{live.port}" if live is not None else "off"
                if live is not None:
                    print(f"eaog viewer: Foxglove live view at {url} (Open connection -> "
                          "Foxglove WebSocket)", flush=True)
                node.declare_alive(SERVICE, detail=url, settle=viewer.settle)
                if ready is not None:
                    ready(viewer)
                stop.wait()
                sent = node.counters().sent
                print("eaog viewer: sent " + ", ".join(f"{k} {v}" for k, v in sorted(sent.items())),
                      flush=True)
            finally:
                viewer.close()
    finally:
        if live is not None:
            live.close()


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_task_arguments(parser)
    parser.add_argument("--host", default="127.0.0.1",
                        help="the loopback address the live WebSocket binds (loopback only)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help="the live WebSocket's port (0: any free one, printed)")
    parser.add_argument("--live", choices=("on", "off"), default="off",
                        help="serve the live Foxglove WebSocket (on), or only publish the view "
                        "channels the recorder keeps (off, the default): Foxglove's protocol "
                        "has no authentication, so every user of the machine could watch a "
                        "live view, the ground truth and the camera included")
    parser.add_argument("--nice", type=int, default=NICE, choices=range(20), metavar="0-19",
                        help="CPU priority given up (the viewer draws with what the mission "
                        "leaves)")


def _configure(args: argparse.Namespace) -> ViewerConfig:
    return ViewerConfig(**task_choice(args), host=args.host, port=args.port,
                        live=args.live == "on", nice=args.nice)


PROGRAM = Program(
    SERVICE, "The viewer: the mission drawn for Foxglove, live and in the recording.",
    _arguments, _configure, lambda config, transport, stop, ready: run(config, transport,
                                                                        stop, ready=ready),
    lambda config, viewer: f"{config.task}, live "
    + (f"ws://{config.host}:{config.port}" if config.live else "off"))
