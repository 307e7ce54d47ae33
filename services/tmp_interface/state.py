"""The world as the TMP Interface plans it: the KB snapshot, advanced motion by motion.

A hyper-arc is planned whole before anything runs, so each motion must be planned in the
world the previous ones leave behind: arms moved, fingers opened, a disk in a gripper or on
another rod. ``PlanState`` is that world, kept as plain data; it also gives each motion
planner the overrides (``joints``, ``object_poses``) that turn its KB mirror into it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from eaog.graphs.robot import RobotModel
from eaog.protocol.messages import (
    Fact,
    GripperCommand,
    KbSnapshot,
    ObjectState,
    Pose,
    Trajectory,
)
from eaog.services.pr2.grasp import Pose as GraspPose
from eaog.services.pr2.grasp import quat_multiply
from eaog.services.pr2.model import finger_positions
from eaog.services.pr2.scene import HanoiLayout, pose_from, pose_tuple

Transform = GraspPose


def yaw_rotation(yaw: float) -> tuple[float, float, float, float]:
    """The quaternion of a turn by ``yaw`` about the vertical axis."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def turn(orientation: Sequence[float], yaw: float) -> tuple[float, float, float, float]:
    """``orientation`` turned by ``yaw`` about the world's vertical axis."""
    return quat_multiply(yaw_rotation(yaw), orientation)


def other_held(state: PlanState, agent: str) -> str | None:
    """The object one of the robot's other arms holds (the first that holds one), if any:
    its contacts with that hand are not collisions (a handover)."""
    return next((held.object_id for arm, held in state.held.items() if arm != agent), None)


#: How far a carried object passes what stands around in a free-space motion (m): the KB
#: holds each object within its 1 cm gate of where perception saw it, and carries planned
#: to pass by the 5 mm of other free-space motions hit what they passed (a container carried
#: over the next one, a sample drawn out of the heater: 1.3 and 1.4 mm deep, in process).
CARRY_CLEARANCE_M = 0.015


@dataclass
class Motion:
    """One motion of an agent (an arm, or the base) to a joint goal, and what the gripper
    does at its end."""

    agent: str
    goal: list[float]
    label: str
    gripper_after: GripperCommand = GripperCommand.NONE
    object_id: str | None = None
    gap: float | None = None  # finger gap RELEASE opens to
    transit: bool = False  # a free-space motion: keeps TmpConfig.transit_clearance_m
    #: How far what the agent holds keeps from every other object in this motion (m).
    held_clearance_m: float = 0.0
    trajectory: Trajectory | None = None
    #: Objects the motion keeps ``TmpConfig.transit_clearance_m`` from (perceived poses).
    clear_of: tuple[str, ...] = ()
    #: Moving away once the action's effect holds (a retreat or a return home after letting
    #: go): stopped short of a collision at the end of a hyper-arc, the hyper-arc is done.
    after_effect: bool = False


@dataclass
class DeviceStep:
    """A device's action on objects inside it (``sterilise``, ``incubate``): no motion, run
    when the steps before it have executed, done when the device's cycle has ended."""

    agent: str
    action: str
    objects: list[str]
    label: str


Step = Motion | DeviceStep


@dataclass
class Held:
    """An object in a gripper: which one, and where it sits in the tool frame."""

    object_id: str
    tool_t_object: Transform


#: The facts that say where an object rests: ``on(OBJECT, PLACE)``, ``in(OBJECT, PLACE)``.
PLACED = frozenset({"on", "in"})
#: ``taken_from(OBJECT, PLACE)``: a hyper-arc that failed after its pick left OBJECT in a
#: hand, and the symbolic state (the graph's node before that hyper-arc) still holds it at
#: PLACE. The pick "at" PLACE of the hand that holds it is then already done
#: (``ObjectSkill``): retrying the hyper-arc goes on from its next action. Before, every
#: later try was refused (``sample2 is in the right_arm's hand``) until the depth bound.
TAKEN_FROM = "taken_from"


def believed_places(facts: Sequence[Fact]) -> dict[str, str]:
    """Object -> the place the symbolic state holds it at: its placement fact (``PLACED``),
    or where a failed hyper-arc took it from (``TAKEN_FROM``)."""
    return {f.args[0]: f.args[1] for f in facts
            if f.predicate in PLACED | {TAKEN_FROM} and len(f.args) == 2}


@dataclass
class PlanState:
    arms: dict[str, list[float]]
    gaps: dict[str, float]
    held: dict[str, Held]
    poses: dict[str, Transform]
    objects: dict[str, ObjectState]
    joint_names: dict[str, list[str]] = field(default_factory=dict)
    #: Where the base stands, ``(x, y, yaw)``: every arm motion is planned from there.
    base: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: The place the KB's placement fact (``on``, ``in``, ``taken_from``) holds each object
    #: at: the symbolic state. An object pushed off it is still believed there, so a pick
    #: "at" that place takes it from where it is seen (a recovery, or the task's own next
    #: pick).
    believed: dict[str, str] = field(default_factory=dict)
    #: The objects a hand of this robot held, took or set down in this world: what its
    #: record may rewrite (the others are perception's, or another robot's hyper-arc's,
    #: running beside this one).
    touched: set[str] = field(default_factory=set)
    #: The other robots' joints as last measured, by robot id (their bases are where this
    #: robot's base may not stand).
    others: dict[str, dict[str, float]] = field(default_factory=dict)

    @classmethod
    def from_snapshot(cls, snapshot: KbSnapshot, joint_names: Mapping[str, list[str]],
                      gaps: Mapping[str, float], model: RobotModel,
                      stand: Sequence[float] = (0.0, 0.0, 0.0), *, robot: str) -> PlanState:
        """The world of ``snapshot`` for ``model``, the scene's robot ``robot`` (arms not
        measured at home; the base where it is measured, else at ``stand``: a fixed base
        always)."""
        joints = snapshot.joints(robot)
        arms = {arm.agent: [joints.get(n, arm.home[i])
                            for i, n in enumerate(joint_names[arm.agent])]
                for arm in model.arms}
        objects = {o.object_id: o for o in snapshot.objects}
        poses = {o.object_id: pose_tuple(o.pose) for o in snapshot.objects}
        believed = believed_places(snapshot.facts)
        return cls(arms=arms, gaps=dict(gaps), held={}, poses=poses, objects=objects,
                   joint_names={a: list(v) for a, v in joint_names.items()},
                   base=[joints.get(n, v) for n, v in zip(model.base_joints, stand,
                                                          strict=True)]
                   if model.base_joints else [float(v) for v in stand],
                   believed=believed,
                   others={rid: state.joints() for rid, state in snapshot.robots.items()
                           if rid != robot})

    def copy(self) -> PlanState:
        return copy.deepcopy(self)

    def take_round_off_from(self, carried: PlanState, atol: float = 1e-6) -> None:
        """Take ``carried``'s values wherever this world agrees with them within ``atol``:
        a pose that went through forward kinematics and back (pybullet's quaternions are
        unit to about 1e-8) is the same pose, and round-off must not make the world the
        TMP Interface carried over from its last hyper-arc look changed."""
        def close(a: Sequence[float], b: Sequence[float]) -> bool:
            return len(a) == len(b) and all(abs(x - y) <= atol for x, y in zip(a, b, strict=True))

        def close_pose(a: Transform, b: Transform) -> bool:
            return close(a[0], b[0]) and close(a[1], b[1])

        for agent, q in self.arms.items():
            if agent in carried.arms and close(q, carried.arms[agent]):
                self.arms[agent] = list(carried.arms[agent])
        for agent, gap in self.gaps.items():
            if agent in carried.gaps and abs(gap - carried.gaps[agent]) <= atol:
                self.gaps[agent] = carried.gaps[agent]
        if close(self.base, carried.base):
            self.base = list(carried.base)
        for oid, pose in self.poses.items():
            if oid in carried.poses and close_pose(pose, carried.poses[oid]):
                self.poses[oid] = carried.poses[oid]
        for agent, held in self.held.items():
            then = carried.held.get(agent)
            if (then is not None and then.object_id == held.object_id
                    and close_pose(held.tool_t_object, then.tool_t_object)):
                self.held[agent] = Held(held.object_id, then.tool_t_object)

    def same_world(self, other: PlanState) -> bool:
        """Whether ``other`` is this world exactly: arms, fingers, base, what is held and
        where every object is (what grounding and planning depend on)."""
        return (self.arms, self.gaps, self.base, self.held, self.poses) == (
            other.arms, other.gaps, other.base, other.held, other.poses)

    def holder_of(self, object_id: str) -> str | None:
        return next((a for a, h in self.held.items() if h.object_id == object_id), None)

    def finger_joints(self, model: RobotModel) -> dict[str, float]:
        out: dict[str, float] = {}
        for agent, gap in self.gaps.items():
            out.update(finger_positions(model, agent, gap))
        return out

    def overrides(self, agent: str, model: RobotModel
                  ) -> tuple[dict[str, float], dict[str, Pose]]:
        """What the motion planner of ``agent`` must assume beyond its KB mirror: where the
        base stands, the other arms' joints, every gripper's fingers, and where every object
        is now."""
        joints = self.finger_joints(model)
        if model.base_joints:  # a fixed base has none: it stands where the scene put it
            joints.update(zip(model.base_joints, self.base, strict=True))
        for other in model.arm_agents:
            if other != agent:
                joints.update(zip(self.joint_names[other], self.arms[other], strict=True))
        poses = {oid: pose_from(*t) for oid, t in self.poses.items()}
        return joints, poses


def stacks_of(state: PlanState, layout: HanoiLayout) -> dict[str, list[str]]:
    """Disks threaded on each rod, bottom to top, from their planned poses: a disk pushed
    off its rod's axis is still on it (the rod passes through its hole), only not seated
    (``RingSkill.off_place``), and what rests on it rests on the rod."""
    return layout.stacks({oid: state.poses[oid][0] for oid, obj in state.objects.items()
                          if obj.category == "disk" and state.holder_of(oid) is None},
                         within=layout.threaded_m)
