"""Rings on rods (the Tower of Hanoi): rim grasps, rod placements, handovers.

A ring is pinched across its wall from above at one of its rim angles (nearest the arm's
shoulder first), lifted over the rods, lowered onto a rod's stack and released. A handover
presents the ring at the handover pose and the other hand pinches the rim on the side
farthest from the giver's fingers. The task's own rule lives here: only the top ring of a
rod can be picked, and a ring is placed on top of the rod's stack (``HanoiLayout``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from eaog.graphs.scene import BELIEF_MARGIN_M
from eaog.protocol.messages import (
    Action,
    ActionKind,
    Fact,
    FailureReason,
    GripperCommand,
    ObjectState,
    RingShape,
)
from eaog.services.failure import Refused
from eaog.services.pr2.grasp import (
    PREGRASP_DZ,
    compose,
    invert,
    opening_for_wall,
)
from eaog.services.pr2.model import max_gripper_gap
from eaog.services.pr2.scene import HanoiLayout
from eaog.services.tmp_interface.reach import Reach
from eaog.services.tmp_interface.skills import Candidate
from eaog.services.tmp_interface.skills.ring_grasp import rim_grasp
from eaog.services.tmp_interface.state import (
    Held,
    Motion,
    PlanState,
    Step,
    Transform,
    stacks_of,
    turn,
)

#: Rim angles (and placement headings) tried per ring.
ANGLES = 12
_KINDS = frozenset({ActionKind.PICK, ActionKind.PLACE, ActionKind.GIVE, ActionKind.TAKE})



class RingSkill:
    """Pick, place, give and take rings on the rods of ``layout``."""

    def __init__(self, reach: Reach, layout: HanoiLayout, home_after_place: bool = True
                 ) -> None:
        self.reach = reach
        self.layout = layout
        self.home_after_place = home_after_place

    def handles(self, action: Action, state: PlanState) -> bool:
        obj = state.objects.get(action.params.get("object", ""))
        return action.kind in _KINDS and obj is not None and isinstance(obj.shape, RingShape)

    def covers(self, obj: ObjectState) -> bool:
        return isinstance(obj.shape, RingShape)

    def facts(self, world: PlanState) -> list[Fact]:
        return [Fact("on", [oid, f"rod{rod}"])
                for rod, stack in stacks_of(world, self.layout).items() for oid in stack]

    def off_place(self, world: PlanState, oid: str, place: str) -> float | None:
        """How far a ring rests off the axis of rod ``place``, past ``on_rod_m`` less the
        belief's margin: threaded on the rod (its stack counts it), but no tower stands
        straight on it."""
        rod = self.layout.rods.get(place.removeprefix("rod"))
        if rod is None or world.holder_of(oid) is not None:
            return None
        x, y, _ = world.poses[oid][0]
        off = math.hypot(x - rod[0], y - rod[1])
        return off if off > self.layout.on_rod_m - BELIEF_MARGIN_M else None

    def candidates(self, action: Action, state: PlanState, after: Sequence[Action]
                   ) -> Sequence[Candidate]:
        agent, obj_id = action.agent, action.params["object"]
        if agent not in self.reach.model.arm_agents:
            raise Refused(FailureReason.INVALID_REQUEST, f"{agent} is not an arm")
        if action.kind is ActionKind.PICK:
            return self._pick(agent, obj_id, action.params["at"], state)
        if action.kind is ActionKind.PLACE:
            return self._place(agent, obj_id, action.params["at"], state)
        if action.kind is ActionKind.GIVE:
            return self._give(agent, obj_id, state)
        return self._take(agent, obj_id, action.params["from"], state)

    # --- the four actions -------------------------------------------------------------------

    def _pick(self, agent: str, obj_id: str, rod: str, state: PlanState
              ) -> list[Candidate]:
        if state.held.get(agent) is not None:
            raise Refused(FailureReason.INVALID_REQUEST, f"{agent} already holds "
                          f"{state.held[agent].object_id}")
        stack = stacks_of(state, self.layout).get(rod.removeprefix("rod"), [])
        if not stack or stack[-1] != obj_id:
            raise Refused(FailureReason.INVALID_REQUEST, f"{obj_id} is not on top of {rod}")
        ring = _ring(state, obj_id)
        center, orientation = state.poses[obj_id]
        wall = ring.outer_radius - ring.inner_radius
        lift_center = (center[0], center[1], self.layout.clear_z)

        def build(theta: float) -> Candidate:
            def steps(trial: PlanState) -> list[Step]:
                grasp, q_pre, q_grasp = self._reach_rim(agent, center, ring, theta, trial)
                tool_t_obj = compose(invert(grasp), (center, orientation))
                lifted = compose((lift_center, orientation), invert(tool_t_obj))
                q_lift = self.reach.solve(agent, lifted, trial, seeds=[q_grasp],
                                          holding=Held(obj_id, tool_t_obj), gap=wall)
                return [Motion(agent, q_pre, f"approach {obj_id}", GripperCommand.RELEASE,
                               gap=self._open(wall), transit=True),
                        Motion(agent, q_grasp, f"descend to {obj_id}", GripperCommand.GRASP,
                               obj_id),
                        Motion(agent, q_lift, f"lift {obj_id} over {rod}")]
            return steps

        return [build(t) for t in self._angles_near(agent, center, ring.outer_radius, state)]

    def _place(self, agent: str, obj_id: str, rod: str, state: PlanState
               ) -> list[Candidate]:
        held, _, wall = _held_ring(state, agent, obj_id)
        rod_name = rod.removeprefix("rod")
        if rod_name not in self.layout.rods:
            raise Refused(FailureReason.UNKNOWN_OBJECT, f"no rod {rod!r}")
        level = len(stacks_of(state, self.layout)[rod_name])
        target = self.layout.disk_center_on_rod(rod_name, level)
        above = (target[0], target[1], self.layout.clear_z)
        _, orientation = state.poses[obj_id]

        def build(yaw: float) -> Candidate:
            def steps(trial: PlanState) -> list[Step]:
                turned = turn(orientation, yaw)
                tool_above = compose((above, turned), invert(held.tool_t_object))
                tool_down = compose((target, turned), invert(held.tool_t_object))
                q_above = self.reach.solve(agent, tool_above, trial, seeds=[trial.arms[agent]],
                                           holding=held, gap=wall, transit=True)
                q_down = self.reach.solve(agent, tool_down, trial, seeds=[q_above],
                                          holding=held, gap=wall)
                retreat = ((tool_down[0][0], tool_down[0][1], tool_down[0][2] + PREGRASP_DZ),
                           tool_down[1])
                placed = trial.copy()
                placed.held.pop(agent)
                placed.poses[obj_id] = (target, turned)
                placed.gaps[agent] = self._open(wall)
                q_back = self.reach.solve(agent, retreat, placed, seeds=[q_down])
                out: list[Step] = [
                    Motion(agent, q_above, f"carry {obj_id} over {rod}", transit=True),
                    Motion(agent, q_down, f"lower {obj_id} onto {rod}",
                           GripperCommand.RELEASE, obj_id, self._open(wall)),
                    Motion(agent, q_back, f"retreat from {rod}", after_effect=True)]
                if self.home_after_place:
                    out.append(Motion(agent, list(self._home(agent)), "return home", transit=True,
                                      after_effect=True))
                return out
            return steps

        def reach(yaw: float) -> float:
            tool = compose((target, turn(orientation, yaw)), invert(held.tool_t_object))
            return self.reach.reach_cost(agent, tool[0], state.base)

        yaws = sorted((2 * math.pi * k / ANGLES for k in range(ANGLES)), key=reach)
        return [build(y) for y in yaws]

    def _give(self, agent: str, obj_id: str, state: PlanState) -> list[Candidate]:
        held, _, wall = _held_ring(state, agent, obj_id)
        _, orientation = state.poses[obj_id]
        center = self._handover_center(state)

        def build(yaw: float) -> Candidate:
            def steps(trial: PlanState) -> list[Step]:
                tool = compose((center, turn(orientation, yaw)), invert(held.tool_t_object))
                q = self.reach.solve(agent, tool, trial, seeds=[trial.arms[agent]],
                                     holding=held, gap=wall, transit=True)
                return [Motion(agent, q, f"present {obj_id} at the handover pose",
                               transit=True)]
            return steps

        def own_side(yaw: float) -> float:
            tool = compose((center, turn(orientation, yaw)), invert(held.tool_t_object))
            return self.reach.reach_cost(agent, tool[0], state.base)

        yaws = sorted((2 * math.pi * k / ANGLES for k in range(ANGLES)), key=own_side)
        return [build(y) for y in yaws]

    def _take(self, agent: str, obj_id: str, giver: str, state: PlanState
              ) -> list[Candidate]:
        _, ring, wall = _held_ring(state, giver, obj_id)
        if state.held.get(agent) is not None:
            raise Refused(FailureReason.INVALID_REQUEST, f"{agent} already holds "
                          f"{state.held[agent].object_id}")
        center, orientation = state.poses[obj_id]
        giver_tool = self.reach.tool(giver, state.arms[giver], state.base)
        giver_angle = math.atan2(giver_tool[0][1] - center[1], giver_tool[0][0] - center[0])

        def build(theta: float) -> Candidate:
            def steps(trial: PlanState) -> list[Step]:
                grasp, q_pre, q_grasp = self._reach_rim(agent, center, ring, theta, trial)
                taken = trial.copy()
                taken.held.pop(giver)
                taken.held[agent] = Held(obj_id, compose(invert(grasp), (center, orientation)))
                taken.arms[agent] = q_grasp
                taken.gaps[agent] = wall
                taken.gaps[giver] = self._open(wall)
                giver_q = trial.arms[giver]
                back = ((giver_tool[0][0], giver_tool[0][1], giver_tool[0][2] + PREGRASP_DZ),
                        giver_tool[1])
                q_back = self.reach.solve(giver, back, taken, seeds=[giver_q])
                return [Motion(agent, q_pre, f"approach {obj_id} in the {giver}'s hand",
                               GripperCommand.RELEASE, gap=self._open(wall), transit=True),
                        Motion(agent, q_grasp, f"take {obj_id}", GripperCommand.GRASP, obj_id),
                        Motion(giver, list(giver_q), f"{giver} lets go of {obj_id}",
                               GripperCommand.RELEASE, obj_id, self._open(wall)),
                        Motion(giver, q_back, f"{giver} withdraws", after_effect=True),
                        Motion(giver, list(self._home(giver)), f"{giver} returns home",
                               after_effect=True, transit=True)]
            return steps

        def apart(theta: float) -> float:
            gap = abs((theta - giver_angle + math.pi) % (2 * math.pi) - math.pi)
            return -gap  # as far from the giver's fingers as possible

        thetas = sorted((2 * math.pi * k / ANGLES for k in range(ANGLES)),
                        key=lambda t: (apart(t), t))
        return [build(t) for t in thetas]

    # --- geometry ---------------------------------------------------------------------------

    def _home(self, agent: str) -> tuple[float, ...]:
        return self.reach.model.arm(agent).home

    def _open(self, wall: float) -> float:
        """The opening for a ring's ``wall``, within what the grippers open."""
        return opening_for_wall(wall, max_gripper_gap(self.reach.model))

    def _handover_center(self, state: PlanState) -> tuple[float, float, float]:
        """The handover pose's centre: the robot file's ``handover``, wherever the base
        stands; refused for a robot whose file names none."""
        model = self.reach.model
        if model.handover is None:
            raise Refused(FailureReason.INVALID_REQUEST, f"the {model.name} hands nothing "
                          "over: its robot file names no handover point ([robot] handover)")
        x, y, yaw = state.base
        hx, hy, hz = model.handover
        return (x + hx * math.cos(yaw) - hy * math.sin(yaw),
                y + hx * math.sin(yaw) + hy * math.cos(yaw), hz)

    def _angles_near(self, agent: str, center: Sequence[float], radius: float,
                     state: PlanState) -> list[float]:
        """Rim angles, the one nearest the arm's shoulder first."""
        def distance(theta: float) -> float:
            point = (center[0] + radius * math.cos(theta), center[1] + radius * math.sin(theta),
                     center[2])
            return self.reach.reach_cost(agent, point, state.base)

        return sorted((2 * math.pi * k / ANGLES for k in range(ANGLES)), key=distance)

    def _reach_rim(self, agent: str, center: Sequence[float], ring: RingShape, theta: float,
                   trial: PlanState) -> tuple[Transform, list[float], list[float]]:
        """Solve the pre-grasp above the rim at ``theta`` and the grasp itself: the grasp
        pose and both configurations. The approach runs with the fingers as they are (the
        robot opens them for the wall at its end, as ``WorldModel.advance`` and the robot
        both say), so only the grasp is solved with them open: planning the approach with
        fingers the robot does not have let it graze a ring held at the handover."""
        clear = (ring.thickness, self.reach.model.arm(agent).gripper.fingertip_reach)
        grasp = rim_grasp(center, ring.outer_radius, ring.inner_radius, theta, clear=clear)
        pre = rim_grasp(center, ring.outer_radius, ring.inner_radius, theta, PREGRASP_DZ,
                        clear=clear)
        q_pre = self.reach.solve(agent, pre, trial, seeds=[trial.arms[agent]], transit=True)
        opening = self._open(ring.outer_radius - ring.inner_radius)
        return grasp, q_pre, self.reach.solve(agent, grasp, trial, seeds=[q_pre], gap=opening)


def _ring(state: PlanState, obj_id: str) -> RingShape:
    shape = state.objects[obj_id].shape
    if not isinstance(shape, RingShape):
        raise Refused(FailureReason.INVALID_REQUEST, f"{obj_id} is not a ring")
    return shape


def _held_ring(state: PlanState, agent: str, obj_id: str) -> tuple[Held, RingShape, float]:
    """What ``agent`` holds, if it is ``obj_id``: the grasp, the ring and its wall."""
    held = state.held.get(agent)
    if held is None or held.object_id != obj_id:
        raise Refused(FailureReason.NOT_HELD, f"{agent} does not hold {obj_id}")
    ring = _ring(state, obj_id)
    return held, ring, ring.outer_radius - ring.inner_radius
