"""The motion planner service's domain core for one arm agent: plans joint-space motions in
a collision world mirrored from the knowledge base (never from the simulator).

Its node (``node.py``) mirrors ``eaog/kb/snapshot`` into :meth:`MotionPlanner.update_world`
and serves ``eaog/mp/{robot}/{agent}/plan`` with :meth:`MotionPlanner.plan`; a retried request id
is answered from the node's reply cache, so this core never sees it twice.

Outcomes: SUCCEEDED with a trajectory; INFEASIBLE when the start or goal collides or no path
was found in time (sampling planners cannot prove there is none, so TIMEOUT is infeasible
too); REJECTED for requests that cannot be planned as asked (INVALID_REQUEST, UNKNOWN_OBJECT,
STALE_REVISION); FAILED when planning itself broke. Every result that is not a success says
why in words in its ``detail``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from types import TracebackType

import msgspec

from eaog.graphs.robot import RobotModel
from eaog.protocol.messages import (
    FailureReason,
    JointGoal,
    KbSnapshot,
    Outcome,
    PlanRequest,
    PlanResult,
    PoseGoal,
    Trajectory,
)
from eaog.services.failure import Refused
from eaog.services.motion_planner.planning import (
    DEFAULT_PLANNER,
    PLANNERS,
    JointPathResult,
    UnknownPlanner,
    free_start,
    plan_joint_path,
)
from eaog.services.pr2.collision import ArmChecker
from eaog.services.pr2.others import OtherRobot
from eaog.services.pr2.scene import pose_tuple

_log = logging.getLogger(__name__)


class MotionPlannerConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The service's settings (a config file: unknown keys are errors)."""

    #: Used when a request names no planner ("").
    planner: str = DEFAULT_PLANNER
    #: Motion checking step (rad); None: the arm's own step (its ``step_rad``), see
    #: ``plan_joint_path``.
    check_step_rad: float | None = None
    #: Used when a request gives no positive time limit.
    time_limit_s: float = 5.0
    #: Requests may ask for less, never for more.
    max_time_limit_s: float = 30.0
    #: Off here turns simplification off for every request.
    simplify: bool = True
    #: Return the straight segment when it is free, before running the planner.
    try_direct: bool = True
    #: Largest joint-space step between trajectory waypoints (rad).
    max_step: float = 0.05
    #: Penetration below this depth (m) is contact, not collision.
    tolerance_m: float = 0.001
    #: A start this shallow in collision (m) is left for a free configuration nearby,
    #: searched within ``start_jiggle_rad`` per joint (``free_start``): a disk pushed
    #: against a hand is believed a millimetre inside its finger, and every plan of that
    #: arm failed ``start_in_collision`` until the depth bound (MoveIt's planning adapter
    #: FixStartStateCollision does the same). 0: never.
    start_slack_m: float = 0.003
    start_jiggle_rad: float = 0.05

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(str(UnknownPlanner(self.planner)))
        if self.check_step_rad is not None and not 0 < self.check_step_rad <= 0.2:
            raise ValueError(f"check_step_rad must be in (0, 0.2], got {self.check_step_rad}")
        if not 0 < self.time_limit_s <= self.max_time_limit_s:
            raise ValueError("need 0 < time_limit_s <= max_time_limit_s")
        if self.max_step <= 0 or self.tolerance_m < 0:
            raise ValueError("max_step must be positive, tolerance_m >= 0")


class PlannerStats(msgspec.Struct, frozen=True):
    """What one agent's planner has done: ``attempts`` are requests that reached planning,
    ``failures`` those of them without a path; ``planning_s`` sums their time."""

    agent: str
    requests: int = 0
    attempts: int = 0
    successes: int = 0
    failures: int = 0
    rejected: int = 0
    planning_s: float = 0.0
    reasons: dict[str, int] = {}


class MotionPlanner:
    """Plans ``agent``'s arm motions for ``PlanRequest``s in a world built from KB snapshots.

    Each request plans in the KB's world changed by the request's ``object_poses``,
    ``joints`` and ``attached`` object; the world is put back afterwards, so requests do not
    leak into one another. The request alone says what the hands hold (``attached`` for this
    arm, ``other_held`` for the other, whose contacts with what it holds are not
    collisions): a request planned ahead of execution may start after a grasp or a release
    the KB has not seen yet, so the KB's ``attached_to`` is only a pose. That also makes the
    answer a function of the request, so a plan made ahead is the plan asked later.
    """

    def __init__(self, model: RobotModel, agent: str,
                 config: MotionPlannerConfig | None = None, *,
                 robot_id: str | None = None,
                 others: Mapping[str, OtherRobot] | None = None) -> None:
        """``robot_id``: the robot's id in the scene (default its model's name); ``others``
        the scene's other robots, planned around as the KB last measured them."""
        if agent not in model.arm_agents:
            raise ValueError(f"no motion planner for {agent!r}; the {model.name}'s arms: "
                             f"{', '.join(model.arm_agents)}")
        self.model = model
        self.agent = agent
        self.robot_id = robot_id or model.name
        self.others = dict(others or {})
        #: The arm's controller step (rad): what the robot passes through.
        self.step_rad = model.arm(agent).step_rad
        self.config = config or MotionPlannerConfig()
        self.revision = -1
        self._world: ArmChecker | None = None
        self._layout: tuple[tuple[str, object], ...] = ()
        self._stats = PlannerStats(agent=agent)

    # --- lifetime ---------------------------------------------------------------------------

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None

    def __enter__(self) -> MotionPlanner:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()

    # --- the world --------------------------------------------------------------------------

    @property
    def world(self) -> ArmChecker | None:
        """The collision world (for inspection and tests; mutate it only through requests)."""
        return self._world

    @property
    def stats(self) -> PlannerStats:
        return self._stats

    def update_world(self, snapshot: KbSnapshot) -> None:
        """Mirror a KB snapshot: objects, the robot's joints and the other robots' (who
        holds what comes with each request). Bodies are rebuilt only when the set of
        objects or their shapes changed; otherwise they are moved. Raises ValueError for
        joints the robot does not have."""
        layout = tuple((o.object_id, o.shape) for o in snapshot.objects if o.shape is not None)
        joints = snapshot.joints(self.robot_id)
        world = self._world
        if world is None or layout != self._layout:
            self.close()
            world = ArmChecker(self.model, self.agent, snapshot.objects,
                               tolerance=self.config.tolerance_m, others=self.others)
            self._world, self._layout = world, layout
        world.set_other_robots({rid: snapshot.joints(rid) for rid in self.others})
        world.detach()
        world.set_other_held(None)
        for obj in snapshot.objects:
            if obj.shape is not None:
                world.set_object_pose(obj.object_id, obj.pose)
        world.set_joints(joints)
        self.revision = snapshot.revision

    # --- planning ---------------------------------------------------------------------------

    def plan(self, request: PlanRequest) -> PlanResult:
        """Plan ``request``; a result that is not a success says why in its ``detail``."""
        result, detail = self._plan(request)
        if detail and result.outcome is not Outcome.SUCCEEDED:
            result = msgspec.structs.replace(result, detail=detail)
        if result.outcome is not Outcome.SUCCEEDED:
            _log.info("%s %s: %s %s: %s", self.agent, request.request_id, result.outcome,
                      result.reason, detail)
        return result

    def _plan(self, request: PlanRequest) -> tuple[PlanResult, str]:
        planner = request.planner or self.config.planner

        def rejected(reason: FailureReason, detail: str) -> tuple[PlanResult, str]:
            self._count(requests=1, rejected=1, reason=reason)
            return self._result(request, Outcome.REJECTED, reason, planner=planner), detail

        world = self._world
        if request.agent != self.agent:
            return rejected(FailureReason.INVALID_REQUEST,
                            f"request for {request.agent!r} sent to the {self.agent} planner")
        if world is None or request.kb_revision > self.revision:
            return rejected(FailureReason.STALE_REVISION,
                            f"the world is at KB revision {self.revision}, the request needs "
                            f"{request.kb_revision}")
        if isinstance(request.goal, PoseGoal):
            return rejected(FailureReason.INVALID_REQUEST,
                            "PoseGoal is not supported: the TMP Interface solves IK and sends "
                            "a JointGoal")
        if planner not in PLANNERS:
            return rejected(FailureReason.INVALID_REQUEST, str(UnknownPlanner(planner)))
        goal: JointGoal = request.goal
        asked = request.time_limit_s if request.time_limit_s > 0 else self.config.time_limit_s
        time_limit = min(asked, self.config.max_time_limit_s)
        lower, upper = (v.tolist() for v in world.robot.limits(self.agent))
        began = time.perf_counter()

        def plan_from(start: Sequence[float]) -> JointPathResult:
            return plan_joint_path(
                lower, upper, start, goal.positions, world.valid, planner=planner,
                time_limit_s=time_limit,
                check_step=self.config.check_step_rad or self.step_rad,
                execution_step=self.step_rad,
                simplify=self.config.simplify and request.simplify, seed=request.seed,
                max_step=self.config.max_step, try_direct=self.config.try_direct)

        try:
            with self._scenario(world, request):
                path = plan_from(request.start)
                detail = path.detail
                if path.reason is FailureReason.START_IN_COLLISION:
                    pairs = world.colliding_pairs(request.start)
                    detail += f": {pairs[:4]}"
                    free = (free_start(request.start, lower, upper, world.valid,
                                       self.config.start_jiggle_rad, request.seed)
                            if pairs and -pairs[0][2] <= self.config.start_slack_m
                            and world.valid(goal.positions) else None)
                    if free is not None:
                        path = plan_from(free)
                        if path.ok:
                            path = dataclasses.replace(
                                path, path=[tuple(request.start), *path.path],
                                detail=f"started {-pairs[0][2] * 1000:.1f} mm into "
                                       f"{pairs[0][0]} / {pairs[0][1]}: left it for a "
                                       "free configuration nearby")
                        detail = path.detail
                elif path.reason is FailureReason.GOAL_IN_COLLISION:
                    detail += f": {world.colliding_pairs(goal.positions)[:4]}"
        except Refused as bad:
            return rejected(bad.reason, bad.detail)
        except Exception as error:  # a broken request must not take the service down
            _log.exception("%s %s: planning failed", self.agent, request.request_id)
            self._count(requests=1, attempts=1, failures=1,
                        planning_s=time.perf_counter() - began)
            return (self._result(request, Outcome.FAILED, FailureReason.NONE, planner=planner),
                    f"planning failed: {error!r}")
        spent = path.planning_s + path.simplify_s
        if path.reason is FailureReason.INVALID_REQUEST:
            return rejected(path.reason, path.detail)
        if not path.ok:
            self._count(requests=1, attempts=1, failures=1, planning_s=spent, reason=path.reason)
            return (self._result(request, Outcome.INFEASIBLE, path.reason, planner=planner,
                                 planning_s=spent), detail)
        self._count(requests=1, attempts=1, successes=1, planning_s=spent)
        trajectory = Trajectory(joint_names=world.robot.arm_joint_names(self.agent),
                                points=[list(q) for q in path.path])
        return (self._result(request, Outcome.SUCCEEDED, FailureReason.NONE, planner=planner,
                             planning_s=spent, trajectory=trajectory), path.detail)

    @contextmanager
    def _scenario(self, world: ArmChecker, request: PlanRequest) -> Iterator[None]:
        """The KB's world as the request says the motion starts, restored on exit."""
        for object_id in (*request.object_poses, *request.keep_clear,
                          *([request.attached.object_id] if request.attached else []),
                          *([request.other_held] if request.other_held else [])):
            if object_id not in world.bodies:
                raise Refused(FailureReason.UNKNOWN_OBJECT,
                                f"no object {object_id!r} in the world at KB revision "
                                f"{self.revision}")
        unknown = sorted(n for n in request.joints if not world.robot.has_joint(n))
        if unknown:
            raise Refused(FailureReason.INVALID_REQUEST,
                          f"the {self.model.name} has no joints {unknown}")
        saved_poses = {oid: world.object_pose(oid) for oid in request.object_poses}
        saved_joints = world.joint_positions(list(request.joints))
        if not 0.0 <= request.clearance_m <= 0.02:
            raise Refused(FailureReason.INVALID_REQUEST, f"clearance {request.clearance_m} m "
                            "outside [0, 0.02] (contacts are reported only that far)")
        if not 0.0 <= request.held_clearance_m <= 0.02:
            raise Refused(FailureReason.INVALID_REQUEST, f"held clearance "
                          f"{request.held_clearance_m} m outside [0, 0.02]")
        world.clearance = request.clearance_m
        world.held_clearance = request.held_clearance_m
        world.keep_clear = frozenset(request.keep_clear)
        world.set_other_held(request.other_held)
        try:
            for object_id, pose in request.object_poses.items():
                world.set_object_pose(object_id, pose)
            world.set_joints(request.joints)
            if request.attached is not None:
                world.attach_with_transform(request.attached.object_id,
                                            pose_tuple(request.attached.grasp))
            if world.held_clearance > 0:
                world.held_touching = world.touching_held(request.start)
            if (world.clearance > 0 or world.held_clearance > 0) and \
                    not world.valid(request.start):
                # Already closer than the clearance (say, after a stopped execution): keep
                # only the contact tolerance, or the arm could never move away.
                world.clearance = world.held_clearance = 0.0
            yield
        finally:
            world.clearance = world.held_clearance = 0.0
            world.held_touching = frozenset()
            world.keep_clear = frozenset()
            world.set_other_held(None)
            world.detach()
            world.set_joints(saved_joints)
            for object_id, saved in saved_poses.items():
                world.set_object_pose(object_id, saved)

    def _result(self, request: PlanRequest, outcome: Outcome, reason: FailureReason,
                planner: str | None = None, planning_s: float = 0.0,
                trajectory: Trajectory | None = None) -> PlanResult:
        return PlanResult(request_id=request.request_id, agent=self.agent, outcome=outcome,
                          reason=reason, trajectory=trajectory, planning_s=planning_s,
                          planner=planner or request.planner)

    def _count(self, requests: int = 0, attempts: int = 0, successes: int = 0,
               failures: int = 0, rejected: int = 0, planning_s: float = 0.0,
               reason: FailureReason | None = None) -> None:
        s = self._stats
        reasons = dict(s.reasons)
        if reason is not None:
            reasons[reason.value] = reasons.get(reason.value, 0) + 1
        self._stats = msgspec.structs.replace(
            s, requests=s.requests + requests, attempts=s.attempts + attempts,
            successes=s.successes + successes, failures=s.failures + failures,
            rejected=s.rejected + rejected, planning_s=s.planning_s + planning_s, reasons=reasons)
