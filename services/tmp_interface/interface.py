"""The TMP Interface's core: ground symbolic actions into motions, plan them, execute them.

For one ``ActionRequest`` (the ordered actions of a hyper-arc) it reads the KB, turns each
action into arm motions (grasp poses on the ring's rim, IK with collision checks, lift over
the rod, placements, the handover pose), asks the motion planner of each motion's agent,
and only when every motion of every action is planned sends them to the robot. A failure
says why (``no_ik``, ``no_path``, ``goal_in_collision``, ``timeout``...), so the Task
Planner can choose an alternative or expand the network. Afterwards the KB is updated from
the robot's measured joints and the executed placements, and perception refines the poses.

Calls (over Zenoh, from the next issue on): ``eaog/kb/query``, ``eaog/kb/update``,
``eaog/mp/{agent}/plan``, ``eaog/robot/{agent}/execute``; serves ``eaog/tmpi/action``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import msgspec
import numpy as np

from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    ActionResult,
    AttachedObject,
    ExecuteAck,
    ExecuteRequest,
    Fact,
    FailureReason,
    GripperCommand,
    JointGoal,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
    ObjectState,
    Outcome,
    PlanRequest,
    PlanResult,
    RingShape,
    RobotState,
    Trajectory,
)
from eaog.services.failure import Refused
from eaog.services.pr2.collision import ArmChecker
from eaog.services.pr2.grasp import (
    HANDOVER_CENTER,
    PREGRASP_DZ,
    compose,
    invert,
    opening_for_wall,
    rim_grasp,
)
from eaog.services.pr2.ik import ArmIK
from eaog.services.pr2.model import (
    ARM_AGENTS,
    BASE_JOINTS,
    HOME,
    Pr2,
    connect,
    gap_for_gripper_angle,
    prefix,
)
from eaog.services.pr2.scene import HanoiLayout, pose_from
from eaog.services.tmp_interface.state import (
    Held,
    PlanState,
    Transform,
    finger_joints,
    stacks_of,
    yaw_rotation,
)

#: Where each arm's shoulder is: candidate grasps are tried nearest first.
_SHOULDER = {"right_arm": (-0.05, -0.188, 1.09), "left_arm": (-0.05, 0.188, 1.09)}
_ANGLES = 12


class MotionPlanning(Protocol):
    def plan(self, request: PlanRequest) -> PlanResult: ...


class Robot(Protocol):
    def execute(self, request: ExecuteRequest) -> ExecuteAck: ...
    def measured_state(self) -> RobotState: ...


class KnowledgeBase(Protocol):
    def snapshot(self) -> KbSnapshot: ...
    def update(self, request: KbUpdate) -> KbUpdateResult: ...


class TmpConfig(msgspec.Struct, forbid_unknown_fields=True):
    planner: str = "RRTConnect"
    time_limit_s: float = 5.0
    grasp_candidates: int = 3  # grasp (or placement) angles planned before giving up
    ik_restarts: int = 15
    seed: int = 0
    home_after_place: bool = True
    #: Penetration the IK checks accept, as the motion planners do.
    tolerance_m: float = 0.001
    #: Distance free-space motions keep from objects: a held ring's pose is known to about a
    #: millimetre, and a plan that grazes it within the 1 mm tolerance stops the robot.
    transit_clearance_m: float = 0.005


@dataclass
class Motion:
    """One arm motion to a joint goal, and what the gripper does at its end."""

    agent: str
    goal: list[float]
    label: str
    gripper_after: GripperCommand = GripperCommand.NONE
    object_id: str | None = None
    gap: float | None = None  # finger gap RELEASE opens to
    transit: bool = False  # a free-space motion: keeps TmpConfig.transit_clearance_m
    trajectory: Trajectory | None = None


class TmpInterface:
    """Grounds, plans and executes hyper-arcs for the Hanoi PR2 (see the module docstring)."""

    def __init__(self, layout: HanoiLayout, kb: KnowledgeBase,
                 planners: Mapping[str, MotionPlanning], robot: Robot,
                 config: TmpConfig | None = None,
                 after_execution: Callable[[], None] | None = None) -> None:
        self.layout = layout
        self.kb = kb
        self.planners = dict(planners)
        self.robot = robot
        self.config = config or TmpConfig()
        self.after_execution = after_execution
        snapshot = kb.snapshot()
        self._client = connect()
        self._kin = Pr2(self._client, self_collision=False)  # IK and forward kinematics only
        self._ik = {a: ArmIK(self._kin, a, seed=self.config.seed + i)
                    for i, a in enumerate(ARM_AGENTS)}
        self._layout: tuple[object, ...] = ()
        self._checkers: dict[str, ArmChecker] = {}
        self._mirror(snapshot)
        self.joint_names = {a: self._kin.arm_joint_names(a) for a in ARM_AGENTS}
        self.handovers = 0
        self.ik_failures = 0
        self.back_offs = 0

    def close(self) -> None:
        for checker in self._checkers.values():
            checker.close()
        import pybullet as p

        p.disconnect(self._client)

    # --- the request ------------------------------------------------------------------------

    def _mirror(self, snapshot: KbSnapshot) -> None:
        """Rebuild the IK-check worlds when the KB's objects (not just their poses) changed,
        e.g. an obstacle newly known."""
        layout = tuple((o.object_id, o.shape) for o in snapshot.objects if o.shape is not None)
        if layout == self._layout:
            return
        for checker in self._checkers.values():
            checker.close()
        self._checkers = {a: ArmChecker(a, snapshot.objects, tolerance=self.config.tolerance_m)
                          for a in ARM_AGENTS}
        self._layout = layout

    def attempt(self, request: ActionRequest) -> ActionResult:
        """Ground and plan every action of the hyper-arc, then execute them (a retried
        request id is answered from the node's reply cache and never reaches this)."""
        snapshot = self.kb.snapshot()
        self._mirror(snapshot)
        state = PlanState.from_snapshot(snapshot, self.joint_names, self._initial_gaps(snapshot))
        self._adopt_held(snapshot, state)
        executed = state.copy()  # advanced motion by motion as the robot acknowledges them
        motions: list[Motion] = []
        attempts = 0
        planning_s = 0.0
        for index, action in enumerate(request.actions):
            try:
                planned, tries, seconds = self._ground_and_plan(request, index, action, state,
                                                                snapshot.revision)
            except Refused as failure:
                return ActionResult(request.request_id, Outcome.INFEASIBLE, failure.reason,
                                    index, failure.detail, planning_s, attempts)
            motions.extend(planned)
            attempts += tries
            planning_s += seconds
        for k, motion in enumerate(motions):
            assert motion.trajectory is not None
            ack = self.robot.execute(ExecuteRequest(
                request_id=f"{request.request_id}/x{k}", agent=motion.agent,
                trajectory=motion.trajectory, gripper_after=motion.gripper_after,
                object_id=motion.object_id, gripper_gap_m=motion.gap))
            if ack.outcome is not Outcome.SUCCEEDED:
                if ack.reason is FailureReason.EXECUTION_COLLISION:
                    self._back_off(f"{request.request_id}/x{k}", motion)
                # What ran before the failure stays done: record that world, not the plan's.
                self._record(request.request_id, executed)
                return ActionResult(request.request_id, Outcome.FAILED, ack.reason, None,
                                    f"{motion.label}: {ack.detail}", planning_s, attempts)
            self._advance(executed, motion)
        if any(a.kind is ActionKind.TAKE for a in request.actions):
            self.handovers += 1
        self._record(request.request_id, executed)
        return ActionResult(request.request_id, Outcome.SUCCEEDED, attempts=attempts,
                            motion_planning_s=planning_s)

    def _back_off(self, request_id: str, motion: Motion) -> None:
        """After the robot stopped short of a collision, retreat the way it came (through
        configurations it has just passed), so the next attempt does not start touching."""
        assert motion.trajectory is not None
        measured = self.robot.measured_state()
        joints = dict(zip(measured.joint_names, measured.joint_positions, strict=True))
        here = np.array([joints[n] for n in self.joint_names[motion.agent]])
        points = [np.array(pt) for pt in motion.trajectory.points]
        nearest = int(np.argmin([np.max(np.abs(pt - here)) for pt in points]))
        back = [pt.tolist() for pt in reversed(points[:nearest + 1])]
        self.robot.execute(ExecuteRequest(
            request_id=f"{request_id}/back", agent=motion.agent,
            trajectory=Trajectory(self.joint_names[motion.agent], back)))
        self.back_offs += 1

    # --- grounding each action --------------------------------------------------------------

    def _ground_and_plan(self, request: ActionRequest, index: int, action: Action,
                         state: PlanState, revision: int) -> tuple[list[Motion], int, float]:
        """Try the candidate groundings of one action, planning each, until one works."""
        candidates = self._candidates(action, state)
        attempts, seconds = 0, 0.0
        last = Refused(FailureReason.NO_IK, f"{action.label()}: no grasp with a valid IK "
                          "solution")
        tried = 0
        for build in candidates:
            trial = state.copy()
            try:
                motions = build(trial)
            except Refused as failure:
                self.ik_failures += 1
                last = failure
                continue
            tried += 1
            ok = True
            for k, motion in enumerate(motions):
                result = self._plan(request, index, k, tried, motion, trial, revision)
                attempts += result.attempts
                seconds += result.planning_s
                if result.outcome is not Outcome.SUCCEEDED or result.trajectory is None:
                    last = Refused(result.reason, f"{action.label()}: {motion.label}: "
                                      f"{result.detail or result.reason.value}")
                    ok = False
                    break
                motion.trajectory = result.trajectory
                self._advance(trial, motion)
            if ok:
                _replace(state, trial)
                return motions, attempts, seconds
            if tried >= self.config.grasp_candidates:
                break
        raise last

    def _candidates(self, action: Action, state: PlanState
                    ) -> list[Callable[[PlanState], list[Motion]]]:
        kind, agent = action.kind, action.agent
        if agent not in ARM_AGENTS:
            raise Refused(FailureReason.INVALID_REQUEST, f"{agent} is not an arm")
        obj_id = action.params.get("object", "")
        if obj_id not in state.objects:
            raise Refused(FailureReason.UNKNOWN_OBJECT, f"no object {obj_id!r} in the KB")
        if kind is ActionKind.PICK:
            return self._pick_candidates(agent, obj_id, action.params["at"], state)
        if kind is ActionKind.PLACE:
            return self._place_candidates(agent, obj_id, action.params["at"], state)
        if kind is ActionKind.GIVE:
            return self._give_candidates(agent, obj_id, state)
        if kind is ActionKind.TAKE:
            return self._take_candidates(agent, obj_id, action.params["from"], state)
        raise Refused(FailureReason.INVALID_REQUEST, f"the Hanoi PR2 cannot {kind.value}")

    def _held_ring(self, state: PlanState, agent: str, obj_id: str
                   ) -> tuple[Held, RingShape, float]:
        """What ``agent`` holds, if it is ``obj_id``: the grasp, the ring and its wall."""
        held = state.held.get(agent)
        if held is None or held.object_id != obj_id:
            raise Refused(FailureReason.NOT_HELD, f"{agent} does not hold {obj_id}")
        ring = self._ring(state, obj_id)
        return held, ring, ring.outer_radius - ring.inner_radius

    def _ring(self, state: PlanState, obj_id: str) -> RingShape:
        shape = state.objects[obj_id].shape
        if not isinstance(shape, RingShape):
            raise Refused(FailureReason.INVALID_REQUEST, f"{obj_id} is not a ring")
        return shape

    def _angles_near(self, agent: str, center: Sequence[float], radius: float) -> list[float]:
        """Rim angles, the one nearest the arm's shoulder first."""
        sx, sy, sz = _SHOULDER[agent]

        def distance(theta: float) -> float:
            x = center[0] + radius * math.cos(theta)
            y = center[1] + radius * math.sin(theta)
            return (x - sx) ** 2 + (y - sy) ** 2 + (center[2] - sz) ** 2

        return sorted((2 * math.pi * k / _ANGLES for k in range(_ANGLES)), key=distance)

    def _pick_candidates(self, agent: str, obj_id: str, rod: str, state: PlanState
                         ) -> list[Callable[[PlanState], list[Motion]]]:
        if state.held.get(agent) is not None:
            raise Refused(FailureReason.INVALID_REQUEST, f"{agent} already holds "
                             f"{state.held[agent].object_id}")
        stack = stacks_of(state, self.layout).get(rod.removeprefix("rod"), [])
        if not stack or stack[-1] != obj_id:
            raise Refused(FailureReason.INVALID_REQUEST, f"{obj_id} is not on top of {rod}")
        ring = self._ring(state, obj_id)
        center, orientation = state.poses[obj_id]
        wall = ring.outer_radius - ring.inner_radius
        lift_center = (center[0], center[1], self.layout.clear_z)

        def build(theta: float) -> Callable[[PlanState], list[Motion]]:
            def motions(trial: PlanState) -> list[Motion]:
                grasp, q_pre, q_grasp = self._reach_rim(agent, center, ring, theta, trial)
                tool_t_obj = compose(invert(grasp), (center, orientation))
                lifted = compose((lift_center, orientation), invert(tool_t_obj))
                q_lift = self._solve(agent, lifted, trial, seeds=[q_grasp],
                                     holding=Held(obj_id, tool_t_obj), gap=wall)
                return [Motion(agent, q_pre, f"approach {obj_id}", GripperCommand.RELEASE,
                               gap=opening_for_wall(wall), transit=True),
                        Motion(agent, q_grasp, f"descend to {obj_id}", GripperCommand.GRASP,
                               obj_id),
                        Motion(agent, q_lift, f"lift {obj_id} over {rod}")]
            return motions

        return [build(t) for t in self._angles_near(agent, center, ring.outer_radius)]

    def _place_candidates(self, agent: str, obj_id: str, rod: str, state: PlanState
                          ) -> list[Callable[[PlanState], list[Motion]]]:
        held, _, wall = self._held_ring(state, agent, obj_id)
        rod_name = rod.removeprefix("rod")
        if rod_name not in self.layout.rods:
            raise Refused(FailureReason.UNKNOWN_OBJECT, f"no rod {rod!r}")
        level = len(stacks_of(state, self.layout)[rod_name])
        target = self.layout.disk_center_on_rod(rod_name, level)
        above = (target[0], target[1], self.layout.clear_z)
        _, orientation = state.poses[obj_id]

        def build(yaw: float) -> Callable[[PlanState], list[Motion]]:
            def motions(trial: PlanState) -> list[Motion]:
                turned = _turn(orientation, yaw)
                tool_above = compose((above, turned), invert(held.tool_t_object))
                tool_down = compose((target, turned), invert(held.tool_t_object))
                q_above = self._solve(agent, tool_above, trial, seeds=[trial.arms[agent]],
                                      holding=held, gap=wall, transit=True)
                q_down = self._solve(agent, tool_down, trial, seeds=[q_above], holding=held,
                                     gap=wall)
                retreat = ((tool_down[0][0], tool_down[0][1], tool_down[0][2] + PREGRASP_DZ),
                           tool_down[1])
                placed = trial.copy()
                placed.held.pop(agent)
                placed.poses[obj_id] = (target, turned)
                placed.gaps[agent] = opening_for_wall(wall)
                q_back = self._solve(agent, retreat, placed, seeds=[q_down])
                out = [Motion(agent, q_above, f"carry {obj_id} over {rod}", transit=True),
                       Motion(agent, q_down, f"lower {obj_id} onto {rod}",
                              GripperCommand.RELEASE, obj_id, opening_for_wall(wall)),
                       Motion(agent, q_back, f"retreat from {rod}")]
                if self.config.home_after_place:
                    out.append(Motion(agent, list(HOME[agent]), "return home", transit=True))
                return out
            return motions

        def reach(yaw: float) -> float:
            tool = compose((target, _turn(orientation, yaw)), invert(held.tool_t_object))
            return self._reach_cost(agent, tool[0])

        yaws = sorted((2 * math.pi * k / _ANGLES for k in range(_ANGLES)), key=reach)
        return [build(y) for y in yaws]

    def _give_candidates(self, agent: str, obj_id: str, state: PlanState
                         ) -> list[Callable[[PlanState], list[Motion]]]:
        held, _, wall = self._held_ring(state, agent, obj_id)
        _, orientation = state.poses[obj_id]

        def build(yaw: float) -> Callable[[PlanState], list[Motion]]:
            def motions(trial: PlanState) -> list[Motion]:
                turned = _turn(orientation, yaw)
                tool = compose((HANDOVER_CENTER, turned), invert(held.tool_t_object))
                q = self._solve(agent, tool, trial, seeds=[trial.arms[agent]], holding=held,
                                gap=wall, transit=True)
                return [Motion(agent, q, f"present {obj_id} at the handover pose",
                               transit=True)]
            return motions

        def own_side(yaw: float) -> float:
            tool = compose((HANDOVER_CENTER, _turn(orientation, yaw)),
                           invert(held.tool_t_object))
            return self._reach_cost(agent, tool[0])

        yaws = sorted((2 * math.pi * k / _ANGLES for k in range(_ANGLES)), key=own_side)
        return [build(y) for y in yaws]

    def _take_candidates(self, agent: str, obj_id: str, giver: str, state: PlanState
                         ) -> list[Callable[[PlanState], list[Motion]]]:
        _, ring, wall = self._held_ring(state, giver, obj_id)
        if state.held.get(agent) is not None:
            raise Refused(FailureReason.INVALID_REQUEST, f"{agent} already holds "
                             f"{state.held[agent].object_id}")
        center, orientation = state.poses[obj_id]
        giver_tool = self._tool(giver, state.arms[giver], state.base)
        giver_angle = math.atan2(giver_tool[0][1] - center[1], giver_tool[0][0] - center[0])

        def build(theta: float) -> Callable[[PlanState], list[Motion]]:
            def motions(trial: PlanState) -> list[Motion]:
                grasp, q_pre, q_grasp = self._reach_rim(agent, center, ring, theta, trial)
                taken = trial.copy()
                taken.held.pop(giver)
                taken.held[agent] = Held(obj_id, compose(invert(grasp), (center, orientation)))
                taken.arms[agent] = q_grasp
                taken.gaps[agent] = wall
                taken.gaps[giver] = opening_for_wall(wall)
                giver_q = trial.arms[giver]
                back = ((giver_tool[0][0], giver_tool[0][1], giver_tool[0][2] + PREGRASP_DZ),
                        giver_tool[1])
                q_back = self._solve(giver, back, taken, seeds=[giver_q])
                return [Motion(agent, q_pre, f"approach {obj_id} in the {giver}'s hand",
                               GripperCommand.RELEASE, gap=opening_for_wall(wall), transit=True),
                        Motion(agent, q_grasp, f"take {obj_id}", GripperCommand.GRASP, obj_id),
                        Motion(giver, list(giver_q), f"{giver} lets go of {obj_id}",
                               GripperCommand.RELEASE, obj_id, opening_for_wall(wall)),
                        Motion(giver, q_back, f"{giver} withdraws"),
                        Motion(giver, list(HOME[giver]), f"{giver} returns home",
                               transit=True)]
            return motions

        def apart(theta: float) -> float:
            gap = abs((theta - giver_angle + math.pi) % (2 * math.pi) - math.pi)
            return -gap  # as far from the giver's fingers as possible

        thetas = sorted((2 * math.pi * k / _ANGLES for k in range(_ANGLES)),
                        key=lambda t: (apart(t), t))
        return [build(t) for t in thetas]

    # --- kinematics and checks --------------------------------------------------------------

    def _reach_rim(self, agent: str, center: Sequence[float], ring: RingShape, theta: float,
                   trial: PlanState) -> tuple[Transform, list[float], list[float]]:
        """Open the fingers for the ring's wall, and solve the pre-grasp above the rim at
        ``theta`` and the grasp itself: the grasp pose and both configurations."""
        grasp = rim_grasp(center, ring.outer_radius, ring.inner_radius, theta)
        pre = rim_grasp(center, ring.outer_radius, ring.inner_radius, theta, PREGRASP_DZ)
        trial.gaps[agent] = opening_for_wall(ring.outer_radius - ring.inner_radius)
        q_pre = self._solve(agent, pre, trial, seeds=[trial.arms[agent]], transit=True)
        return grasp, q_pre, self._solve(agent, grasp, trial, seeds=[q_pre])

    def _tool(self, agent: str, q: Sequence[float], base: Sequence[float]) -> Transform:
        """The tool pose of ``agent``'s arm at ``q`` with the base at ``base``."""
        self._kin.set_base(base)
        self._kin.set_arm(agent, q)
        return self._kin.tool_pose(agent)

    def _reach_cost(self, agent: str, position: Sequence[float]) -> float:
        sx, sy, sz = _SHOULDER[agent]
        return (position[0] - sx) ** 2 + (position[1] - sy) ** 2 + (position[2] - sz) ** 2

    def _sync(self, agent: str, state: PlanState, holding: Held | None, gap: float | None
              ) -> tuple[ArmChecker, dict[str, float]]:
        """Make ``agent``'s checker show ``state``, with ``holding`` in its hand; returns it
        and the joints it assumed for the rest of the robot."""
        checker = self._checkers[agent]
        checker.detach()
        other = next(a for a in ARM_AGENTS if a != agent)
        checker.set_other_held(state.held[other].object_id if other in state.held else None)
        joints, poses = state.overrides(agent)
        if gap is not None:
            joints.update(finger_joints(agent, gap))
        checker.set_joints(joints)
        for oid, pose in poses.items():
            checker.set_object_pose(oid, pose)
        if holding is not None:
            checker.attach_with_transform(holding.object_id, holding.tool_t_object)
        return checker, joints

    def _solve(self, agent: str, target: Transform, state: PlanState,
               seeds: Sequence[Sequence[float]] = (), holding: Held | None = None,
               gap: float | None = None, transit: bool = False) -> list[float]:
        checker, joints = self._sync(agent, state, holding, gap)
        checker.clearance = self.config.transit_clearance_m if transit else 0.0
        self._kin.set_joint_positions(joints)
        q = self._ik[agent].solve(target[0], target[1], seeds=[list(s) for s in seeds],
                                  restarts=self.config.ik_restarts, check=checker.valid,
                                  best_of=3)
        checker.detach()
        checker.clearance = 0.0
        if q is None:
            raise Refused(FailureReason.NO_IK, f"{agent}: no collision-free IK solution "
                             f"at {np.round(target[0], 3).tolist()}")
        return q

    # --- planning and bookkeeping -----------------------------------------------------------

    def _plan(self, request: ActionRequest, index: int, k: int, trial_no: int, motion: Motion,
              state: PlanState, revision: int) -> PlanResult:
        start = list(state.arms[motion.agent])
        plan_id = f"{request.request_id}/a{index}/c{trial_no}/m{k}"
        if np.allclose(start, motion.goal, atol=1e-9):  # a gripper command in place
            return PlanResult(plan_id, motion.agent, Outcome.SUCCEEDED, attempts=0,
                              trajectory=Trajectory(self.joint_names[motion.agent],
                                                    [start, list(motion.goal)]))
        joints, poses = state.overrides(motion.agent)
        held = state.held.get(motion.agent)
        attached = None
        if held is not None:
            attached = AttachedObject(held.object_id, pose_from(*held.tool_t_object))
            poses.pop(held.object_id, None)
        plan = PlanRequest(
            request_id=plan_id, agent=motion.agent, start=start, goal=JointGoal(list(motion.goal)),
            planner=self.config.planner, time_limit_s=self.config.time_limit_s,
            kb_revision=revision, attached=attached, seed=self.config.seed + k,
            object_poses=poses, joints=joints,
            clearance_m=self.config.transit_clearance_m if motion.transit else 0.0)
        return self.planners[motion.agent].plan(plan)

    def _advance(self, state: PlanState, motion: Motion) -> None:
        """The world after ``motion`` and its gripper command."""
        agent = motion.agent
        state.arms[agent] = list(motion.goal)
        tool = self._tool(agent, motion.goal, state.base)
        held = state.held.get(agent)
        if held is not None:
            state.poses[held.object_id] = compose(tool, held.tool_t_object)
        if motion.gripper_after is GripperCommand.GRASP and motion.object_id is not None:
            obj = motion.object_id
            state.held[agent] = Held(obj, compose(invert(tool), state.poses[obj]))
            state.gaps[agent] = self._ring(state, obj).outer_radius - \
                self._ring(state, obj).inner_radius
        elif motion.gripper_after is GripperCommand.RELEASE:
            state.held.pop(agent, None)
            if motion.gap is not None:
                state.gaps[agent] = motion.gap

    def _initial_gaps(self, snapshot: KbSnapshot) -> dict[str, float]:
        """Finger gaps as measured (inverse of ``gripper_angle_for_gap``)."""
        joints = dict(zip(snapshot.robot.joint_names, snapshot.robot.joint_positions,
                          strict=True))
        return {a: gap_for_gripper_angle(joints.get(f"{prefix(a)}_gripper_l_finger_joint", 0.0))
                for a in ARM_AGENTS}

    def _adopt_held(self, snapshot: KbSnapshot, state: PlanState) -> None:
        """Objects the KB says are in a gripper: recover their grasp from the arm's pose."""
        for obj in snapshot.objects:
            if obj.attached_to in ARM_AGENTS:
                tool = self._tool(obj.attached_to, state.arms[obj.attached_to], state.base)
                state.held[obj.attached_to] = Held(obj.object_id,
                                                   compose(invert(tool),
                                                           state.poses[obj.object_id]))
                ring = self._ring(state, obj.object_id)
                state.gaps[obj.attached_to] = ring.outer_radius - ring.inner_radius

    def _record(self, request_id: str, world: PlanState) -> None:
        """Write what was executed into the KB: measured joints, moved and held objects, and
        the facts ``on(disk, rod)`` and ``holding(arm, disk)``; then let perception look."""
        snapshot = self.kb.snapshot()
        measured = self.robot.measured_state()
        joints = dict(zip(measured.joint_names, measured.joint_positions, strict=True))
        world.base = [joints.get(n, v) for n, v in zip(BASE_JOINTS, world.base, strict=True)]
        for agent in ARM_AGENTS:  # an arm stopped short of its goal: held objects with it
            world.arms[agent] = [joints.get(n, v) for n, v in
                                 zip(self.joint_names[agent], world.arms[agent], strict=True)]
            held = world.held.get(agent)
            if held is not None:
                tool = self._tool(agent, world.arms[agent], world.base)
                world.poses[held.object_id] = compose(tool, held.tool_t_object)
        objects: list[ObjectState] = []
        for obj in snapshot.objects:
            if obj.object_id not in world.poses or obj.category != "disk":
                continue
            objects.append(msgspec.structs.replace(
                obj, pose=pose_from(*world.poses[obj.object_id]),
                attached_to=world.holder_of(obj.object_id)))
        old = [f for f in snapshot.facts if f.predicate in ("on", "holding")]
        new = [Fact("holding", [agent, h.object_id]) for agent, h in world.held.items()]
        for rod, stack in stacks_of(world, self.layout).items():
            new.extend(Fact("on", [oid, f"rod{rod}"]) for oid in stack)
        self.kb.update(KbUpdate(request_id=f"{request_id}/kb", source="tmp_interface",
                                remove_facts=old, add_facts=new, objects=objects,
                                robot=measured))
        if self.after_execution is not None:
            self.after_execution()


def _turn(orientation: Sequence[float], yaw: float) -> tuple[float, float, float, float]:
    """``orientation`` turned by ``yaw`` about the world's vertical axis."""
    return compose(((0.0, 0.0, 0.0), yaw_rotation(yaw)),
                   ((0.0, 0.0, 0.0), tuple(orientation)))[1]  # type: ignore[arg-type]


def _replace(state: PlanState, trial: PlanState) -> None:
    state.arms, state.gaps, state.held = trial.arms, trial.gaps, trial.held
    state.poses, state.objects = trial.poses, trial.objects
