"""Robot files' schema and the checked model they give (:class:`RobotModel`): what every
service knows of one robot. Apart from the loading (``robot.py``) and the checks against the
URDF (``robot_check.py``), which both build on these types."""

from __future__ import annotations

import difflib
import importlib.metadata
import itertools
import math
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Literal

import msgspec

from eaog.graphs.spec import GRAPHS_DIR, Loaded

#: Where the shipped robot files live.
ROBOTS_DIR = GRAPHS_DIR / "robots"
#: A file of example-robot-data's ``robots/`` folder: ``example-robot-data:pr2_description/...``.
EXAMPLE_ROBOT_DATA = "example-robot-data:"
#: The base's agent name: one per robot, beside its arms.
BASE_AGENT = "base"
NAME = re.compile(r"^[a-z][a-z0-9_]*$")


class _Spec(msgspec.Struct, forbid_unknown_fields=True):
    pass


class RobotHeader(_Spec):
    name: str
    title: str
    urdf: str
    payload_kg: float
    srdf: str | None = None
    #: Where two of its arms pass an object between them: the held object's centre at a
    #: handover, ``[x, y, z]`` (m) in the base's frame. None: its arms hand nothing over.
    handover: list[float] | None = None


class BaseSpec(_Spec):
    kind: Literal["fixed", "holonomic"]
    #: The link the base's pose is the pose of (the URDF's root).
    link: str
    #: A holonomic base's pose as three virtual joints: x, y (m) and heading (rad).
    joints: list[str] = []
    step_m: float = 0.01
    turn_rad: float = 0.01
    #: A holonomic base's top speed on the floor (m/s) and turning (rad/s): how long its
    #: drives take.
    speed_m_s: float = 0.5
    turn_rad_s: float = 1.0
    #: The base's footprint on the floor, length (along its x) and width (m): what a scene's
    #: drawing shows (collisions use the URDF's shapes).
    footprint: list[float] = msgspec.field(default_factory=lambda: [0.3, 0.3])


class GripperSpec(_Spec):
    #: Finger joint -> its factor: each is set to the gripper's one command times it.
    joints: dict[str, float]
    touch_links: list[str]
    gap_per_unit: float
    max_command: float
    max_gap: float
    fingertip_reach: float
    gap_at_zero: float = 0.0


class ToolSpec(_Spec):
    """Where eaog's tool frame sits on the ``tip`` link: x along the approach (out of the
    hand, between the fingers), y the way the fingers close. For a URDF whose tool link
    has another convention (the Panda's TCP approaches along z)."""

    xyz: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])


class AddGripperSpec(_Spec):
    """A parallel gripper eaog adds to an arm whose URDF has none (or one eaog cannot use, a
    five-finger hand): a palm box fixed to the arm's ``tip`` and two box fingers on prismatic
    joints, URDF primitives written into the derived URDF (``robot_gripper.py``). Its frame
    (``mount`` on ``tip``) is eaog's tool convention: x out of the hand, y the way the fingers
    close; the tool frame is then between the pads, at their middle."""

    #: The palm's box: depth along x (the approach), width along y, height along z (m).
    palm: list[float]
    #: Each finger's box: length along x, thickness along y, height along z (m).
    finger: list[float]
    #: How far each finger travels from closed (m): the gripper opens twice as far.
    stroke: float
    #: The pads: each finger's last ``pad`` metres, what holds an object (m). The tool frame
    #: is at their middle, ``pad / 2`` short of the fingertips (the arm's fingertip reach).
    pad: float = 0.03
    mount: ToolSpec | None = None


class JointSpec(_Spec):
    """A joint the URDF declares ``fixed`` that moves on the robot (example-robot-data's
    Kinova Jaco2 declares its fingers so): the derived URDF makes it ``kind`` between
    ``lower`` and ``upper``, so a gripper table may name it. Not a copy of the URDF to edit
    by hand: the file says what changes, and every service loads the same derived model."""

    kind: Literal["revolute", "prismatic"]
    #: Its limits (rad for a revolute joint, m for a prismatic one), lower first.
    lower: float
    upper: float
    #: The axis it turns about or slides along, in the joint's frame (none: the URDF's own
    #: ``<axis>``, which a fixed joint may declare unused).
    axis: list[float] | None = None
    #: Its value where the URDF fixes it (within the limits): 0 may then be a closed hand
    #: though the URDF's pose is open (the Jaco2's fingers, turned the other way).
    fixed_at: float = 0.0


class ArmSpec(_Spec):
    doc: str
    root: str
    tip: str
    home: list[float]
    reach_z: list[float]
    gripper: GripperSpec
    #: The largest joint step (rad) between two configurations the arm passes through.
    step_rad: float = 0.02
    #: The fastest any joint of the arm moves (rad/s or m/s), below the URDF's own velocity
    #: limits (none: those limits): how long its motions take.
    max_speed: float | None = None
    #: A tool frame fixed to ``tip`` (none: ``tip`` is the tool frame).
    tool: ToolSpec | None = None
    #: A parallel gripper added at ``tip`` (it sets the tool frame: no ``tool`` with it).
    add_gripper: AddGripperSpec | None = None


class CameraSpec(_Spec):
    link: str
    fov_deg: float
    width: int
    height: int
    near: float
    far: float
    #: Joints set before the camera looks, and kept (a head's pan and tilt).
    aim: dict[str, float] = {}
    #: The optical frame (z forward, y down) fixed to ``link`` (none: ``link`` is it): a
    #: camera on a stand bolted to a fixed robot's mount, or a link of another convention.
    mount: ToolSpec | None = None


class RobotFile(_Spec):
    robot: RobotHeader
    base: BaseSpec
    arms: dict[str, ArmSpec]
    hold: dict[str, float] = {}
    cameras: dict[str, CameraSpec] = {}
    #: Fixed joints of the URDF that move (``[joints.NAME]``).
    joints: dict[str, JointSpec] = {}


LoadedRobot = Loaded[RobotFile]


@dataclass(frozen=True)
class Gripper:
    joints: tuple[tuple[str, float], ...]
    touch_links: tuple[str, ...]
    gap_per_unit: float
    gap_at_zero: float
    max_command: float
    max_gap: float
    fingertip_reach: float

    def command_for_gap(self, gap: float) -> float:
        """The command that opens the fingertips ``gap`` apart (m), within its range."""
        command = (gap - self.gap_at_zero) / self.gap_per_unit
        return min(max(command, 0.0), self.max_command)

    def gap_for_command(self, command: float) -> float:
        return max(0.0, self.gap_per_unit * command + self.gap_at_zero)


@dataclass(frozen=True)
class Arm:
    agent: str
    doc: str
    root: str
    tip: str
    #: The chain's movable joints, root to tip.
    joints: tuple[str, ...]
    home: tuple[float, ...]
    reach_z: tuple[float, float]
    gripper: Gripper
    step_rad: float
    #: Each joint's top speed (rad/s or m/s), as ``joints``: the URDF's velocity limit, or
    #: the arm's ``max_speed`` when lower.
    speeds: tuple[float, ...] = ()


@dataclass(frozen=True)
class Camera:
    name: str
    link: str
    fov_deg: float
    width: int
    height: int
    near: float
    far: float
    aim: tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class RobotModel:
    """A checked robot file: what every service knows of one robot model."""

    name: str
    title: str
    path: Path
    #: The URDF every service loads: ``source_urdf`` itself, or a derived copy of it with
    #: the arms' tool links (see ``ToolSpec``).
    urdf: Path
    source_urdf: Path
    srdf: Path | None
    payload_kg: float
    #: ``RobotHeader.handover``, or None.
    handover: tuple[float, float, float] | None
    base_kind: str
    base_link: str
    base_joints: tuple[str, ...]
    base_step_m: float
    base_turn_rad: float
    #: A holonomic base's top speed (m/s) and turn rate (rad/s).
    base_speed_m_s: float
    base_turn_rad_s: float
    #: Length and width of the base on the floor (m).
    footprint: tuple[float, float]
    hold: tuple[tuple[str, float], ...]
    arms: tuple[Arm, ...]
    cameras: tuple[Camera, ...]

    @property
    def arm_agents(self) -> tuple[str, ...]:
        return tuple(arm.agent for arm in self.arms)

    @property
    def agents(self) -> tuple[str, ...]:
        """Every agent the robot offers: its arms, then its base if it drives."""
        return (*self.arm_agents, *((BASE_AGENT,) if self.base_kind == "holonomic" else ()))

    def motion_s(self, agent: str, names: Sequence[str],
                 points: Sequence[Sequence[float]]) -> float:
        """How long ``agent`` takes through ``points`` (of the joints ``names``; a base's:
        x, y, heading) at its speed limits: each step as long as its slowest joint needs (a
        base's: its drive or its turn), the steps added; a joint of no arm chain (a finger)
        is not timed. What a mission's motions take on the robot, whatever the simulator
        does."""
        if agent == BASE_AGENT:
            def step(a: Sequence[float], b: Sequence[float]) -> float:
                turn = abs(math.remainder(b[2] - a[2], 2 * math.pi))
                return max(math.hypot(b[0] - a[0], b[1] - a[1]) / self.base_speed_m_s,
                           turn / self.base_turn_rad_s)
        else:
            arm = self.arm(agent)
            speed = dict(zip(arm.joints, arm.speeds, strict=True))
            timed = [(i, speed[n]) for i, n in enumerate(names) if n in speed]

            def step(a: Sequence[float], b: Sequence[float]) -> float:
                return max((abs(b[i] - a[i]) / v for i, v in timed), default=0.0)
        return sum(step(a, b) for a, b in itertools.pairwise(points))

    def arm(self, agent: str) -> Arm:
        for arm in self.arms:
            if arm.agent == agent:
                return arm
        raise ValueError(f"{agent!r} is not an arm of the {self.name} "
                         f"({', '.join(self.arm_agents)})")


@cache
def example_robot_data() -> Path:
    dist = importlib.metadata.distribution("example-robot-data")
    return Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))


def derived_folder() -> Path:
    """Where derived URDFs are written (the user's cache; each named by its content)."""
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "eaog" / "urdf"


def model_file(reference: str, beside: Path) -> Path:
    """Where a robot file's ``urdf``/``srdf`` value points (see ``EXAMPLE_ROBOT_DATA``)."""
    if reference.startswith(EXAMPLE_ROBOT_DATA):
        return example_robot_data() / reference.removeprefix(EXAMPLE_ROBOT_DATA)
    path = Path(reference)
    return path if path.is_absolute() else beside.parent / path


def near(name: str, known: Iterable[str]) -> str:
    """A hint naming the closest known names, if any is close."""
    close = difflib.get_close_matches(name, list(known), n=3)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
