"""What the TMP Interface sees: objects off the place the KB's facts hold them at, and the
look at the goal once the graph network reached it.

``displaced`` judges each object by the skill that moves it (a ring off its rod's axis, a
box off its spot's 3 cm, both by the belief's margin) and says where it stands now and
from which area its place is worked: what the Task Planner's recoveries are bound to.
``verify`` drives to and looks at every area the scene's goals name, then checks the goals
on the belief those looks leave, and reports what it saw off its place, for the Task
Planner to mend and look again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING

import msgspec

from eaog.graphs.scene import BELIEF_MARGIN_M, Scene, goal_checks, place_of, stands_at
from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    Displaced,
    FailureReason,
    GoalCheck,
    GoalVerification,
    KbSnapshot,
    KbUpdate,
    ObjectState,
    Outcome,
    Vec3,
    VerifyRequest,
)
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.tmp_interface.skills.navigate import base_pose, seen_from, stands_in
from eaog.services.tmp_interface.state import PlanState, believed_places

if TYPE_CHECKING:
    from eaog.services.tmp_interface.interface import TmpInterface

#: Gets the other robots named out of the way of a look's drive: ``(robots, drive's request
#: id, the areas it drives to)``, whether they all drove off.
MakeRoom = Callable[[Sequence[str], str, Sequence[str]], bool]


def displaced(tmpi: TmpInterface, snapshot: KbSnapshot | None = None) -> list[Displaced]:
    """The objects the KB now sees off the place its placement facts hold them at (each
    judged by the skill that moves it): what the Task Planner's recoveries mend."""
    snapshot = snapshot or tmpi.kb.snapshot()
    world = PlanState.from_snapshot(snapshot, tmpi.joint_names, {}, tmpi.reach.model,
                                    tmpi.reach.stand, robot=tmpi.reach.robot_id)
    out: list[Displaced] = []
    for oid, place in sorted(world.believed.items()):
        obj = world.objects.get(oid)
        if obj is None or obj.attached_to is not None:
            continue
        skill = next((k for k in tmpi.skills if k.covers(obj)), None)
        off = None if skill is None else skill.off_place(world, oid, place)
        if off is not None:
            out.append(Displaced(oid, obj.category, place, round(off, 4),
                                 _standing_at(tmpi, obj) or place, _area_of(tmpi, place)))
    return out


def _area_of(tmpi: TmpInterface, place: str) -> str:
    """The area the base works ``place`` from ("" without a scene with areas)."""
    if tmpi.scene is None or place not in tmpi.scene.places:
        return ""
    return seen_from(tmpi.scene, place) or ""


def _standing_at(tmpi: TmpInterface, obj: ObjectState) -> str | None:
    """The scene's place ``obj`` stands at now (None: none, or no scene)."""
    if tmpi.scene is None:
        return None
    p = obj.pose.position
    return place_of(tmpi.scene, obj, (p.x, p.y, p.z))


def verify(tmpi: TmpInterface, request: VerifyRequest, make_room: MakeRoom | None = None,
           lookers: Mapping[str, TmpInterface] | None = None) -> GoalVerification:
    """The graph reached its goal, but symbolically: every action succeeded as the KB
    saw the world after it, and the world may have changed since the last look at an
    object (pushed by someone, after the robot left its area). So each area whose
    places the scene's goals name is looked at once more: from where the base stands
    if it is there, else after a drive there (a planned, collision-checked navigate,
    the only motion this makes: nothing is touched). Then every goal is checked on
    the belief those looks leave (``goal_checks``: where objects are, within the
    tolerances a run's report uses on ground truth, and the KB's facts).

    A drive outside every hyper-arc, like the safe stop's retreat: the scene's areas
    are where the approved graph's own navigate actions go, and looking is not
    acting. With other robots (``lookers``, by id), an area one of them stands in is
    looked at through its camera, from where it put what is there (a TIAGo at the
    experiment bench hid the samples it had set down from the PR2's camera beside it:
    "not seen by the looks at the goal"); one standing where a drive must stop is asked to
    drive off (``make_room``) and the drive is tried once more."""
    started = time.perf_counter()
    scene = tmpi.scene
    if scene is None or not scene.goals:
        return GoalVerification(request.request_id, Outcome.SUCCEEDED,
                                detail="the scene names no goals to look at")
    tmpi.drop_ahead()
    goal_look = _GoalLook(tmpi, scene, request, make_room, lookers)
    failed = goal_look.look_around()
    if failed is not None:
        return msgspec.structs.replace(failed, wall_s=time.perf_counter() - started)
    snapshot, checks = goal_look.judged()
    doubted = [c.object for c in checks if not c.ok and c.detail.startswith("seen outside")]
    if doubted:
        # A goal hangs on what the look saw outside the KB's gate: the belief is in doubt,
        # so the KB may take a less sharp sight of it (``KbUpdate.contradicted``), and one
        # more look from here decides: where the KB then has it is what the goal is
        # checked on, and what a recovery starts from (a ring under another is never sharp).
        tmpi.kb.update(KbUpdate(f"{request.request_id}/doubt", "tmp_interface",
                                contradicted=doubted))
        goal_look.last_by.look()
        goal_look.saw(goal_look.looked[-1] if goal_look.looked else "", goal_look.last_by)
        snapshot, checks = goal_look.judged()
    unseen = [a for a in goal_look.areas if a not in goal_look.looked]
    return GoalVerification(
        request.request_id,
        Outcome.SUCCEEDED if all(c.ok for c in checks) else Outcome.FAILED, checks,
        goal_look.looked, snapshot.revision, goal_look.planning_s,
        detail=f"not looked at again (no base to drive): {', '.join(unseen)}"
        if unseen else "", wall_s=time.perf_counter() - started,
        displaced=_off_goal(tmpi, scene, snapshot, checks))


class _GoalLook:
    """The looks at the goal's areas, and what they saw: each goal is judged on the last
    look that saw its object."""

    def __init__(self, tmpi: TmpInterface, scene: Scene, request: VerifyRequest,
                 make_room: MakeRoom | None = None,
                 lookers: Mapping[str, TmpInterface] | None = None) -> None:
        self.tmpi, self.scene, self.request = tmpi, scene, request
        self.make_room = make_room
        self.lookers = dict(lookers or {})
        self.last_by = tmpi  # whose camera looked last
        self.objects: dict[str, list[str]] = {}  # area -> the goal objects seen from it
        for goal in scene.goals:
            area = seen_from(scene, goal.at) if goal.at is not None else None
            if area is not None:
                self.objects.setdefault(area, []).append(goal.object)
        snapshot = tmpi.kb.snapshot()
        joints = snapshot.joints(tmpi.reach.robot_id)
        base_joints = tmpi.reach.model.base_joints
        self.here = ([joints.get(n, v) for n, v in zip(base_joints, tmpi.reach.stand,
                                                       strict=True)]
                     if base_joints else list(tmpi.reach.stand))
        self.areas = sorted(self.objects,  # where it is, first
                            key=lambda a: not stands_in(scene.areas[a], self.here))
        self.looked: list[str] = []
        self.seen: dict[str, bool] = {}  # object -> seen where the KB holds it (last look)
        self.elsewhere: dict[str, Vec3] = {}  # ...and where that look saw it when not there
        self.planning_s = 0.0

    def saw(self, where: str, by: TmpInterface | None = None) -> None:
        """Take in the last look of ``by`` (the first robot's, by default), from ``where``."""
        self.looked.append(where)
        self.last_by = by or self.tmpi
        look = self.last_by.last_look
        if look is None or look.outcome is not Outcome.SUCCEEDED:
            return
        for oid in look.seen:
            self.seen[oid] = oid not in look.disputed
            if oid in look.disputed_at:
                self.elsewhere[oid] = look.disputed_at[oid]
            else:
                self.elsewhere.pop(oid, None)

    def standing_in(self, area: str) -> TmpInterface | None:
        """Another robot's interface (``lookers``) whose base stands in ``area``, facing
        its way, as last measured (None: none does)."""
        snapshot = self.tmpi.kb.snapshot()
        for robot in self.scene.robots:
            core = self.lookers.get(robot.id)
            if core is None or len(robot.model.base_joints) != 3:
                continue
            if stands_in(self.scene.areas[area], base_pose(robot, snapshot.joints(robot.id))):
                return core
        return None

    def look_around(self) -> GoalVerification | None:
        """Look at every area; the failed verification if a drive to one failed."""
        if not self.areas:  # no areas to drive to: what it sees from where it stands
            self.tmpi.look()
            self.saw("")
        drives = BASE_AGENT in self.tmpi.planners
        for k, area in enumerate(self.areas):
            # Each area once; then, once more, centred on what that look saw outside the
            # KB's gate (a container at the end of a row of six, seen past its neighbours,
            # is fitted centimetres off: from in front of it, it is not) or did not see
            # (the base stood where a recovery left it, in front of another container,
            # and this one was outside the camera's view).
            for again in (False, True):
                look_at = [o for o in self.objects[area]
                           if not again or not self.seen.get(o, False)]
                if again and not look_at:
                    break
                if not again and stands_in(self.scene.areas[area], self.here):
                    self.tmpi.look()
                    self.saw(area)
                    continue
                there = None if again else self.standing_in(area)
                if there is not None:  # another robot's camera, where it put them
                    there.look()
                    self.saw(area, there)
                    continue
                if not drives:
                    break  # no base to move: checked on the last look at it
                failed = self._drive(k, area, look_at, again)
                if failed is not None:
                    return failed
        return None

    def _drive(self, k: int, area: str, look_at: list[str], again: bool
               ) -> GoalVerification | None:
        """Drive to ``area`` facing ``look_at``, and look (the failure, if it failed)."""
        rid = self.request.request_id
        drive = ActionRequest(f"{rid}/look{k}" + ".2" * again, -1, f"look at {area}",
                              [Action(ActionKind.NAVIGATE, BASE_AGENT,
                                      {"to": area, "look_at": ",".join(look_at)})],
                              graph_sha256=self.request.graph_sha256)
        self.tmpi.last_look = None
        result = self.tmpi.attempt(drive)  # executes, records, then perception looks
        self.planning_s += result.motion_planning_s
        in_the_way = self.tmpi.in_the_way
        if (result.reason is FailureReason.NO_ROOM and in_the_way and self.make_room is not None
                and self.make_room(in_the_way, drive.request_id, [area])):
            result = self.tmpi.attempt(drive)  # refused before it began: not journaled
            self.planning_s += result.motion_planning_s
        if result.outcome is not Outcome.SUCCEEDED:
            return GoalVerification(
                rid, Outcome.FAILED, looked_from=self.looked,
                motion_planning_s=self.planning_s,
                detail=f"could not drive to {area} to look ({result.reason.value}: "
                       f"{result.detail})")
        self.saw(area)
        assert self.tmpi.world is not None  # recorded by the drive, with the measured base
        self.here = list(self.tmpi.world.base)
        return None

    def judged(self) -> tuple[KbSnapshot, list[GoalCheck]]:
        """The KB as the looks left it, and every goal checked on it as seen."""
        snapshot = self.tmpi.kb.snapshot()
        belief = {o.object_id: o for o in snapshot.objects}
        return snapshot, [_as_seen(c, self.seen, bool(self.looked), self.scene, belief,
                                   self.elsewhere)
                          for c in goal_checks(self.scene, snapshot.objects, snapshot.facts,
                                               BELIEF_MARGIN_M)]


def _off_goal(tmpi: TmpInterface, scene: Scene, snapshot: KbSnapshot, checks: Sequence[GoalCheck]
              ) -> list[Displaced]:
    """What the goal look found off its place: the objects off their believed place,
    and those whose goal pose fails on the KB's belief (a container pushed a centimetre
    at its home is still at it, but not restored): displaced from the goal's place (for
    ``restored``, the place it started at). Not one only seen outside the KB's gate:
    where it is, the KB does not know yet."""
    out = {d.object: d for d in displaced(tmpi, snapshot)}
    objects = {o.object_id: o for o in snapshot.objects}
    start = {o.object_id: o for o in scene.objects}
    goals = {g.object: g for g in scene.goals}
    believed = believed_places(snapshot.facts)
    for check in checks:
        obj = objects.get(check.object)
        # One still in a hand is displaced only when a failed hyper-arc left it there
        # (``TAKEN_FROM``): the graph went on without it, and its recovery's pick "at"
        # where it was taken from is then done already.
        held = obj is not None and obj.attached_to is not None
        if (check.ok or obj is None or (held and check.object not in believed)
                or check.object in out
                or check.detail.startswith(("seen outside", "not seen"))):
            continue
        if check.check.startswith("at "):
            place: str | None = check.check.removeprefix("at ")
        elif check.check == "restored" and goals[check.object].restored:
            first = start[check.object]
            q = first.pose.position
            place = place_of(scene, first, (q.x, q.y, q.z))
        else:
            continue
        if place is not None:
            there = believed.get(check.object, place)
            out[check.object] = Displaced(check.object, obj.category, place,
                                          round((check.error_mm or 1.0) / 1000, 4),
                                          there if held else _standing_at(tmpi, obj) or there,
                                          _area_of(tmpi, place))
    return sorted(out.values(), key=lambda d: d.object)


def _as_seen(check: GoalCheck, seen: Mapping[str, bool], looked: bool, scene: Scene,
             objects: Mapping[str, ObjectState], elsewhere: Mapping[str, Vec3]) -> GoalCheck:
    """A pose check holds on the belief only if the last look that saw the object saw
    it where the KB holds it: one seen outside the KB's gate (a push the KB does not
    take in on one frame) is in doubt, and so is the goal, unless the goal is a place
    it stands in wherever it was seen (a box pushed across the bin it must be in: seen
    through the bin's walls, it is never sharp enough to be moved). Facts are the KB's
    own."""
    if not check.ok or not looked or not (check.check == "restored"
                                         or check.check.startswith("at ")):
        return check
    if check.object not in seen:
        return msgspec.structs.replace(check, ok=False,
                                       detail="not seen by the looks at the goal")
    if not seen[check.object]:
        at = elsewhere.get(check.object)
        obj = objects.get(check.object)
        place = check.check.removeprefix("at ") if check.check.startswith("at ") else None
        if (at is not None and obj is not None and place is not None
                and place in scene.regions
                and stands_at(scene, place, obj, (at.x, at.y, obj.pose.position.z),
                              BELIEF_MARGIN_M)):
            return msgspec.structs.replace(
                check, detail="seen elsewhere in it than believed: in it either way")
        return msgspec.structs.replace(
            check, ok=False, detail="seen outside the KB's gate: not where it is believed")
    return check
