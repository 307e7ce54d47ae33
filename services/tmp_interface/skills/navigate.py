"""The base's ``navigate(to=AREA)``: a drive to a base pose in the area's region.

The scene gives each area a region of floor for the base's centre and the heading it faces
there; the poses tried are sampled on a grid over that region and ordered by how well they
serve the arm actions that follow in the same hyper-arc (until the next ``navigate``): each
target (the object to pick, the place to put it) nearest to where that arm reaches best,
``SWEET_SPOT`` in the base's frame. Where one pose weighs a pick and the place its object
goes to (within ``ONE_STAND_M``), the poses serving the pick alone take turns with them:
a pose between the two may reach neither (habitat2 at six samples, two robots: container 3
set aside 0.86 m from its home was out of reach of both arms from every pose weighing both,
graph after graph), and from the pick's own stand the place is served after a drive within
the area. The loop plans the actions after the drive from each
pose in turn, so a pose from which the pick that follows is infeasible is replaced by the
next; nothing is hand-placed per object. With no arm action to serve, the pose nearest to
where the base stands comes first (the current one if it is already in the area). A drive
to look (the TMP Interface's verification at the goal: ``look_at`` = object ids, comma
separated) puts those objects at the head camera's ``LOOK_SPOT`` instead.

Before a drive, an arm that holds nothing is tucked (its ``home``), as mobile manipulators
drive, and an arm that holds something brings it close to the body (``CARRY``, else
``CARRY_ALSO``, the object kept upright as it was held); the base's planner checks the robot
with its arms and their loads as they stand.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

from eaog.graphs.scene import Area, Scene, SceneRobot, footprints_overlap
from eaog.protocol.messages import Action, ActionKind, Fact, FailureReason, ObjectState
from eaog.services.failure import Refused
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.tmp_interface.reach import Reach
from eaog.services.tmp_interface.skills import Candidate
from eaog.services.tmp_interface.state import CARRY_CLEARANCE_M, Motion, PlanState, Step

#: Where an arm reaches best, in the base's frame (m): ahead of the base, on its side (the
#: side its shoulder is on, ``Reach.side``: y to the right is negative; an arm in the
#: middle reaches best straight ahead).
SWEET_SPOT = (0.60, 0.15)
#: Where the head camera sees best (``look_at``), in the base's frame (m): ahead, centred,
#: at the arms' working distance.
HEAD = "head"
LOOK_SPOT = (0.65, 0.0)
#: Grid step over an area's region (m), and how far apart the poses tried are (m).
GRID_M = 0.05
APART_M = 0.10
#: Where a held object's tool goes for a drive, in the base's frame (m): high and close,
#: on the arm's side; no higher than ``CARRY_BELOW_TOP_M`` under the top of the arm's
#: ``reach_z`` (``carry_height``).
CARRY = (0.40, 0.30, 1.05)
#: Where it goes instead (ahead, aside; m) when the arm finds no IK at ``CARRY``, in
#: order: farther ahead and nearer the middle. A TIAGo holding a sample from the heater,
#: its hand turned half a turn from the base's heading, found none 0.4 m ahead and 0.3 m
#: aside at 0.9 m (seed 2); 0.5 m ahead and 0.2 m aside it reaches at 0.8-0.95 m.
CARRY_ALSO = ((0.50, 0.20),)
#: How far under the highest the tool reaches pointing down (``reach_z``) a held object is
#: carried at most (m): the PR2 (up to 1.25 m) carries at 1.05 m, a TIAGo (up to 1.0 m,
#: torso held at 0.2 m) at 0.9 m, where it had found no IK at all at 1.05 m (at 0.8 m a
#: sample taken from the heater, the hand turned about half a turn, found none either:
#: at 0.9 m every heading is reached, 0.4 m ahead and 0.3 m aside).
CARRY_BELOW_TOP_M = 0.10
#: How far apart two robots' footprints stay where a base stops (m): a first filter on the
#: floor; the arms (a PR2's at home reach about 0.25 m past its footprint's sides) are the base
#: planner's to check at the goal and the space claims' on the way (``reserve``).
ROBOT_CLEARANCE_M = 0.10
#: The ``navigate(to=...)`` of a robot that makes way for another (the TMP Interface's, never
#: a graph's: not an area id): back to where the scene stood it at the start.
START = "@start"
#: How far from where an object is picked here the place it goes to may be for one base
#: pose to weigh both (m). Farther, the drive serves the pick alone, and the place is the
#: next stand's (the TMP Interface drives again within the area when the first cannot reach
#: it): a pose between the two reaches neither (habitat2 at six samples: container 6's
#: nearest free spot 1.5 m across the bench was found out of reach from every such pose,
#: graph after graph, and so was container 5's home from where it stood aside, 1.3 m away).
ONE_STAND_M = 1.0
#: A base within this of a pose (m, rad) is there already: no drive.
THERE_M, THERE_RAD = 0.005, 0.01


#: Where an object would be set down in a rectangle place: (object, place, world, near
#: x-y) -> the free spot nearest, or None (the object skill's ``nearest_spot``).
SpotFinder = Callable[[str, str, PlanState, Sequence[float]], "tuple[float, float] | None"]


class NavigateSkill:
    def __init__(self, reach: Reach, scene: Scene, poses: int = 8,
                 spot: SpotFinder | None = None) -> None:
        self.reach = reach
        self.scene = scene
        self.poses = poses
        self.spot = spot
        #: Whether another robot stood on a pose of a drive since the TMP Interface last
        #: cleared this (its answer then depends on that robot, and is not shared).
        self.crowded = False

    def handles(self, action: Action, state: PlanState) -> bool:
        return action.kind is ActionKind.NAVIGATE

    def covers(self, obj: ObjectState) -> bool:
        return False

    def off_place(self, world: PlanState, oid: str, place: str) -> float | None:
        return None  # it moves no objects

    def facts(self, world: PlanState) -> list[Fact]:
        return []

    def candidates(self, action: Action, state: PlanState, after: Sequence[Action]
                   ) -> Sequence[Candidate]:
        if action.agent != BASE_AGENT:
            raise Refused(FailureReason.INVALID_REQUEST, f"{action.agent} is not the base")
        to = action.params["to"]
        area = self.start_area() if to == START else self.scene.areas.get(to)
        if area is None:
            raise Refused(FailureReason.UNKNOWN_OBJECT,
                          f"no area {to!r} in the scene ({', '.join(sorted(self.scene.areas))})")
        targets = self._targets(after, state)
        alone = self._targets(after, state, one_stand_m=0.0)  # each pick, not its place
        for oid in filter(None, action.params.get("look_at", "").split(",")):
            if oid in state.poses:  # a drive to look: those objects centred before the head
                targets.append((HEAD, state.poses[oid][0][:2]))
        x0, x1, y0, y1 = area.region
        nx, ny = max(1, round((x1 - x0) / GRID_M)), max(1, round((y1 - y0) / GRID_M))
        grid = [(x0 + (x1 - x0) * i / nx, y0 + (y1 - y0) * j / ny)
                for i in range(nx + 1) for j in range(ny + 1)]
        here = (state.base[0], state.base[1])
        facing = area.facing
        if stands_in(area, state.base):
            grid.append(here)
        others = self._other_robots(state)

        def by(serving: Sequence[tuple[str, tuple[float, float]]]
               ) -> Callable[[tuple[float, float]], tuple[float, float]]:
            def cost(xy: tuple[float, float]) -> tuple[float, float]:
                misfit = sum(self._misfit(xy, facing, arm, target) for arm, target in serving)
                return misfit, math.dist(xy, here)
            return cost

        ranked = sorted(grid, key=by(targets))
        if alone != targets:  # one pose weighs a pick and its place: or the pick's alone
            ranked = _alternate(ranked, sorted(grid, key=by(alone)))
        me = self._scene_robot()
        on = {xy: [] if me is None else self._robots_on(others, me.model.footprint,
                                                          (*xy, facing)) for xy in ranked}
        self.crowded = self.crowded or any(on.values())
        clear = self._spread([xy for xy in ranked if not on[xy]])
        taken = sorted({rid for xy in self._spread(ranked) for rid in on[xy]})
        out = [self._drive(to, (x, y, facing)) for x, y in clear]
        if taken:
            # Another robot stands on a pose that serves the work best: the drive may find
            # none as good until it has driven away, so a drive that fails from the poses
            # left is put off (no room, as at a full place), not given up (the TMP
            # Interface prefers this reason; the Task Planner retries later).
            refused = Refused(FailureReason.NO_ROOM,
                              f"no room for the base in {to}: {', '.join(taken)} stands there",
                              tuple(taken))
            out.insert(0, _refused(refused))
            if not clear:
                raise refused
        return out

    def _spread(self, ranked: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
        """The first ``poses`` of ``ranked`` at least ``APART_M`` from each other."""
        chosen: list[tuple[float, float]] = []
        for xy in ranked:
            if all(math.dist(xy, c) >= APART_M for c in chosen):
                chosen.append(xy)
            if len(chosen) >= self.poses:
                break
        return chosen

    def _scene_robot(self) -> SceneRobot | None:
        """This robot as the scene places it (None: the scene does not, as in unit tests)."""
        return next((r for r in self.scene.robots if r.id == self.reach.robot_id), None)

    def start_area(self) -> Area | None:
        """Where the scene stands this robot at the start, as an area of one pose (None:
        the scene does not place it)."""
        robot = self._scene_robot()
        if robot is None:
            return None
        x, y, yaw = robot.pose
        return Area((x, x, y, y), yaw)

    def _other_robots(self, state: PlanState
                      ) -> list[tuple[str, tuple[float, float, float], tuple[float, float]]]:
        """Each other robot of the scene: its id, where its base stands (as last measured,
        else where the scene puts it) and its footprint."""
        out = []
        for robot in self.scene.robots:
            model = robot.model
            if robot.id == self.reach.robot_id:
                continue
            out.append((robot.id, base_pose(robot, state.others.get(robot.id, {})),
                        model.footprint))
        return out

    @staticmethod
    def _robots_on(others: Sequence[tuple[str, tuple[float, float, float],
                                          tuple[float, float]]],
                   mine: Sequence[float], pose: tuple[float, float, float]) -> list[str]:
        """The other robots a base of footprint ``mine`` at ``pose`` would not keep
        ``ROBOT_CLEARANCE_M`` from."""
        return [rid for rid, where, size in others
                if footprints_overlap(pose, mine, where, size) > -ROBOT_CLEARANCE_M]

    def _drive(self, to: str, pose: tuple[float, float, float]) -> Candidate:
        def steps(trial: PlanState) -> list[Step]:
            x, y, yaw = trial.base
            if (math.hypot(pose[0] - x, pose[1] - y) < THERE_M
                    and abs(math.remainder(pose[2] - yaw, 2 * math.pi)) < THERE_RAD):
                return []
            goal = [pose[0], pose[1], yaw + math.remainder(pose[2] - yaw, 2 * math.pi)]
            return [*self._stow(trial),
                    Motion(BASE_AGENT, goal, f"drive to {to} at ({pose[0]:.2f}, {pose[1]:.2f})",
                           transit=True)]
        return steps

    def _stow(self, trial: PlanState) -> list[Step]:
        """Arms tucked, or holding their load close, for the drive (see the docstring)."""
        out: list[Step] = []
        x, y, yaw = trial.base
        ahead = trial.copy()  # each arm's stow is solved with the arms before it stowed
        for arm in self.reach.model.arm_agents:
            held = ahead.held.get(arm)
            if held is None:
                home = self.reach.model.arm(arm).home
                if max(abs(a - b) for a, b in zip(ahead.arms[arm], home, strict=True)) > 1e-6:
                    out.append(Motion(arm, list(home), f"tuck the {arm}", transit=True))
                    ahead.arms[arm] = list(home)
                continue
            cz = carry_height(self.reach.model.arm(arm).reach_z)
            _, orientation = self.reach.tool(arm, ahead.arms[arm], ahead.base)
            points = (CARRY[:2], *CARRY_ALSO)
            q: list[float] | None = None
            for index, (cx, aside) in enumerate(points):
                cy = aside * self.reach.side(arm)
                position = (x + cx * math.cos(yaw) - cy * math.sin(yaw),
                            y + cx * math.sin(yaw) + cy * math.cos(yaw), cz)
                try:
                    q = self.reach.solve(arm, (position, orientation), ahead,
                                         seeds=[ahead.arms[arm]], holding=held,
                                         gap=ahead.gaps[arm], transit=True)
                    break
                except Refused as refused:
                    if refused.reason is not FailureReason.NO_IK or index == len(points) - 1:
                        raise
            assert q is not None
            out.append(Motion(arm, q, f"hold {held.object_id} close for the drive",
                              transit=True, held_clearance_m=CARRY_CLEARANCE_M))
            ahead.arms[arm] = q
        return out

    def _targets(self, after: Sequence[Action], state: PlanState,
                 one_stand_m: float = ONE_STAND_M) -> list[tuple[str, tuple[float, float]]]:
        """The arm actions the drive serves and where each works on the floor plane: the
        place of an object picked here only if within ``one_stand_m`` of it."""
        out = []
        picked: set[str] = set()  # picked from this stand
        for action in after:
            if action.kind is ActionKind.NAVIGATE:
                break
            if action.agent not in self.reach.model.arm_agents:
                continue
            where: tuple[float, float] | None = None
            oid = action.params.get("object", "")
            if action.kind is ActionKind.PICK and state.holder_of(oid) == action.agent:
                continue  # in that hand already (``TAKEN_FROM``): the pick is done
            if action.kind is ActionKind.PICK and oid in state.poses:
                (x, y, _), _ = state.poses[oid]
                where = (x, y)
                picked.add(oid)
            elif action.kind is ActionKind.PLACE and action.params.get("at") in self.scene.places:
                place = action.params["at"]
                region = self.scene.regions.get(place)
                if region is not None:
                    # Set down in a rectangle: at its free spot nearest where the object is
                    # (a container beside its home, not across the bench), else its centre.
                    near = state.poses[oid][0][:2] if oid in state.poses else None
                    spot = None if self.spot is None or near is None else \
                        self.spot(oid, place, state, near)
                    where = spot or middle(region)
                else:
                    where = self.scene.places[place][:2]
                if oid in picked and math.dist(where, state.poses[oid][0][:2]) > one_stand_m:
                    where = None  # the pick's stand first; the place's after a drive
            if where is not None:
                out.append((action.agent, where))
        return out

    def _misfit(self, xy: tuple[float, float], facing: float, arm: str,
                target: tuple[float, float]) -> float:
        """Squared distance between the target, seen from a base at ``xy`` facing
        ``facing``, and where ``arm`` reaches best."""
        dx, dy = target[0] - xy[0], target[1] - xy[1]
        ahead = dx * math.cos(facing) + dy * math.sin(facing)
        left = -dx * math.sin(facing) + dy * math.cos(facing)
        sx, sy = LOOK_SPOT if arm == HEAD else (SWEET_SPOT[0],
                                                SWEET_SPOT[1] * self.reach.side(arm))
        return (ahead - sx) ** 2 + (left - sy) ** 2


def _alternate(first: Sequence[tuple[float, float]], second: Sequence[tuple[float, float]]
               ) -> list[tuple[float, float]]:
    """``first`` and ``second`` taken in turn, each pose once."""
    out: dict[tuple[float, float], None] = {}
    for pair in zip(first, second, strict=True):
        out.update(dict.fromkeys(pair))
    return list(out)


def _refused(refused: Refused) -> Candidate:
    """A candidate that is refused when built."""
    def steps(trial: PlanState) -> list[Step]:
        raise refused
    return steps


def carry_height(reach_z: Sequence[float]) -> float:
    """The tool's height for carrying a held object on a drive (m): ``CARRY``'s, unless the
    arm reaches less high, then ``CARRY_BELOW_TOP_M`` under the top of its reach, so that a
    shorter arm than the PR2's holds its load close too instead of finding no IK."""
    return min(CARRY[2], reach_z[1] - CARRY_BELOW_TOP_M)


def stands_in(area: Area, base: Sequence[float]) -> bool:
    """The base (x, y, yaw) is in the area's region, facing its way (within ``THERE_M``
    of it: a base driven to the region's edge is measured a hair beyond it, y =
    -1.0500000000000003 at the experiment bench's -1.05)."""
    x0, x1, y0, y1 = area.region
    return (x0 - THERE_M <= base[0] <= x1 + THERE_M and y0 - THERE_M <= base[1] <= y1 + THERE_M
            and abs(math.remainder(base[2] - area.facing, 2 * math.pi)) < THERE_RAD)


def seen_from(scene: Scene, place: str) -> str | None:
    """The area from which the base sees (and the arms work) a place: the one whose
    region's centre is nearest to it (None: the scene has no areas)."""
    if not scene.areas:
        return None
    px, py, _ = scene.places[place]

    def distance(name: str) -> float:
        return math.dist(middle(scene.areas[name].region), (px, py))
    return min(sorted(scene.areas), key=distance)


def middle(region: Sequence[float]) -> tuple[float, float]:
    """The middle of a region ``[x_min, x_max, y_min, y_max]`` (an area's, a place's)."""
    return (region[0] + region[1]) / 2, (region[2] + region[3]) / 2


def base_pose(robot: SceneRobot, joints: Mapping[str, float]) -> tuple[float, float, float]:
    """Where ``robot``'s base stands by its ``joints`` (as measured), each one missing where
    the scene puts it; the scene's pose for a robot without a mobile base."""
    if len(robot.model.base_joints) != 3:
        return robot.pose
    x, y, yaw = (joints.get(n, v) for n, v in zip(robot.model.base_joints, robot.pose,
                                                  strict=True))
    return x, y, yaw


def restand(actions: Sequence[Action], index: int) -> Action | None:
    """The drive to take again before action ``index``: the ``navigate`` it follows, when an
    arm action came between them (the first one after a drive is what the drive served)."""
    for k in range(index - 1, -1, -1):
        if actions[k].kind is ActionKind.NAVIGATE:
            return actions[k] if k < index - 1 and \
                actions[index].kind in (ActionKind.PICK, ActionKind.PLACE) else None
    return None


def next_navigate(actions: Sequence[Action], index: int) -> int:
    """The index of the first navigate after ``index`` (or past the end)."""
    return next((k for k in range(index + 1, len(actions))
                 if actions[k].kind is ActionKind.NAVIGATE), len(actions))
