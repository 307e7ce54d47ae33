"""A robot's holonomic base as a motion-planning agent: drives planned in SE(2).

A configuration is ``(x, y, yaw)`` of ``base_footprint`` on the floor. The world is the
knowledge base's (objects and the arms' joints, so the footprint is the robot as it stands:
arms tucked, or out holding something), mirrored in this planner's own pybullet client; a
configuration is valid when no link of the robot comes within ``clearance_m`` of an object.
OMPL plans in its ``SE2StateSpace`` (yaw wraps around), RRTConnect by default; the path comes
back densified so that consecutive waypoints are at most ``max_step_m`` / ``max_turn_rad``
apart, every one of them checked, as the robot will pass through them.

Outcomes as for the arms: SUCCEEDED with a trajectory over the base's joints; INFEASIBLE with
START_IN_COLLISION, GOAL_IN_COLLISION (naming the object in the way) or NO_PATH/TIMEOUT;
REJECTED for a request that cannot be planned as asked (INVALID_REQUEST).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from itertools import pairwise
from types import TracebackType

import msgspec
import ompl.base as ob
import ompl.geometric as og
import ompl.util as ou

from eaog.graphs.robot import RobotModel
from eaog.protocol.messages import (
    FailureReason,
    JointGoal,
    KbSnapshot,
    Outcome,
    PlanRequest,
    PlanResult,
    Trajectory,
)
from eaog.services.failure import Refused
from eaog.services.motion_planner.planning import planner_factory, seed_ompl, simplify_path
from eaog.services.pr2.footprint import OTHER_ROBOT, BaseChecker
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.pr2.others import OtherRobot


class BasePlannerConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    #: Where the base may drive: x and y bounds (m) of the room.
    bounds: tuple[float, float, float, float] = (-3.0, 3.0, -3.0, 3.0)
    #: Distance every link keeps from every object (m).
    clearance_m: float = 0.02
    #: Largest step between waypoints: along the floor (m) and in heading (rad).
    max_step_m: float = 0.05
    max_turn_rad: float = 0.1
    time_limit_s: float = 5.0
    planner: str = "RRTConnect"

    def __post_init__(self) -> None:
        x0, x1, y0, y1 = self.bounds
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"bounds must be (x_min, x_max, y_min, y_max), got {self.bounds}")
        if self.clearance_m < 0 or self.max_step_m <= 0 or self.max_turn_rad <= 0 \
                or self.time_limit_s <= 0:
            raise ValueError("clearance_m >= 0; max_step_m, max_turn_rad, time_limit_s > 0")
        planner_factory(self.planner)


def _unwrap(a: float, b: float) -> float:
    """``b`` moved by whole turns to within half a turn of ``a``."""
    return a + math.remainder(b - a, 2 * math.pi)


class BasePlanner:
    """Plans the base's drives in the world of the KB snapshots it is given."""

    def __init__(self, model: RobotModel, config: BasePlannerConfig | None = None, *,
                 robot_id: str | None = None,
                 others: Mapping[str, OtherRobot] | None = None) -> None:
        """``robot_id``: the robot's id in the scene (default its model's name); ``others``
        the scene's other robots, driven around as the KB last measured them."""
        if BASE_AGENT not in model.agents:
            raise ValueError(f"the {model.name}'s base is fixed: no base to plan for")
        self.model = model
        self.robot_id = robot_id or model.name
        self.config = config or BasePlannerConfig()
        self.agent = BASE_AGENT
        self.revision = -1
        self._world = BaseChecker(model, self.config.clearance_m, others)

    def close(self) -> None:
        self._world.close()

    def __enter__(self) -> BasePlanner:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()

    def update_world(self, snapshot: KbSnapshot) -> None:
        """Mirror the snapshot: objects, and the arms' joints (the robot as it stands)."""
        self._world.mirror(snapshot, self.robot_id)
        self.revision = snapshot.revision

    def in_the_way(self, pose: Sequence[float]) -> str | None:
        """The first object the robot at ``(x, y, yaw)`` comes too close to, or None."""
        return self._world.in_the_way(pose)

    # --- planning ---------------------------------------------------------------------------

    def plan(self, request: PlanRequest) -> PlanResult:
        began = time.perf_counter()
        try:
            start, goal = self._check(request)
        except Refused as refused:
            return self._result(request, Outcome.REJECTED, refused.reason, refused.detail)
        carried = {c.object_id: c.grasp for c in request.carried}
        with self._world.scenario(request.joints, request.object_poses, carried):
            for name, pose, reason in (("start", start, FailureReason.START_IN_COLLISION),
                                       ("goal", goal, FailureReason.GOAL_IN_COLLISION)):
                blocker = self.in_the_way(pose)
                if blocker is not None:
                    # A goal on another robot is free once that robot drives on: no room
                    # there now, as at a full place (the Task Planner puts the drive off).
                    on_robot = name == "goal" and blocker.startswith(OTHER_ROBOT)
                    return self._result(request, Outcome.INFEASIBLE,
                                        FailureReason.NO_ROOM if on_robot else reason,
                                        f"{name} {_fmt(pose)} is within "
                                        f"{self.config.clearance_m} m of {blocker}")
            if request.seed is not None:
                seed_ompl(request.seed)
            path, why = self._solve(start, goal, min(request.time_limit_s or
                                                      self.config.time_limit_s,
                                                      self.config.time_limit_s))
        planning_s = time.perf_counter() - began
        if path is None:
            reason = FailureReason.TIMEOUT if "timeout" in why.lower() else FailureReason.NO_PATH
            return self._result(request, Outcome.INFEASIBLE, reason, why, planning_s)
        return PlanResult(request_id=request.request_id, agent=BASE_AGENT,
                          outcome=Outcome.SUCCEEDED,
                          trajectory=Trajectory(list(self.model.base_joints),
                                                [list(q) for q in path]),
                          planning_s=planning_s, planner=self.config.planner)

    def _check(self, request: PlanRequest) -> tuple[tuple[float, ...], tuple[float, ...]]:
        if request.agent != BASE_AGENT:
            raise Refused(FailureReason.INVALID_REQUEST, f"this planner drives the base, not "
                          f"{request.agent}")
        if not isinstance(request.goal, JointGoal):
            raise Refused(FailureReason.INVALID_REQUEST, "the base plans to a JointGoal "
                          "(x, y, yaw)")
        start, goal = tuple(request.start), tuple(request.goal.positions)
        x0, x1, y0, y1 = self.config.bounds
        for name, q in (("start", start), ("goal", goal)):
            if len(q) != 3 or not all(math.isfinite(v) for v in q):
                raise Refused(FailureReason.INVALID_REQUEST, f"{name} must be 3 finite "
                              f"numbers (x, y, yaw), got {list(q)}")
            if not (x0 <= q[0] <= x1 and y0 <= q[1] <= y1):
                raise Refused(FailureReason.INVALID_REQUEST, f"{name} {_fmt(q)} is outside "
                              f"the room {self.config.bounds}")
        if self.revision < 0:
            raise Refused(FailureReason.STALE_REVISION, "no world yet (no KB snapshot)")
        unknown = self._world.unknown([*request.object_poses,
                                       *(c.object_id for c in request.carried)])
        if unknown:
            raise Refused(FailureReason.UNKNOWN_OBJECT, f"no objects {unknown} in the world "
                          f"at KB revision {self.revision}")
        bad = sorted(n for n in request.joints if not self._world.has_joint(n))
        if bad:
            raise Refused(FailureReason.INVALID_REQUEST,
                          f"the {self.model.name} has no joints {bad}")
        return start, goal

    def _solve(self, start: tuple[float, ...], goal: tuple[float, ...], time_limit_s: float
               ) -> tuple[list[tuple[float, float, float]] | None, str]:
        ou.setLogLevel(ou.LOG_WARN)  # OMPL's default (debug) would fill the service's output
        space = ob.SE2StateSpace()
        bounds = ob.RealVectorBounds(2)
        x0, x1, y0, y1 = self.config.bounds
        bounds.setLow(0, x0)
        bounds.setHigh(0, x1)
        bounds.setLow(1, y0)
        bounds.setHigh(1, y1)
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        setup.setStateValidityChecker(
            lambda s: self.in_the_way((s.getX(), s.getY(), s.getYaw())) is None)
        info = setup.getSpaceInformation()
        info.setStateValidityCheckingResolution(
            self.config.max_step_m / max(x1 - x0, y1 - y0))
        setup.setPlanner(planner_factory(self.config.planner)(info))
        states = []
        for q in (start, goal):
            state = space.allocState()
            state.setX(q[0])
            state.setY(q[1])
            state.setYaw((q[2] + math.pi) % (2 * math.pi) - math.pi)  # SO(2): [-pi, pi)
            states.append(state)
        setup.setStartAndGoalStates(states[0], states[1])
        status = setup.solve(time_limit_s)
        if not setup.haveExactSolutionPath():
            return None, f"{self.config.planner}: {status.asString()}"
        simplify_path(setup)
        corners = [(s.getX(), s.getY(), s.getYaw()) for s in setup.getSolutionPath().getStates()]
        corners[0], corners[-1] = (start[0], start[1], start[2]), (goal[0], goal[1], goal[2])
        path = self._densify(corners)
        for q in path:
            blocker = self.in_the_way(q)
            if blocker is not None:
                return None, (f"{self.config.planner}: the path grazes {blocker} between "
                              "the states OMPL checked")
        return path, ""

    def _densify(self, corners: list[tuple[float, float, float]]
                 ) -> list[tuple[float, float, float]]:
        """Waypoints at most a step apart, turning the short way round (yaw unwrapped)."""
        out = [corners[0]]
        for a, b in pairwise(corners):
            yaw_b = _unwrap(out[-1][2], b[2])
            pieces = max(1, math.ceil(max(math.dist(a[:2], b[:2]) / self.config.max_step_m,
                                          abs(yaw_b - out[-1][2]) / self.config.max_turn_rad)))
            ax, ay, ayaw = out[-1]
            out.extend((ax + (b[0] - ax) * k / pieces, ay + (b[1] - ay) * k / pieces,
                        ayaw + (yaw_b - ayaw) * k / pieces) for k in range(1, pieces + 1))
        return out

    def _result(self, request: PlanRequest, outcome: Outcome, reason: FailureReason,
                detail: str, planning_s: float = 0.0) -> PlanResult:
        return PlanResult(request_id=request.request_id, agent=BASE_AGENT, outcome=outcome,
                          reason=reason, planning_s=planning_s, planner=self.config.planner,
                          detail=detail)


def _fmt(q: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in q) + ")"
