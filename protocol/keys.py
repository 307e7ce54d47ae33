"""The key-expression table: the one place that says which key carries which message.

Services build keys only through :func:`key`. Request/reply is carried as a *pair of
pub/sub samples* (``…/req`` and ``…/rep``) rather than as Zenoh queries, because a Zenoh
query and its reply are invisible to a subscriber on ``eaog/**``; as samples, the recorder
sees every request and every reply (DESIGN.md §3).
"""

from __future__ import annotations

import enum
import re
import string
from dataclasses import dataclass

import msgspec

from eaog.protocol import messages as m

ROOT = "eaog"


class Pattern(enum.StrEnum):
    PUBSUB = "pubsub"
    REQUEST = "request"
    REPLY = "reply"
    LIVELINESS = "liveliness"


@dataclass(frozen=True)
class KeySpec:
    """One entry of the table: a key template, what travels on it, and how."""

    name: str
    template: str
    message: type[msgspec.Struct] | None
    pattern: Pattern
    doc: str
    #: The one service that serves (request, reply) or publishes (pub/sub) the key, by its
    #: liveliness name; a template over the key's fields. Anyone may call or subscribe.
    owner: str = "{service}"

    @property
    def fields(self) -> tuple[str, ...]:
        """The placeholders of the template, in order."""
        return tuple(f for _, f, _, _ in string.Formatter().parse(self.template) if f)

    def wildcard(self) -> str:
        """The template with every placeholder replaced by ``*``: all keys it can produce."""
        return self.template.format(**{f: "*" for f in self.fields})


_SEGMENT = re.compile(r"^[A-Za-z0-9_.-]+$")

TABLE: tuple[KeySpec, ...] = (
    KeySpec("perceive_req", "eaog/perception/perceive/req", m.PerceiveRequest,
            Pattern.REQUEST, "look now: camera frame, detections, into the KB", owner="perception"),
    KeySpec("perceive_rep", "eaog/perception/perceive/rep", m.PerceiveResult, Pattern.REPLY,
            "what was seen and what the KB took in", owner="perception"),
    KeySpec("kb_detect_req", "eaog/kb/detect/req", m.Detections, Pattern.REQUEST,
            "one frame's detections, through the KB's gate", owner="knowledge_base"),
    KeySpec("kb_detect_rep", "eaog/kb/detect/rep", m.KbDetectResult, Pattern.REPLY,
            "which detections the gate accepted", owner="knowledge_base"),
    KeySpec("kb_snapshot", "eaog/kb/snapshot", m.KbSnapshot, Pattern.PUBSUB,
            "the world model, published on every revision", owner="knowledge_base"),
    KeySpec("kb_query_req", "eaog/kb/query/req", m.KbQuery, Pattern.REQUEST,
            "ask for a snapshot at or after a revision", owner="knowledge_base"),
    KeySpec("kb_query_rep", "eaog/kb/query/rep", m.KbSnapshot, Pattern.REPLY,
            "the snapshot answering a query", owner="knowledge_base"),
    KeySpec("kb_update_req", "eaog/kb/update/req", m.KbUpdate, Pattern.REQUEST,
            "compare-and-set change of facts and poses", owner="knowledge_base"),
    KeySpec("kb_update_rep", "eaog/kb/update/rep", m.KbUpdateResult, Pattern.REPLY,
            "whether the change was applied, and the new revision", owner="knowledge_base"),
    KeySpec("action_req", "eaog/tmpi/action/req", m.ActionRequest, Pattern.REQUEST,
            "the actions of one hyper-arc, to ground, plan and execute", owner="tmp_interface"),
    KeySpec("action_rep", "eaog/tmpi/action/rep", m.ActionResult, Pattern.REPLY,
            "feasibility and execution outcome of a hyper-arc", owner="tmp_interface"),
    KeySpec("plan_req", "eaog/mp/{agent}/plan/req", m.PlanRequest, Pattern.REQUEST,
            "a motion planning problem for one agent", owner="motion_planner_{agent}"),
    KeySpec("plan_rep", "eaog/mp/{agent}/plan/rep", m.PlanResult, Pattern.REPLY,
            "the trajectory, or why there is none", owner="motion_planner_{agent}"),
    KeySpec("execute_req", "eaog/robot/{agent}/execute/req", m.ExecuteRequest, Pattern.REQUEST,
            "run a trajectory on the robot", owner="robot"),
    KeySpec("execute_rep", "eaog/robot/{agent}/execute/rep", m.ExecuteAck, Pattern.REPLY,
            "execution acknowledgement", owner="robot"),
    KeySpec("camera_req", "eaog/robot/camera/req", m.CameraRequest, Pattern.REQUEST,
            "take one head-camera RGB-D frame", owner="robot"),
    KeySpec("camera_rep", "eaog/robot/camera/rep", m.CameraImage, Pattern.REPLY,
            "the frame", owner="robot"),
    KeySpec("camera_image", "eaog/robot/camera/image", m.RawImage, Pattern.PUBSUB,
            "each camera frame's colour image, for Foxglove's Image panel", owner="robot"),
    KeySpec("robot_state_req", "eaog/robot/state/req", m.RobotStateQuery, Pattern.REQUEST,
            "ask for the measured joints", owner="robot"),
    KeySpec("robot_state_rep", "eaog/robot/state/rep", m.JointStates, Pattern.REPLY,
            "the measured joints", owner="robot"),
    KeySpec("truth_req", "eaog/sim/truth/req", m.TruthRequest, Pattern.REQUEST,
            "evaluation only: the simulator's ground truth at a frame", owner="robot"),
    KeySpec("truth_rep", "eaog/sim/truth/rep", m.GroundTruth, Pattern.REPLY,
            "where the objects really were", owner="robot"),
    KeySpec("joint_states", "eaog/robot/joint_states", m.JointStates, Pattern.PUBSUB,
            "the robot's measured joint positions", owner="robot"),
    KeySpec("mission_req", "eaog/tp/mission/req", m.MissionRequest, Pattern.REQUEST,
            "run a task to its goal", owner="task_planner"),
    KeySpec("mission_rep", "eaog/tp/mission/rep", m.MissionResult, Pattern.REPLY,
            "the mission's report", owner="task_planner"),
    KeySpec("planner_status", "eaog/tp/status", m.PlannerStatus, Pattern.PUBSUB,
            "mission progress after every decision", owner="task_planner"),
    KeySpec("stats_req", "eaog/stats/{service}/req", m.StatsRequest, Pattern.REQUEST,
            "ask a service for its message counts (every service answers its own)"),
    KeySpec("stats_rep", "eaog/stats/{service}/rep", m.NodeStats, Pattern.REPLY,
            "the service's counts and process id"),
    KeySpec("health", "eaog/health/{service}", m.ServiceHealth, Pattern.PUBSUB,
            "periodic state of each service"),
    KeySpec("alive", "eaog/alive/{service}", None, Pattern.LIVELINESS,
            "liveliness token: the service is up and ready"),
)

BY_NAME: dict[str, KeySpec] = {spec.name: spec for spec in TABLE}

#: The services of the stack, by liveliness name pattern (from the owners above).
_SERVICE_NAMES = tuple(
    re.compile(re.sub(r"\\\{\w+\\\}", "[A-Za-z0-9_.-]+", re.escape(spec.owner)) + r"\Z")
    for spec in TABLE if spec.owner != "{service}")


def is_service_name(name: str) -> bool:
    """Whether ``name`` is one of the stack's services (the owner of some key)."""
    return any(pattern.match(name) for pattern in _SERVICE_NAMES)


def owner(name: str, **fields: str) -> str:
    """The service the table gives the key ``name`` (with ``fields``) to."""
    spec = BY_NAME[name]
    return spec.owner.format(**{f: fields.get(f, "") for f in spec.fields})


def key(name: str, **fields: str) -> str:
    """Build a concrete key from the table, refusing unknown names or bad segment values."""
    try:
        spec = BY_NAME[name]
    except KeyError:
        raise KeyError(f"no key named {name!r} in the protocol table") from None
    missing = set(spec.fields) - fields.keys()
    extra = fields.keys() - set(spec.fields)
    if missing or extra:
        raise ValueError(f"key {name!r} takes {spec.fields}, got {sorted(fields)}")
    for field, value in fields.items():
        if not _SEGMENT.match(value):
            raise ValueError(f"key {name!r}: {field}={value!r} is not a plain key segment")
    return spec.template.format(**fields)
