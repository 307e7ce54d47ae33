"""The key-expression table: the one place that says which key carries which message.

Every entry is a typed object, and callers pass the object, never a name: mypy then checks
that ``node.call(PLAN, request, agent=...)`` sends a ``PlanRequest`` and returns a
``PlanResult``. Three kinds of entries:

- :class:`Topic` — pub/sub: one message type, one publishing service.
- :class:`Rpc` — request/reply, carried as a *pair of pub/sub channels* (``…/req`` and
  ``…/rep``) rather than as Zenoh queries, because a Zenoh query and its reply are invisible
  to a subscriber on ``eaog/**``; as samples, the recorder sees every request and every reply.
  The entry carries its deadline policy and who calls it.
- :class:`Liveliness` — a token per service (``eaog/alive/{service}``), never a sample.

A :class:`Channel` is one concrete template with one message type (a topic, or either half of
an Rpc): what a subscriber receives and what the recorder files a sample under.
"""

from __future__ import annotations

import enum
import re
import string
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import msgspec

from eaog.protocol import messages as m

ROOT = "eaog"
#: Every key the stack uses (what the recorder subscribes to).
EVERYTHING = f"{ROOT}/**"
#: What an operator's console hears: all the Task Planner says (``eaog/tp/...``), and every
#: hyper-arc request and its answer (``ACTION``'s keys).
CONSOLE_HEARS = (f"{ROOT}/tp/**", f"{ROOT}/tmpi/action/**")

M = TypeVar("M", bound=msgspec.Struct)
Q = TypeVar("Q", bound=msgspec.Struct)
R = TypeVar("R", bound=msgspec.Struct)

_SEGMENT = re.compile(r"^[A-Za-z0-9_.-]+$")
#: A robot's id (a scene's ``[[robot]] id``, the ``{robot}`` of a key): letters, digits and
#: ``-``, no ``_`` nor ``.``, because identities join it to an agent's name
#: (``motion_planner_{robot}_{agent}``: ``motion_planner_pr2_right_arm``) and must read back
#: as one robot and one agent.
ROBOT_ID = re.compile(r"^[A-Za-z0-9-]+$")
#: What each placeholder of a key or an identity matches (any other: one key segment).
FIELD_PATTERNS = {"robot": ROBOT_ID.pattern[1:-1]}


class Pattern(enum.StrEnum):
    PUBSUB = "pubsub"
    REQUEST = "request"
    REPLY = "reply"


class CallPolicy(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How long one kind of request may take, and how often it is re-sent (same id) inside
    that time: an attempt lasts ``deadline_s / (retries + 1)``."""

    deadline_s: float
    retries: int = 2
    #: The call ends before its deadline once the callee's liveliness token has been gone
    #: this long (a callee that died and is not coming back): a restart takes seconds, a
    #: hung process is restarted by the supervisor within its lease plus a few seconds.
    gone_s: float = 60.0

    def __post_init__(self) -> None:
        if not self.deadline_s > 0 or self.retries < 0 or not self.gone_s > 0:
            raise ValueError(f"need deadline_s > 0, retries >= 0 and gone_s > 0, got "
                             f"{self.deadline_s}, {self.retries}, {self.gone_s}")


def _fields(template: str) -> tuple[str, ...]:
    return tuple(f for _, f, _, _ in string.Formatter().parse(template) if f)


def _build(name: str, template: str, fields: dict[str, str]) -> str:
    wanted = _fields(template)
    if set(wanted) != fields.keys():
        raise ValueError(f"key {name!r} takes {wanted}, got {tuple(sorted(fields))}")
    for f, value in fields.items():
        if not _SEGMENT.match(value):
            raise ValueError(f"key {name!r}: {f}={value!r} is not a plain key segment")
        if f == "robot" and not ROBOT_ID.match(value):
            raise ValueError(f"key {name!r}: robot={value!r} is not a robot id (letters, "
                             f"digits and '-')")
    return template.format(**fields)


#: Samples a publisher keeps per key for recovery, unless its channel says otherwise.
HISTORY = 128


@dataclass(frozen=True, eq=False)
class Channel(Generic[M]):
    """One key template and the one message type that travels on it."""

    name: str
    template: str
    message: type[M]
    pattern: Pattern
    #: The one service that publishes on the channel (a topic, a reply) or serves it (a
    #: request), by its liveliness name; a template over the key's fields.
    owner: str
    doc: str
    #: Congestion control DROP instead of BLOCK: for a periodic stream in which the next
    #: sample supersedes the last, and whose losses the recorder's account would then have
    #: to forgive. None is: everything back-pressures the sender rather than lose a sample
    #: the recorder must count. (Joint states were droppable, though they are sent once per
    #: executed trajectory: a stack's account came up one short in about 1 run in 6 with
    #: two stacks and their consoles at once, the missing sample always on
    #: ``eaog/robot/joint_states``, and not recovered from the history before the count.)
    droppable: bool = False
    #: How many of its latest samples a publisher of the channel keeps for a recorder that
    #: missed them (restarted, cut off with the router, or beyond a link that was down)
    #: to fetch again: 128, more than any channel carries in 30 s of a mission; 64 camera
    #: frames (~1.4 MB each with the image: ~90 MB), about 30 s of looking.
    history: int = HISTORY

    @property
    def fields(self) -> tuple[str, ...]:
        """The placeholders of the template, in order."""
        return _fields(self.template)

    def key(self, **fields: str) -> str:
        """The concrete key, refusing missing or extra fields and values that are not one
        plain key segment (``a/**`` would widen a subscription)."""
        return _build(self.name, self.template, fields)

    def owner_of(self, **fields: str) -> str:
        return self.owner.format(**{f: fields.get(f, "") for f in _fields(self.owner)})

    def wildcard(self) -> str:
        """The template with every placeholder replaced by ``*``: all keys it can produce."""
        return self.template.format(**{f: "*" for f in self.fields})

    def __repr__(self) -> str:
        return f"<{self.pattern} {self.template}: {self.message.__name__}>"


class Topic(Channel[M]):
    """A pub/sub channel (the only kind :meth:`Node.publish` accepts)."""

    def __init__(self, name: str, template: str, message: type[M], *, owner: str, doc: str,
                 droppable: bool = False, readers: tuple[str, ...] = (),
                 history: int = HISTORY) -> None:
        super().__init__(name, template, message, Pattern.PUBSUB, owner, doc, droppable,
                         history)
        #: The services that subscribe, besides the :data:`OBSERVERS` (who read every key):
        #: the router's access control lets no one else read it.
        object.__setattr__(self, "readers", readers)

    readers: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Rpc(Generic[Q, R]):
    """Request/reply: ``{template}/req`` carries ``request``, ``{template}/rep`` the reply
    with the same request id. ``deadline`` is the default policy of every call (a process's
    ``TransportConfig.deadlines`` may override it by ``name``)."""

    name: str
    template: str
    request: type[Q]
    reply: type[R]
    owner: str
    #: The only identities that may send a request (the router's access control is made
    #: from this); a template over the key's fields, like ``owner``.
    callers: tuple[str, ...]
    deadline: CallPolicy
    doc: str
    #: :attr:`Channel.history` of the replies (requests are small: they keep the default).
    history: int = HISTORY
    requests: Channel[Q] = field(init=False, repr=False)
    replies: Channel[R] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "requests", Channel(
            f"{self.name}_req", f"{self.template}/req", self.request, Pattern.REQUEST,
            self.owner, self.doc))
        object.__setattr__(self, "replies", Channel(
            f"{self.name}_rep", f"{self.template}/rep", self.reply, Pattern.REPLY,
            self.owner, f"the answer: {self.doc}", history=self.history))

    @property
    def fields(self) -> tuple[str, ...]:
        return _fields(self.template)

    def owner_of(self, **fields: str) -> str:
        return self.requests.owner_of(**fields)

    def __repr__(self) -> str:
        return f"<rpc {self.template}: {self.request.__name__} -> {self.reply.__name__}>"


@dataclass(frozen=True, eq=False)
class Liveliness:
    """A liveliness token per service: present while the service is up and ready."""

    name: str
    template: str
    doc: str

    def key(self, **fields: str) -> str:
        return _build(self.name, self.template, fields)

    def wildcard(self) -> str:
        return self.template.format(**{f: "*" for f in _fields(self.template)})


#: The identity of the operator's tools (``eaog run``, ``eaog stats``...): not a service, it
#: holds no key of its own, it asks.
OPERATOR = "operator"
#: The supervisor's identity: it only watches liveliness tokens.
SUPERVISOR = "supervisor"
#: The operator console's (``services/console``): a stack service that shows the mission
#: on a web page and sends the operator's verdicts. Its own identity rather than the
#: operator's, because a process that answers a browser should hold no more than it needs:
#: it may decide, and cannot start a mission, ask the simulator or run a device.
CONSOLE = "console"
#: Identities that may read every key (never publish on one they do not own): the recorder,
#: which must record everything, the operator and the console, who watch the mission (and,
#: like the recorder, fetch what they missed from the publishers' histories), and the
#: viewer, which draws it for people.
OBSERVERS = ("recorder", OPERATOR, CONSOLE, "viewer")


def _s(seconds: float, retries: int) -> CallPolicy:
    return CallPolicy(deadline_s=seconds, retries=retries)


# Deadlines: each attempt must outlast one round trip plus the work (at 1 s one-way delay a
# round trip is 2 s): planning is capped at 5 s a request by the TMP Interface, so a plan
# attempt of 10 s holds; attempts are short enough that a restarted service (a motion planner
# back after ~5 s) is asked again soon.

# --- perception and the knowledge base ------------------------------------------------------
PERCEIVE: Rpc[m.PerceiveRequest, m.PerceiveResult] = Rpc(
    "perceive", "eaog/perception/perceive", m.PerceiveRequest, m.PerceiveResult,
    owner="perception", callers=("tmp_interface",), deadline=_s(60.0, 2),
    doc="look now: camera frame, detections, into the KB; answered once the KB has them")
KB_DETECT: Rpc[m.Detections, m.KbDetectResult] = Rpc(
    "kb_detect", "eaog/kb/detect", m.Detections, m.KbDetectResult,
    owner="knowledge_base", callers=("perception",), deadline=_s(20.0, 3),
    doc="one frame's detections, through the KB's gate (which it accepted)")
KB_QUERY: Rpc[m.KbQuery, m.KbSnapshot] = Rpc(
    "kb_query", "eaog/kb/query", m.KbQuery, m.KbSnapshot,
    owner="knowledge_base",
    callers=("tmp_interface", "perception", "motion_planner_{agent}", "device_{agent}",
             OPERATOR),
    deadline=_s(20.0, 3), doc="a snapshot of the world model at or after a revision")
KB_UPDATE: Rpc[m.KbUpdate, m.KbUpdateResult] = Rpc(
    "kb_update", "eaog/kb/update", m.KbUpdate, m.KbUpdateResult,
    owner="knowledge_base", callers=("tmp_interface", "device_{agent}"), deadline=_s(20.0, 3),
    doc="compare-and-set change of facts and poses (applied or not, the new revision)")
KB_SNAPSHOT: Topic[m.KbSnapshot] = Topic(
    "kb_snapshot", "eaog/kb/snapshot", m.KbSnapshot, owner="knowledge_base",
    readers=("motion_planner_{agent}",), doc="the world model, published on every revision")

# --- the TMP Interface and the motion planners ----------------------------------------------
SAFE_STOP: Rpc[m.SafeStopRequest, m.SafeStopResult] = Rpc(
    "safe_stop", "eaog/tmpi/safe_stop", m.SafeStopRequest, m.SafeStopResult,
    owner="tmp_interface", callers=("task_planner",), deadline=_s(600.0, 3),
    doc="stop between hyper-arcs: keep what is held, bring the arms to their safe pose")
VERIFY: Rpc[m.VerifyRequest, m.GoalVerification] = Rpc(
    "verify", "eaog/tmpi/verify", m.VerifyRequest, m.GoalVerification,
    owner="tmp_interface", callers=("task_planner",), deadline=_s(600.0, 3),
    doc="the graph reached its goal: look at every goal of the scene again and check it")
ACTION: Rpc[m.ActionRequest, m.ActionResult] = Rpc(
    "action", "eaog/tmpi/action", m.ActionRequest, m.ActionResult,
    owner="tmp_interface", callers=("task_planner",), deadline=_s(1800.0, 5),
    doc="the actions of one hyper-arc, to ground, plan and execute (feasibility, outcome)")
PLAN: Rpc[m.PlanRequest, m.PlanResult] = Rpc(
    "plan", "eaog/mp/{robot}/{agent}/plan", m.PlanRequest, m.PlanResult,
    owner="motion_planner_{robot}_{agent}", callers=("tmp_interface",), deadline=_s(120.0, 11),
    doc="a motion planning problem for one agent (the trajectory, or why there is none)")

# --- the robots: one driver process per robot of the scene (``robot_{robot}``): its keys,
# identity and liveness are that robot's alone, so a dead or frozen driver stops only its
# robot's agents ------------------------------------------------------------------------------
EXECUTE: Rpc[m.ExecuteRequest, m.ExecuteAck] = Rpc(
    "execute", "eaog/robot/{robot}/{agent}/execute", m.ExecuteRequest, m.ExecuteAck,
    owner="robot_{robot}", callers=("tmp_interface",), deadline=_s(120.0, 5),
    doc="run a trajectory on the robot, at most once per request id")
CAMERA: Rpc[m.CameraRequest, m.CameraImage] = Rpc(
    "camera", "eaog/robot/{robot}/camera", m.CameraRequest, m.CameraImage,
    owner="robot_{robot}", callers=("perception",), deadline=_s(30.0, 2),
    doc="one head-camera RGB-D frame", history=64)
ROBOT_STATE: Rpc[m.RobotStateQuery, m.JointStates] = Rpc(
    "robot_state", "eaog/robot/{robot}/state", m.RobotStateQuery, m.JointStates,
    owner="robot_{robot}", callers=("tmp_interface",), deadline=_s(20.0, 3),
    doc="the measured joints")

# --- the simulated world (``world``): one for all robots, the physics a real deployment has
# instead. Each robot's driver moves and senses its own robot through it (a driver may ask
# only its robot's keys), and it answers the ground truth; no deciding service asks it. Its
# attempts are short beside the driver's: a restarted world is asked again well within them.
WORLD_EXECUTE: Rpc[m.ExecuteRequest, m.ExecuteAck] = Rpc(
    "world_execute", "eaog/world/{robot}/{agent}/execute", m.ExecuteRequest, m.ExecuteAck,
    owner="world", callers=("robot_{robot}",), deadline=_s(90.0, 8),
    doc="move the robot's agent along a trajectory in the world, at most once per request id")
WORLD_CAMERA: Rpc[m.CameraRequest, m.CameraImage] = Rpc(
    "world_camera", "eaog/world/{robot}/camera", m.CameraRequest, m.CameraImage,
    owner="world", callers=("robot_{robot}",), deadline=_s(20.0, 3),
    doc="render the robot's camera in the world", history=64)
WORLD_STATE: Rpc[m.RobotStateQuery, m.JointStates] = Rpc(
    "world_state", "eaog/world/{robot}/state", m.RobotStateQuery, m.JointStates,
    owner="world", callers=("robot_{robot}",), deadline=_s(15.0, 3),
    doc="the robot's joints in the world")
TRUTH: Rpc[m.TruthRequest, m.GroundTruth] = Rpc(
    "truth", "eaog/sim/{robot}/truth", m.TruthRequest, m.GroundTruth,
    owner="world", callers=(OPERATOR, "viewer"), deadline=_s(20.0, 3),
    doc="evaluation only: where the objects really were at a frame of the robot's camera "
    "(no deciding service)")
CAMERA_IMAGE: Topic[m.CompressedImage] = Topic(
    "camera_image", "eaog/robot/{robot}/camera/image", m.CompressedImage,
    owner="robot_{robot}",
    doc="each camera frame's colour image (PNG), for Foxglove's Image panel", history=64)
JOINT_STATES: Topic[m.JointStates] = Topic(
    "joint_states", "eaog/robot/{robot}/joint_states", m.JointStates, owner="robot_{robot}",
    doc="the robot's measured joint positions after every executed trajectory")

# --- the Task Planner -----------------------------------------------------------------------
# A mission's own bounds are the planner's (network depth, each hyper-arc's action
# deadline); a dead planner ends the call after gone_s, a restarted one resumes and is asked
# again at once. This deadline is the backstop of a run nobody watches: 6 h.
MISSION: Rpc[m.MissionRequest, m.MissionResult] = Rpc(
    "mission", "eaog/tp/mission", m.MissionRequest, m.MissionResult,
    owner="task_planner", callers=(OPERATOR,), deadline=_s(6 * 3600.0, 0),
    doc="run a task to its goal (the mission's report)")
PLANNER_STATUS: Topic[m.PlannerStatus] = Topic(
    "planner_status", "eaog/tp/status", m.PlannerStatus, owner="task_planner",
    doc="mission progress after every decision")
PENDING_DECISION: Topic[m.PendingDecision] = Topic(
    "pending_decision", "eaog/tp/decision/pending", m.PendingDecision, owner="task_planner",
    doc="a decision the planner waits for an operator to take (operator mode)")
DECISION_TAKEN: Topic[m.DecisionTaken] = Topic(
    "decision_taken", "eaog/tp/decision/taken", m.DecisionTaken, owner="task_planner",
    doc="how each pending decision ended: the operator's verdict or the timeout policy")
DECIDE: Rpc[m.OperatorDecision, m.DecisionAck] = Rpc(
    "decide", "eaog/tp/decide", m.OperatorDecision, m.DecisionAck,
    owner="task_planner", callers=(OPERATOR, CONSOLE), deadline=_s(20.0, 3),
    doc="an operator's verdict on a pending decision (taken, or why not)")
MISSION_GRAPH: Topic[m.MissionGraph] = Topic(
    "mission_graph", "eaog/tp/graph", m.MissionGraph, owner="task_planner",
    doc="the graph and scene a mission runs by, as they are, with their approval")

# --- the viewer: the mission drawn for people (Foxglove), live and in the recording -------
VIEW_ROBOT: Topic[m.SceneUpdate] = Topic(
    "view_robot", "eaog/view/robot", m.SceneUpdate, owner="viewer", history=2,
    doc="the PR2's meshes, one entity per link frame (published once: the frames move)")
VIEW_TF: Topic[m.FrameTransforms] = Topic(
    "view_tf", "eaog/view/tf", m.FrameTransforms, owner="viewer",
    doc="every PR2 link's frame in the world, after each executed trajectory")
VIEW_BELIEF: Topic[m.SceneUpdate] = Topic(
    "view_belief", "eaog/view/belief", m.SceneUpdate, owner="viewer",
    doc="every object where the knowledge base believes it is")
VIEW_TRUTH: Topic[m.SceneUpdate] = Topic(
    "view_truth", "eaog/view/truth", m.SceneUpdate, owner="viewer",
    doc="every object where the simulator has it (ground truth, drawn as wireframes)")
VIEW_MOTIONS: Topic[m.SceneUpdate] = Topic(
    "view_motions", "eaog/view/motions", m.SceneUpdate, owner="viewer",
    doc="each planned motion's gripper path, infeasible goals in red with their reason")
VIEW_NETWORK: Topic[m.CompressedImage] = Topic(
    "view_network", "eaog/view/network", m.CompressedImage, owner="viewer",
    doc="the graph network drawn after every decision (the hyper-arc being tried in bold)")

# --- devices ------------------------------------------------------------------------------
DEVICE: Rpc[m.DeviceRequest, m.DeviceAck] = Rpc(
    "device", "eaog/device/{agent}/cycle", m.DeviceRequest, m.DeviceAck,
    owner="device_{agent}", callers=("tmp_interface", OPERATOR), deadline=_s(20.0, 3),
    doc="start a device's cycle on what is inside it, or ask how it is doing")

# --- every service --------------------------------------------------------------------------
STATS: Rpc[m.StatsRequest, m.NodeStats] = Rpc(
    "stats", "eaog/stats/{service}", m.StatsRequest, m.NodeStats,
    owner="{service}", callers=(OPERATOR,), deadline=_s(20.0, 3),
    doc="a service's message counts and process id (every service answers its own)")
ALIVE = Liveliness("alive", "eaog/alive/{service}",
                   "liveliness token: the service is up and ready")

RPCS: tuple[Rpc[Any, Any], ...] = (PERCEIVE, KB_DETECT, KB_QUERY, KB_UPDATE, ACTION, PLAN,
                                   EXECUTE, CAMERA, ROBOT_STATE, WORLD_EXECUTE, WORLD_CAMERA,
                                   WORLD_STATE, TRUTH, MISSION, DEVICE, STATS, SAFE_STOP,
                                   VERIFY, DECIDE)
TOPICS: tuple[Topic[Any], ...] = (KB_SNAPSHOT, CAMERA_IMAGE, JOINT_STATES, PLANNER_STATUS,
                                   MISSION_GRAPH, PENDING_DECISION, DECISION_TAKEN,
                                   VIEW_ROBOT, VIEW_TF, VIEW_BELIEF, VIEW_TRUTH,
                                   VIEW_MOTIONS, VIEW_NETWORK)
#: Every channel a sample may travel on: each topic, and both halves of each Rpc.
CHANNELS: tuple[Channel[Any], ...] = (
    *TOPICS, *(c for rpc in RPCS for c in (rpc.requests, rpc.replies)))
RPC_BY_NAME: dict[str, Rpc[Any, Any]] = {rpc.name: rpc for rpc in RPCS}

# A placeholder stands for exactly one key segment, as Channel.key() enforces.
_PLACEHOLDER = re.compile(r"\\\{[A-Za-z_][A-Za-z0-9_]*\\\}")


def _template_regex(template: str) -> re.Pattern[str]:
    return re.compile(_PLACEHOLDER.sub(_SEGMENT.pattern[1:-1], re.escape(template)) + r"\Z")


_MATCHERS: tuple[tuple[re.Pattern[str], Channel[Any]], ...] = tuple(
    (_template_regex(c.template), c) for c in CHANNELS)
_SERVICE_NAMES = tuple(_template_regex(c.owner) for c in CHANNELS if c.owner != "{service}")


def channel_of(key: str) -> Channel[Any] | None:
    """The channel whose template produces ``key`` (``eaog/mp/right_arm/plan/req`` -> the
    requests of :data:`PLAN`), or None for a key outside the table."""
    for pattern, channel in _MATCHERS:
        if pattern.match(key):
            return channel
    return None


def includes(key_expr: str, key: str) -> bool:
    """Whether the concrete ``key`` is in ``key_expr`` (``*``: one chunk, ``**``: any number
    of chunks, as in zenoh)."""
    return _includes(key_expr.split("/"), key.split("/"))


def _includes(expr: list[str], key: list[str]) -> bool:
    if not expr:
        return not key
    head, rest = expr[0], expr[1:]
    if head == "**":
        return any(_includes(rest, key[i:]) for i in range(len(key) + 1))
    return bool(key) and head in ("*", key[0]) and _includes(rest, key[1:])


def is_service_name(name: str) -> bool:
    """Whether ``name`` is one of the stack's services (the owner of some key)."""
    return any(pattern.match(name) for pattern in _SERVICE_NAMES)
