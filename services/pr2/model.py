"""A robot model (a checked robot file, :class:`~eaog.graphs.robot.RobotModel`) as a pybullet
body (:class:`RobotBody`), its arms, tool frames and grippers addressed by agent name (the
robot file's ``[arms.NAME]``), and its base's pose on the floor. Nothing here knows one
robot: every fact comes from the model it is given.

A holonomic base's pose is three virtual joints, ``model.base_joints`` (MoveIt models a
mobile base the same way, with a planar joint between the world and the base): so the
robot's whole configuration is one set of named joints, in joint states, in the KB, in the
overrides a motion planner is given and in the base's own trajectories, and every pybullet
mirror that sets a robot's joints by name puts its base where the robot stands. A fixed base
has none: the body stands where the scene puts it."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path

import numpy as np
import pybullet as p

from eaog.graphs.robot import BASE_AGENT as BASE_AGENT
from eaog.graphs.robot import RobotModel
from eaog.graphs.robot_model import example_robot_data
from eaog.services.pr2 import quiet

#: Continuous joints (forearm and wrist roll) are planned within two turns, +-2 pi: a move
#: that crosses +-pi then goes the short way round (IK answers are turned to the whole turn
#: of where the move starts) instead of spinning the wrist a full turn back.
CONTINUOUS_RANGE = 2 * math.pi
#: Joint differences below this are rounding, not motion.
STILL_RAD = 1e-6


def joint_steps(start: Sequence[float], points: Sequence[Sequence[float]],
                max_step: float) -> list[list[float]]:
    """The configurations a joint controller passes through from ``start`` along ``points``:
    straight lines in joint space, no joint moving more than ``max_step`` between two (an
    arm's ``step_rad``: the motion planner checks exactly these configurations, so what it
    validated is what runs)."""
    previous = np.asarray(start, dtype=float)
    out: list[list[float]] = []
    for point in points:
        target = np.asarray(point, dtype=float)
        delta = float(np.max(np.abs(target - previous)))
        if delta < STILL_RAD:
            continue
        steps = math.ceil(delta / max_step)
        out.extend((previous + (target - previous) * (s / steps)).tolist()
                   for s in range(1, steps + 1))
        previous = target
    return out


#: The most steps one drive may take (at the PR2's 1 cm steps, 500 m of floor: five times
#: across the largest room a scene may have): a longer one is refused before a step is
#: allocated.
MAX_DRIVE_STEPS = 50_000


def base_steps(start: Sequence[float], points: Sequence[Sequence[float]],
               step_m: float, turn_rad: float,
               max_steps: int = MAX_DRIVE_STEPS) -> list[list[float]]:
    """The base poses ``(x, y, yaw)`` a drive passes through from ``start`` along ``points``:
    straight lines, at most ``step_m`` along the floor and ``turn_rad`` in heading apart,
    turning the short way round (headings are unwrapped against the previous pose).
    ValueError, before anything is allocated, for a drive of more than ``max_steps``."""
    x0, y0, yaw0 = (float(v) for v in start)
    out: list[list[float]] = []
    for point in points:
        x1, y1 = float(point[0]), float(point[1])
        yaw1 = yaw0 + math.remainder(float(point[2]) - yaw0, 2 * math.pi)
        length = max(math.hypot(x1 - x0, y1 - y0) / step_m, abs(yaw1 - yaw0) / turn_rad)
        if not len(out) + length <= max_steps:  # NaN too
            raise ValueError(f"a drive of more than {max_steps} steps of {step_m * 100:g} cm")
        steps = math.ceil(length)
        if steps == 0 or max(abs(x1 - x0), abs(y1 - y0), abs(yaw1 - yaw0)) < STILL_RAD:
            continue
        out.extend([x0 + (x1 - x0) * k / steps, y0 + (y1 - y0) * k / steps,
                    yaw0 + (yaw1 - yaw0) * k / steps] for k in range(1, steps + 1))
        x0, y0, yaw0 = x1, y1, yaw1
    return out


def finger_positions(model: RobotModel, agent: str, gap: float) -> dict[str, float]:
    """The finger joints of ``agent``'s gripper opened ``gap`` apart (m), by name."""
    gripper = model.arm(agent).gripper
    command = gripper.command_for_gap(gap)
    return {name: factor * command for name, factor in gripper.joints}


def gap_of(model: RobotModel, agent: str, joints: Mapping[str, float]) -> float:
    """The fingertip gap (m) of ``agent``'s gripper in measured joint positions (its first
    finger joint; 0 when not measured)."""
    gripper = model.arm(agent).gripper
    name, factor = gripper.joints[0]
    return gripper.gap_for_command(joints.get(name, 0.0) / factor)


def max_gripper_gap(model: RobotModel) -> float:
    """The widest gap any of the robot's grippers opens (m)."""
    return max(arm.gripper.max_gap for arm in model.arms)


def share_dir() -> Path:
    """The ``share`` folder of example-robot-data: pybullet resolves ``package://`` from it."""
    return example_robot_data().parents[1]


def srdf_disabled_pairs(model: RobotModel) -> tuple[tuple[str, str], ...]:
    """Link pairs the model's SRDF excludes from self-collision (adjacent or never
    touching); read once per SRDF file."""
    return () if model.srdf is None else _srdf_pairs(model.srdf)


@cache
def _srdf_pairs(srdf: Path) -> tuple[tuple[str, str], ...]:
    text = srdf.read_text(encoding="utf-8")
    return tuple(re.findall(r'<disable_collisions link1="([^"]+)" link2="([^"]+)"', text))


def connect(gui: bool = False) -> int:
    """A new physics client (DIRECT unless ``gui``) that can load example-robot-data's
    robots (``package://`` resolved from its share folder)."""
    with quiet():
        client = p.connect(p.GUI if gui else p.DIRECT)
    if client < 0:
        raise RuntimeError("pybullet could not open a " + ("GUI" if gui else "DIRECT") +
                           " client" + (" (is there a display?)" if gui else ""))
    p.setAdditionalSearchPath(str(share_dir()), physicsClientId=client)
    return int(client)


class RobotBody:
    """One body of a robot ``model`` in one client: its base where the scene stands it
    (``pose``, ``(x, y, yaw)``; a holonomic base then moves by ``model.base_joints``), its
    held joints (a torso lift) set, each camera aimed (a head's pan and tilt, where the
    simulated robot holds it all mission), its arms at home. The aim is set in every body,
    not only the simulator's: the planners had checked a TIAGo's arm against a level head
    while the robot's was tilted down, and a carry pose 4 cm clear of the one touched the
    other (0.2 mm, Habitat lab, seed 3)."""

    def __init__(self, client: int, model: RobotModel, self_collision: bool = True,
                 pose: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.client = client
        self.model = model
        flags = p.URDF_USE_SELF_COLLISION if self_collision else 0
        with quiet():
            self.body = p.loadURDF(str(model.urdf), useFixedBase=True, flags=flags,
                                   physicsClientId=client)
        self.num_joints = p.getNumJoints(self.body, physicsClientId=client)
        #: The root link's centre of mass in its own frame: pybullet's base pose is the
        #: centre of mass's, not the link's (the Panda's is 4 cm behind and 5 cm above it).
        self._inertial = p.getDynamicsInfo(self.body, -1, physicsClientId=client)[3:5]
        self._inertial_inverse = p.invertTransform(*self._inertial)
        self.joint: dict[str, int] = {}
        self.link: dict[str, int] = {model.base_link: -1}
        self.parent_of: dict[int, int] = {}
        self.movable: list[int] = []
        self._limits: dict[int, tuple[float, float]] = {}
        for j in range(self.num_joints):
            info = p.getJointInfo(self.body, j, physicsClientId=client)
            self.joint[info[1].decode()] = j
            self.link[info[12].decode()] = j
            self.parent_of[j] = info[16]
            low, high = info[8], info[9]
            if high < low:  # continuous joint
                low, high = -CONTINUOUS_RANGE, CONTINUOUS_RANGE
            self._limits[j] = (low, high)
            if info[2] != p.JOINT_FIXED:
                self.movable.append(j)
        self.link_name = {v: k for k, v in self.link.items()}
        self.joint_name = {v: k for k, v in self.joint.items()}
        #: The base's virtual joints (none for a fixed base).
        self.base_joints = model.base_joints
        self._base = (0.0, 0.0, 0.0)
        self._place(pose)
        self.set_joints([self.joint[name] for name, _ in model.hold],
                        [value for _, value in model.hold])
        for camera in model.cameras:
            self.set_joints([self.joint[name] for name, _ in camera.aim],
                            [value for _, value in camera.aim])
        for arm in model.arms:
            self.set_arm(arm.agent, arm.home)

    # --- arms -------------------------------------------------------------------------------

    def arm_joint_names(self, agent: str) -> list[str]:
        """The joints of an arm, root to tip."""
        return list(self.model.arm(agent).joints)

    def arm_joints(self, agent: str) -> list[int]:
        return [self.joint[n] for n in self.arm_joint_names(agent)]

    def tool_link(self, agent: str) -> int:
        return self.link[self.model.arm(agent).tip]

    def limits(self, agent: str) -> tuple[np.ndarray, np.ndarray]:
        pairs = [self._limits[j] for j in self.arm_joints(agent)]
        return np.array([lo for lo, _ in pairs]), np.array([hi for _, hi in pairs])

    def is_continuous(self, joint: int) -> bool:
        info = p.getJointInfo(self.body, joint, physicsClientId=self.client)
        return bool(info[9] < info[8])

    def set_joints(self, joints: Sequence[int], values: Sequence[float]) -> None:
        p.resetJointStatesMultiDof(self.body, list(joints), [[float(v)] for v in values],
                                   physicsClientId=self.client)

    def set_arm(self, agent: str, q: Sequence[float]) -> None:
        self.set_joints(self.arm_joints(agent), q)

    def get_arm(self, agent: str) -> list[float]:
        states = p.getJointStates(self.body, self.arm_joints(agent), physicsClientId=self.client)
        return [float(s[0]) for s in states]

    def link_pose(self, link: int) -> tuple[tuple[float, float, float],
                                            tuple[float, float, float, float]]:
        if link == -1:
            com = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
            pos, orn = p.multiplyTransforms(*com, *self._inertial_inverse)
        else:
            state = p.getLinkState(self.body, link, computeForwardKinematics=True,
                                   physicsClientId=self.client)
            pos, orn = state[4], state[5]
        return tuple(pos), tuple(orn)

    def tool_pose(self, agent: str) -> tuple[tuple[float, float, float],
                                             tuple[float, float, float, float]]:
        return self.link_pose(self.tool_link(agent))

    def descendants(self, joint: int) -> list[int]:
        """``joint``'s link and every link below it (what moves when it moves)."""
        moving = {joint}
        for j in range(self.num_joints):
            if self.parent_of[j] in moving:
                moving.add(j)
        return sorted(moving)

    # --- grippers ---------------------------------------------------------------------------

    def finger_joints(self, agent: str) -> list[int]:
        return [self.joint[name] for name, _ in self.model.arm(agent).gripper.joints]

    def gripper_links(self, agent: str) -> list[int]:
        """Links of the hand that touch a grasped object (excluded from its collisions)."""
        return [self.link[name] for name in self.model.arm(agent).gripper.touch_links]

    def set_gripper_gap(self, agent: str, gap: float) -> None:
        """pybullet ignores URDF <mimic>, so every finger joint is set, each by its factor."""
        positions = finger_positions(self.model, agent, gap)
        self.set_joints([self.joint[name] for name in positions], list(positions.values()))

    # --- the base -----------------------------------------------------------------------------

    @property
    def base(self) -> tuple[float, float, float]:
        """Where the base stands: ``(x, y, yaw)``."""
        return self._base

    def set_base(self, pose: Sequence[float]) -> None:
        """Drive the base to ``pose`` (a fixed base stands where it was put: ValueError)."""
        if not self.base_joints:
            raise ValueError(f"the {self.model.name}'s base is fixed: it does not drive")
        self._place(pose)

    def _place(self, pose: Sequence[float]) -> None:
        x, y, yaw = (float(v) for v in pose)
        if (x, y, yaw) == self._base:
            return
        com = p.multiplyTransforms((x, y, 0.0), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
                                   *self._inertial)
        p.resetBasePositionAndOrientation(self.body, *com, physicsClientId=self.client)
        self._base = (x, y, yaw)

    # --- whole-robot state --------------------------------------------------------------------

    def has_joint(self, name: str) -> bool:
        return name in self.joint or name in self.base_joints

    def joint_positions(self) -> dict[str, float]:
        """Every movable joint and the base's virtual joints, by name."""
        states = p.getJointStates(self.body, self.movable, physicsClientId=self.client)
        out = {self.joint_name[j]: float(s[0]) for j, s in zip(self.movable, states, strict=True)}
        out.update(zip(self.base_joints, self._base, strict=False))
        return out

    def get_joint_positions(self, names: Sequence[str]) -> dict[str, float]:
        base = dict(zip(self.base_joints, self._base, strict=False))
        joints = [n for n in names if n not in base]
        states = p.getJointStates(self.body, [self.joint[n] for n in joints],
                                  physicsClientId=self.client) if joints else []
        out = {n: float(s[0]) for n, s in zip(joints, states, strict=True)}
        out.update((n, base[n]) for n in names if n in base)
        return out

    def set_joint_positions(self, positions: Mapping[str, float]) -> None:
        """Set joints by name; base joints not given keep their value. Names the robot does
        not have are ignored (callers that take names from outside check ``has_joint``)."""
        known = [(self.joint[n], v) for n, v in positions.items() if n in self.joint]
        if known:
            self.set_joints([j for j, _ in known], [v for _, v in known])
        if any(n in positions for n in self.base_joints):
            self.set_base([positions.get(n, v) for n, v in zip(self.base_joints, self._base,
                                                               strict=True)])


def disable_srdf_pairs(robot: RobotBody) -> int:
    """Exclude the SRDF's link pairs from self-collision in ``robot``'s client (affects
    ``performCollisionDetection`` + ``getContactPoints``, not ``getClosestPoints``)."""
    count = 0
    for a, b in srdf_disabled_pairs(robot.model):
        if a in robot.link and b in robot.link:
            p.setCollisionFilterPair(robot.body, robot.body, robot.link[a], robot.link[b], 0,
                                     physicsClientId=robot.client)
            count += 1
    return count

