"""The TMP Interface's core: ground symbolic actions into motions, plan them, execute them.

For one ``ActionRequest`` (the ordered actions of a hyper-arc) it reads the KB, asks the
skill that handles each action (``skills/``: rings on rods, boxes and cylinders, the base's
``navigate``, device actions) for its candidates, plans each candidate's motions with the
motion planner of each motion's agent in the world the previous motions leave behind, and
only when every motion of every action is planned runs them on the robot. A ``navigate`` is
a choice point: when an action after it cannot be grounded from the base pose chosen, the
next base pose of the area is tried, so the pose serves the manipulation that follows
(reachability-aware base placement); a pose answers only for the actions up to the next
``navigate``, so the search stays a few poses wide, not a product of them. A failure says
why (``no_ik``, ``no_path``, ``goal_in_collision``, ``device_busy``...), so the Task Planner
can choose an alternative or expand the network. Afterwards the KB is updated from the
robot's measured joints, the executed placements and the facts the skills read off that
world; perception refines poses. Every answer says what is then seen off the place the
KB's facts hold it at (``displaced``: a ring off its rod's axis, a box pushed off its spot),
judged by the skill that moves it, for the Task Planner's recoveries; a pick "at" a place
takes an object believed there from wherever it is seen.

Calls: ``eaog/kb/query``, ``eaog/kb/update``, ``eaog/mp/{robot}/{agent}/plan``,
``eaog/robot/{robot}/{agent}/execute``, ``eaog/device/{agent}/cycle``; serves
``eaog/tmpi/action``.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import msgspec

from eaog.graphs.robot import RobotModel
from eaog.graphs.scene import Scene
from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    ActionResult,
    Displaced,
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    GoalVerification,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
    NextRequest,
    Outcome,
    PerceiveResult,
    PlanResult,
    RobotState,
    SafeStopRequest,
    SafeStopResult,
    VerifyRequest,
)
from eaog.services.failure import Refused
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.pr2.scene import HanoiLayout
from eaog.services.tmp_interface import PlanAhead, looks, plan_ahead, questions, stops, way
from eaog.services.tmp_interface.journal import ActionJournal
from eaog.services.tmp_interface.plan_ahead import MotionPlanning, SentAhead
from eaog.services.tmp_interface.reach import Reach
from eaog.services.tmp_interface.reserve import Boxes, Reservations, SharedSpace
from eaog.services.tmp_interface.skills import Skill
from eaog.services.tmp_interface.skills.devices import Devices, DeviceSkill, run_cycle
from eaog.services.tmp_interface.skills.navigate import (
    NavigateSkill,
    next_navigate,
    restand,
)
from eaog.services.tmp_interface.skills.objects import ObjectSkill
from eaog.services.tmp_interface.skills.rings import RingSkill
from eaog.services.tmp_interface.state import DeviceStep, Motion, PlanState, Step
from eaog.services.tmp_interface.world_model import WorldModel

_log = logging.getLogger("eaog.tmp_interface")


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
    #: Base poses of an area tried for a navigate before the hyper-arc is infeasible.
    base_candidates: int = 4
    ik_restarts: int = 15
    seed: int = 0
    home_after_place: bool = True
    #: Penetration the IK checks accept, as the motion planners do.
    tolerance_m: float = 0.001
    #: Distance free-space motions keep from objects: a held ring's pose is known to about a
    #: millimetre, and a plan that grazes it within the 1 mm tolerance stops the robot.
    transit_clearance_m: float = 0.005
    #: How often a running device cycle is asked about, and how much longer than the cycle
    #: it reported the TMP Interface waits before the action fails (s).
    device_poll_s: float = 0.05
    device_grace_s: float = 10.0
    #: ``hyperarc``: ground the hyper-arc's first choices and send their motions to the
    #: planners before deciding in order; ``next``: and do the same for the requests the
    #: Task Planner names next while the robot executes (see ``TmpInterface``); ``off``:
    #: each motion is asked when reached. The decisions are the same.
    plan_ahead: PlanAhead = "next"


@dataclass
class _Failure(Exception):
    """An action of the hyper-arc that could not be grounded, and why."""

    index: int
    refused: Refused


class TmpInterface:
    """Grounds, plans and executes hyper-arcs through skills (see the module docstring).

    ``layout`` brings the ring skill (the Hanoi rods); ``scene`` the places, regions and
    areas of boxes, cylinders and the base; ``devices`` the lab equipment's cycles.

    Plan-ahead (``TmpConfig.plan_ahead``): the motion planners are separate processes, one
    per agent, yet deciding in order asks them one motion at a time. So before deciding,
    the hyper-arc is grounded along its first choices (the first candidate of each action
    that has an IK solution) and every motion of that chain is sent to its agent's planner
    at once, the next action grounded while they plan; the right arm's and the left arm's
    motions are planned side by side, and the TMP Interface's IK overlaps both. Deciding
    then goes exactly as before, in cost order, each motion's answer taken from what was
    sent ahead when the very same request was sent (same id, start, goal and world), else
    asked then. IK answers depend only on the question (``ArmIK``) and are remembered per
    hyper-arc (``Reach``), motion plans only on the request and its seed, so the decisions
    are those of the sequential order; a first choice that fails costs the planning sent
    ahead after it, nothing else.

    The next hyper-arcs, too: a request names those the Task Planner will send if it
    succeeds (``ActionRequest.next``: the next, and the one after it should that one be
    infeasible). Once the request is planned, they are grounded the same way, in a thread
    of its own, in the world the plan predicts, and their motions are sent to the planners
    while the robot executes and perception looks. When one comes,
    the world it starts from is that prediction after nearly every hyper-arc (the robot
    ends where it was sent, and the KB keeps a belief its detections confirm), so its
    questions are those asked ahead and their answers are taken; where anything differs,
    the requests differ and are asked anew. A planning request's answer depends on the
    request alone (the planner's KB revision is not part of it), which is what makes an
    answer planned ahead the one asked later.
    """

    def __init__(self, kb: KnowledgeBase, planners: Mapping[str, MotionPlanning], robot: Robot,
                 config: TmpConfig | None = None, *, model: RobotModel,
                 pose: Sequence[float] = (0.0, 0.0, 0.0), layout: HanoiLayout | None = None,
                 scene: Scene | None = None, devices: Devices | None = None,
                 after_execution: Callable[[], PerceiveResult | None] | None = None,
                 journal: ActionJournal | None = None, robot_id: str | None = None) -> None:
        """``model``: the robot (the task's scene robot, ``robot_id``: its id there, default
        its model's name), its base at ``pose``;
        ``journal``: where the hyper-arc under way is kept for a restart (None: in
        process, where nothing restarts)."""
        self.kb = kb
        self.journal = journal
        self.scene = scene
        self.planners = dict(planners)
        self.robot = robot
        self.devices = devices
        self.config = config or TmpConfig()
        self.after_execution = after_execution
        self.reach = Reach(model, kb.snapshot(), seed=self.config.seed, pose=pose,
                           robot_id=robot_id,
                           ik_restarts=self.config.ik_restarts,
                           tolerance_m=self.config.tolerance_m,
                           transit_clearance_m=self.config.transit_clearance_m)
        self.joint_names = self.reach.joint_names
        skills: list[Skill] = []
        objects: ObjectSkill | None = None
        if layout is not None:
            skills.append(RingSkill(self.reach, layout, self.config.home_after_place))
        if scene is not None:
            objects = ObjectSkill(self.reach, scene, self.config.home_after_place)
            skills += [objects, NavigateSkill(self.reach, scene, spot=objects.nearest_spot),
                       DeviceSkill(scene)]
        self.skills = skills
        self._objects = objects
        #: The world believed between motions, and what is recorded into the KB.
        self.world_model = WorldModel(kb, robot, self.reach, skills)
        self._ahead = SentAhead(self.planners) if self.config.plan_ahead != "off" else None
        #: The next hyper-arcs grounded while this one executes: the thread, what stops it,
        #: the requests not yet asked and the world they were grounded in.
        self._next: tuple[threading.Thread, threading.Event, list[NextRequest],
                          PlanState] | None = None
        self.planned_while_executing = 0  # hyper-arcs grounded while the one before ran...
        self.taken_as_planned = 0  # ...and those that came as named, in the world predicted
        self.handovers = 0
        self.ik_failures = 0
        self.back_offs = 0
        self.stopped_after_effect = 0  # hyper-arcs done though a retreat after them stopped
        self.navigations = 0
        self.made_way = 0  # drives back to the start, out of another robot's way
        #: With other robots in the world (``share_space``): the space this one claims.
        self.space: SharedSpace | None = None
        #: The other robots the last attempt found standing where its base must stop
        #: (its answer is ``no_room``): the service may have an idle one make way.
        self.in_the_way: tuple[str, ...] = ()
        self.device_cycles = 0
        self.resumed = 0  # hyper-arcs a restarted process finished from the journal
        self.last_look: PerceiveResult | None = None  # what perception saw last
        if scene is not None:
            self.world_model.start_places(scene)

    def close(self) -> None:
        plan_ahead.join_next(self, None, None)
        if self._ahead is not None:
            self._ahead.close()
        if self.space is not None:
            self.space.close()
        self.reach.close()

    def share_space(self, reservations: Reservations,
                    others: Mapping[str, Callable[[], Boxes]]) -> None:
        """Move only within space claimed in ``reservations``, shared with the robots of
        ``others`` (each one's boxes where it stands now): several robots in one world."""
        self.space = SharedSpace(self.reach.robot_id, self.reach.model, self.joint_names,
                                 reservations, others)

    def standing_boxes(self) -> Boxes:
        """This robot's boxes where the KB last measured it, with what its hands hold."""
        assert self.space is not None
        return self.space.standing(self.kb.snapshot())

    # --- the request ------------------------------------------------------------------------

    def attempt(self, request: ActionRequest) -> ActionResult:
        """Ground and plan every action of the hyper-arc, then execute them (a retried
        request id is answered from the node's reply cache and never reaches this; one
        asked again of a restarted process is resumed or answered from the journal). The
        answer says what the looks then found off its place (``displaced``)."""
        self.in_the_way = ()
        for skill in self.skills:
            if isinstance(skill, NavigateSkill):
                skill.crowded = False
        result = self._attempt(request)
        displaced = self.displaced()
        return msgspec.structs.replace(result, displaced=displaced) if displaced else result

    @property
    def crowded(self) -> bool:
        """Whether another robot stood on a base pose the last attempt's drives weighed."""
        return any(isinstance(s, NavigateSkill) and s.crowded for s in self.skills)

    def make_way(self, request_id: str, avoid: Sequence[str] = ()) -> ActionResult:
        """Drive out of the way of another robot's request ``request_id`` (``way``)."""
        return way.make_way(self, request_id, avoid)

    def displaced(self, snapshot: KbSnapshot | None = None) -> list[Displaced]:
        """What the KB now sees off the place its facts hold it at (``looks.displaced``)."""
        return looks.displaced(self, snapshot)

    def _attempt(self, request: ActionRequest) -> ActionResult:
        if self.journal is not None:
            answered = self.journal.answered(request.request_id)
            if answered is not None:
                return answered
            unfinished = self.journal.unfinished(request.request_id)
            if unfinished is not None:
                self.resumed += 1
                _log.warning("resuming %s after a restart: %d steps, as planned",
                         request.request_id, len(unfinished[1]))
                self.reach.mirror(self.kb.snapshot())
                self.reach.forget()
                self._planning_s, self._attempts = 0.0, 0
                return self._run(request, *unfinished, begin=False)
        snapshot = self.kb.snapshot()
        state = self.world_model.start(snapshot)
        plan_ahead.join_next(self, request, state)
        self.reach.mirror(snapshot)
        self.reach.forget()
        executed = state.copy()  # advanced step by step as the robot acknowledges them
        self._planning_s, self._attempts = 0.0, 0
        try:
            if self._ahead is not None:
                plan_ahead.send_ahead(self, request, state.copy(), snapshot.revision)
            steps = self._plan_from(request, 0, state, snapshot.revision, "")
        except _Failure as failure:
            self.in_the_way = failure.refused.in_the_way
            return ActionResult(request.request_id, Outcome.INFEASIBLE, failure.refused.reason,
                                failure.index, failure.refused.detail, self._planning_s,
                                self._attempts)
        finally:
            if self._ahead is not None:
                self._ahead.settle(request.request_id)
        if self._next is not None:  # named after one this request follows: the world moves
            plan_ahead.forget_named(self)
        if self._ahead is not None and request.next and self.config.plan_ahead == "next":
            # The world as executing every step will leave it (the skills' own view of a
            # placement may differ from it in the last bits).
            predicted = executed.copy()
            for step in steps:
                if isinstance(step, Motion):
                    self.world_model.advance(predicted, step)
            self.world_model.carry_held(predicted)
            plan_ahead.ground_next(self, request.next, predicted, snapshot.revision)
        return self._run(request, executed, steps, begin=True)

    def _run(self, request: ActionRequest, executed: PlanState, steps: list[Step], *,
             begin: bool) -> ActionResult:
        """Claim the space the planned steps sweep, journal them (``begin``: a resumed
        hyper-arc is in the journal already), execute them, release the space."""
        try:
            waited_s = self.space.claim(executed, steps) if self.space is not None else 0.0
        except Refused as refused:
            self.in_the_way = refused.in_the_way
            return ActionResult(request.request_id, Outcome.INFEASIBLE, refused.reason, None,
                                refused.detail, self._planning_s, self._attempts)
        try:
            if begin and self.journal is not None:
                self.journal.begin(request.request_id, executed, steps)
            return self._answer(msgspec.structs.replace(
                self._execute(request, executed, steps), waited_s=waited_s))
        finally:
            if self.space is not None:
                self.space.release()

    def _answer(self, result: ActionResult) -> ActionResult:
        if self.journal is not None:
            self.journal.finish(result)
        return result

    def _execute(self, request: ActionRequest, executed: PlanState, steps: list[Step]
                 ) -> ActionResult:
        """Run the planned steps in order from ``executed`` (advanced as the robot
        acknowledges each): step ``k`` is request ``ID/xK`` whenever it is sent, so one sent
        again after a restart is answered by the robot, not run twice."""
        for k, step in enumerate(steps):
            step_id = f"{request.request_id}/x{k}"
            if isinstance(step, DeviceStep):
                self.world_model.record(step_id, executed)  # the device reads the KB
                refused = self._run_device(step_id, step)
                if refused is not None:
                    return ActionResult(request.request_id, Outcome.FAILED, refused.reason,
                                        None, f"{step.label}: {refused.detail}",
                                        self._planning_s, self._attempts)
                continue
            assert step.trajectory is not None
            ack = self.robot.execute(ExecuteRequest(
                request_id=step_id, agent=step.agent, trajectory=step.trajectory,
                gripper_after=step.gripper_after, object_id=step.object_id,
                gripper_gap_m=step.gap))
            if ack.outcome is not Outcome.SUCCEEDED:
                return stops.stopped(self, request, step_id, step, ack, executed, steps[k:])
            if step.agent == BASE_AGENT and len(step.trajectory.points) > 1:
                self.navigations += 1
            self.world_model.advance(executed, step)
            if self.space is not None:
                self.space.passed(k)
        if any(a.kind is ActionKind.TAKE for a in request.actions):
            self.handovers += 1
        self.world_model.record(request.request_id, executed)
        self.look()
        return ActionResult(request.request_id, Outcome.SUCCEEDED, attempts=self._attempts,
                            motion_planning_s=self._planning_s)

    def safe_stop(self, request: SafeStopRequest) -> SafeStopResult:
        """Stop between hyper-arcs, every arm tucked away (``stops.safe_stop``)."""
        return stops.safe_stop(self, request)

    def verify(self, request: VerifyRequest, make_room: looks.MakeRoom | None = None,
               lookers: Mapping[str, TmpInterface] | None = None) -> GoalVerification:
        """The look at the goal once the graph reached it (``looks.verify``)."""
        return looks.verify(self, request, make_room, lookers)

    def look(self) -> None:
        """Let perception look (``after_execution``); what it saw is kept for ``verify``."""
        if self.after_execution is not None:
            self.last_look = self.after_execution()

    def drop_ahead(self) -> None:
        """Stop grounding ahead and drop what was sent ahead: what comes next (a stop, the
        look at the goal) is none of the hyper-arcs it was for."""
        plan_ahead.join_next(self, None, None)
        if self._ahead is not None:
            self._ahead.drop()

    @property
    def world(self) -> PlanState | None:
        """The world as the last hyper-arc left it (None: none ran yet)."""
        return self.world_model.last

    def _run_device(self, step_id: str, step: DeviceStep) -> Refused | None:
        """Start the device's cycle and wait for its end (its facts enter the KB then)."""
        if self.devices is None:
            return Refused(FailureReason.INVALID_REQUEST, f"no device {step.agent} here")

        def started() -> None:
            self.device_cycles += 1

        return run_cycle(self.devices, step_id, step, self.config.device_poll_s,
                         self.config.device_grace_s, started)

    # --- grounding each action --------------------------------------------------------------

    def _skill(self, action: Action, state: PlanState) -> Skill:
        for skill in self.skills:
            if skill.handles(action, state):
                return skill
        obj = state.objects.get(action.params.get("object", ""))
        if "object" in action.params and obj is None:
            raise Refused(FailureReason.UNKNOWN_OBJECT,
                          f"no object {action.params['object']!r} in the KB")
        what = f" a {type(obj.shape).__name__}" if obj is not None and obj.shape else ""
        raise Refused(FailureReason.INVALID_REQUEST,
                      f"no skill here can {action.kind}{what} with {action.agent}")

    def _plan_from(self, request: ActionRequest, index: int, state: PlanState, revision: int,
                   branch: str) -> list[Step]:
        """The steps of actions ``index``... planned from ``state`` (advanced in place on
        success). Candidates of an action are tried best first until one plans; a
        ``navigate``'s base poses are also retried when a later action fails from them.

        An arm action after another in one area that no pose of the first choice serves
        is tried once more after a drive within that area (the base stays where the graph
        sent it): Habitat's incubate picks a sample at the steriliser's far end and places
        it in the heater, 0.85 m away, beyond one stand's reach."""
        try:
            return self._plan_candidates(request, index, state, revision, branch)
        except _Failure as failure:
            # Once along each branch of base poses (``/re`` marks a stand taken again): the
            # first pose may be one between a pick and its place, the next the pick's own.
            drive = restand(request.actions, index) if failure.index == index and \
                failure.refused.reason in (FailureReason.NO_IK, FailureReason.NO_ROOM) and \
                "/re" not in branch else None
            if drive is None:
                raise
            again = msgspec.structs.replace(
                request, actions=[*request.actions[:index], drive, *request.actions[index:]])
            try:
                return self._plan_candidates(again, index, state, revision, f"{branch}/re")
            except _Failure:
                raise failure from None  # the first stand's reason is the telling one

    def _plan_candidates(self, request: ActionRequest, index: int, state: PlanState,
                         revision: int, branch: str) -> list[Step]:
        actions = request.actions
        if index == len(actions):
            return []
        if index == 0 and self._objects is not None:
            full = self._objects.first_full(actions, state)
            if full is not None:
                raise _Failure(*full)
        action = actions[index]
        try:
            skill = self._skill(action, state)
            candidates = skill.candidates(action, state, actions[index + 1:])
        except Refused as refused:
            raise _Failure(index, refused) from None
        choice_point = action.kind is ActionKind.NAVIGATE
        limit = self.config.base_candidates if choice_point else self.config.grasp_candidates
        first: _Failure | None = None
        last = Refused(FailureReason.NO_IK, f"{action.label()}: no grasp with a valid IK "
                       "solution")
        tried = 0
        for build in candidates:
            trial = state.copy()
            try:
                steps = build(trial)
            except Refused as refused:
                if refused.reason is not FailureReason.NO_ROOM:  # else a pose taken (navigate)
                    self.ik_failures += 1
                if last.reason is not FailureReason.NO_ROOM:
                    last = refused
                continue
            tried += 1
            planned = self._plan_steps(request, index, tried, steps, trial, revision, branch)
            if isinstance(planned, Refused):
                if last.reason is not FailureReason.NO_ROOM:
                    last = planned  # a pose another robot stands on is free later: kept
            else:
                here = f"{branch}/n{index}.{tried}" if choice_point and tried > 1 else branch
                try:
                    rest = self._plan_from(request, index + 1, trial, revision, here)
                except _Failure as failure:
                    if not choice_point or failure.index >= next_navigate(actions, index):
                        raise  # a base pose answers only for the actions it serves
                    first = first or failure  # the best base pose's reason is the telling one
                else:
                    _replace(state, trial)
                    return steps + rest
            if tried >= limit:
                break
        if first is not None and last.reason is not FailureReason.NO_ROOM:
            raise first
        raise _Failure(index, last)

    def _plan_steps(self, request: ActionRequest, index: int, trial_no: int,
                    steps: list[Step], trial: PlanState, revision: int, branch: str
                    ) -> Refused | None:
        """Plan each motion of one candidate in turn, advancing ``trial``; the refusal of
        the first that cannot be planned."""
        action = request.actions[index]
        for k, step in enumerate(steps):
            if isinstance(step, DeviceStep):
                continue
            plan_id = plan_ahead.plan_id(request.request_id, branch, index, trial_no, k)
            result = self._plan(plan_id, step, trial, revision, request.actions[index].label())
            self._attempts += result.attempts
            self._planning_s += result.planning_s
            if result.outcome is not Outcome.SUCCEEDED or result.trajectory is None:
                # A drive's goal on another robot (arms included; the base's planner says
                # no room): any other robot may be the one in the way.
                others = () if self.scene is None or result.reason is not FailureReason.NO_ROOM \
                    else tuple(r.id for r in self.scene.robots if r.id != self.reach.robot_id)
                return Refused(result.reason, f"{action.label()}: {step.label}: "
                                              f"{result.detail or result.reason.value}", others)
            step.trajectory = result.trajectory
            self.world_model.advance(trial, step)
        return None

    # --- planning -----------------------------------------------------------------------------

    def _plan(self, plan_id: str, motion: Motion, state: PlanState, revision: int,
              label: str) -> PlanResult:
        plan = questions.plan_request(self, plan_id, motion, state, revision)
        if isinstance(plan, PlanResult):
            return plan
        if self._ahead is not None:
            return self._ahead.plan(plan)
        return self.planners[motion.agent].plan(plan)


def _replace(state: PlanState, trial: PlanState) -> None:
    state.arms, state.gaps, state.held = trial.arms, trial.gaps, trial.held
    state.poses, state.objects, state.base = trial.poses, trial.objects, trial.base
