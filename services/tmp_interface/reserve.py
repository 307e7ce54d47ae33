"""Reservations of the space a robot's hyper-arc sweeps, so that two robots never move into
each other.

Every motion of a hyper-arc is planned before any runs (the TMP Interface's rule), so the
whole sweep is known before the robot moves: boxes around every link with a collision
shape, at samples along each planned trajectory (forward kinematics in a pybullet client of
the robot's own). Before it executes, a robot's part claims that sweep:

- while the sweep of another robot that is moving (its claim held) overlaps it, the claim
  waits for that robot's hyper-arc to end (a wait, never a failed plan);
- where a robot that stands still (no claim held) stands in it, box against box, the claim
  is refused as ``no_room`` naming that robot: its motions were planned against where the
  planners last saw the other robot, which may have moved since (the TMP Interface's
  service then has an idle robot make way, or the Task Planner puts the hyper-arc off).

As each motion ends, the claim shrinks to what is left: where the robot stands now and the
sweeps of the motions still to come (a claim only ever shrinks, so what another robot was
let into stays clear of it); a robot waiting on it is told. The claim is released once the
hyper-arc has ended and its robot's measured joints are in the KB. The boxes are
conservative: axis-aligned, a moving robot's grown by ``CLEARANCE_M``
(its hands' by the half diagonal of what they hold or take too, which reaches beyond their
links) and merged over ``SEGMENT`` samples for the first check between two moving robots; a
standing robot's are its links' as they are, with a box around each object it holds. A
reservation of space for what is left of the hyper-arc, not of each motion in time:
simpler to reason about, and conservative; two robots whose sweeps overlap take turns.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Final

import numpy as np
import pybullet as p

from eaog.graphs.robot import RobotModel
from eaog.protocol.messages import FailureReason, KbSnapshot
from eaog.services.failure import Refused
from eaog.services.pr2.model import RobotBody, connect
from eaog.services.tmp_interface.state import Motion, PlanState, Step

_log = logging.getLogger("eaog.tmp_interface")

#: Samples along a motion are at most this far apart (m of the base's travel, rad of any
#: joint): a link 1 m from its joint moves 0.04 m, half of which the boxes' growth on each
#: side (``CLEARANCE_M``) covers between two samples.
STEP: Final = 0.04
#: At most this many samples along one motion (farther apart on a longer one).
MAX_SAMPLES: Final = 200
#: Samples merged into one box for the first check between two moving robots.
SEGMENT: Final = 8
#: How much each link's box grows (m): half the gap between two samples, and what two
#: robots' links keep between them at least (two boxes grown by it).
CLEARANCE_M: Final = 0.02
#: How long a claim waits for the moving robots in its way (s) before it is refused.
WAIT_S: Final = 300.0

#: Boxes as rows ``(x_min, y_min, z_min, x_max, y_max, z_max)``.
Boxes = np.ndarray


class Sweeper:
    """Boxes around one robot's links, standing or along planned motions."""

    def __init__(self, model: RobotModel) -> None:
        self._client = connect()
        self._body = RobotBody(self._client, model, self_collision=False)
        self._links = [j for j in range(-1, self._body.num_joints)
                       if p.getCollisionShapeData(self._body.body, j,
                                                  physicsClientId=self._client)]
        hands = {link for arm in model.arm_agents for link in self._body.gripper_links(arm)}
        #: Which rows of a sample are a hand's links (what a held object grows around).
        self._hands = np.array([j in hands for j in self._links])
        self._planar = tuple(model.base_joints[:2])
        self._lock = threading.Lock()

    def close(self) -> None:
        p.disconnect(self._client)

    def standing(self, joints: Mapping[str, float],
                 held: Sequence[tuple[Sequence[float], Sequence[float]]] = ()) -> Boxes:
        """Each link's box with the robot at ``joints``, as it is (the moving robot's boxes
        carry the clearance), and a box around each object ``held`` ``(centre, size)``."""
        with self._lock:
            self._body.set_joint_positions(joints)
            links = self._boxes(-CLEARANCE_M, 0.0)
        loads = [[*(c - r for c in centre), *(c + r for c in centre)]
                 for centre, size in held
                 for r in (0.5 * float(np.linalg.norm(size)),)]
        return np.concatenate([links, np.array(loads).reshape(-1, 6)])

    def sweep(self, start: Mapping[str, float], steps: Sequence[Step], load_m: float = 0.0
              ) -> Boxes:
        """Each link's box at samples along the planned motions among ``steps``, the robot
        at ``start`` before the first, a hand's grown by ``load_m`` more (how far what it
        holds, or takes on the way, reaches beyond it: its half diagonal); one row per link
        and sample, in order."""
        return _joined(self.sweeps(start, steps, load_m))

    def sweeps(self, start: Mapping[str, float], steps: Sequence[Step], load_m: float = 0.0
               ) -> list[Boxes]:
        """:meth:`sweep` step by step (no rows for a step that is not a planned motion)."""
        out = []
        with self._lock:
            self._body.set_joint_positions(start)
            for step in steps:
                rows = []
                if isinstance(step, Motion) and step.trajectory is not None:
                    names = step.trajectory.joint_names
                    for q in samples(names, step.trajectory.points, self._planar):
                        self._body.set_joint_positions(dict(zip(names, q, strict=True)))
                        rows.append(self._boxes(0.0, load_m))
                out.append(_joined(rows))
        return out

    def _boxes(self, extra_m: float, load_m: float) -> Boxes:
        """Each link's box, grown by ``CLEARANCE_M + extra_m``, a hand's by ``load_m``
        more."""
        boxes = np.array([[*low, *high] for low, high in (
            p.getAABB(self._body.body, j, physicsClientId=self._client) for j in self._links)])
        grow = np.full(len(boxes), CLEARANCE_M + extra_m)
        grow[self._hands] += load_m
        boxes[:, :3] -= grow[:, None]
        boxes[:, 3:] += grow[:, None]
        return boxes

    @property
    def links(self) -> int:
        return len(self._links)


def _joined(boxes: Sequence[Boxes]) -> Boxes:
    return np.concatenate(boxes) if len(boxes) else np.empty((0, 6))


def samples(names: Sequence[str], points: Sequence[Sequence[float]],
            planar: Sequence[str] = ()) -> list[np.ndarray]:
    """Configurations along a trajectory at most ``STEP`` apart (``MAX_SAMPLES`` at most),
    linear between its points, its first and last among them; ``planar``: the base's x and
    y joints, whose travel counts as one distance."""
    q = np.asarray(points, dtype=float)
    if len(q) < 2:
        return list(q)
    delta = np.abs(np.diff(q, axis=0))
    xy = [names.index(n) for n in planar if n in names]
    if len(xy) == 2:
        delta[:, xy[0]] = np.hypot(delta[:, xy[0]], delta[:, xy[1]])
    along = np.concatenate([[0.0], np.cumsum(delta.max(axis=1))])
    n = int(min(MAX_SAMPLES, max(2, np.ceil(along[-1] / STEP) + 1)))
    at = np.linspace(0.0, along[-1], n)
    return [np.array([np.interp(t, along, q[:, j]) for j in range(q.shape[1])]) for t in at]


def merged(boxes: Boxes, per: int) -> Boxes:
    """``boxes`` (``per`` rows a sample) merged over ``SEGMENT`` samples at a time: one box
    around every link of those samples."""
    if len(boxes) == 0:
        return boxes
    samples = boxes.reshape(-1, per, 6)
    out = []
    for i in range(0, len(samples), SEGMENT):
        chunk = samples[i:i + SEGMENT].reshape(-1, 6)
        out.append([*chunk[:, :3].min(axis=0), *chunk[:, 3:].max(axis=0)])
    return np.array(out)


def segments_meet(a: Boxes, per_a: int, b: Boxes, per_b: int) -> bool:
    """Whether two sweeps (``per_a`` and ``per_b`` rows a sample) have a link's box in
    common: merged segments first, then the links of each pair of segments whose merged
    boxes overlap (two PR2s across a table, their merged boxes overlapping over it, keep
    apart)."""
    coarse_a, coarse_b = merged(a, per_a), merged(b, per_b)
    if len(coarse_a) == 0 or len(coarse_b) == 0:
        return False
    low = np.maximum(coarse_a[:, None, :3], coarse_b[None, :, :3])
    high = np.minimum(coarse_a[:, None, 3:], coarse_b[None, :, 3:])
    rows_a, rows_b = SEGMENT * per_a, SEGMENT * per_b
    for i, j in np.argwhere(np.all(low < high, axis=2)):
        if overlap(a[i * rows_a:(i + 1) * rows_a], b[j * rows_b:(j + 1) * rows_b]):
            return True
    return False


def overlap(a: Boxes, b: Boxes) -> bool:
    """Whether any box of ``a`` overlaps any box of ``b``."""
    if len(a) == 0 or len(b) == 0:
        return False
    low = np.maximum(a[:, None, :3], b[None, :, :3])
    high = np.minimum(a[:, None, 3:], b[None, :, 3:])
    return bool(np.any(np.all(low < high, axis=2)))


class Reservations:
    """The claims of the robots served by one TMP Interface (see the module docstring)."""

    def __init__(self, wait_s: float = WAIT_S) -> None:
        self.wait_s = wait_s
        self._changed = threading.Condition()
        #: Each moving robot's sweep and its rows a sample.
        self._moving: dict[str, tuple[Boxes, int]] = {}
        #: Each robot's motions ended so far (its claim shrunk or released): what a robot
        #: refused for another standing in its way waits on (:meth:`wait_moved`).
        self._moves: dict[str, int] = {}
        self.waits = 0  # claims that waited for another robot's hyper-arc to end

    def claim(self, robot: str, sweep: Boxes, per: int,
              standing: Mapping[str, Callable[[], Boxes]]) -> float:
        """Reserve ``sweep`` (``per`` rows a sample) for ``robot``, once no moving robot's
        overlaps it; ``standing``: every other robot's boxes where it stands now, asked
        when it is not moving. How long it waited (s). Raises :class:`Refused`
        (``no_room``, naming the robots in the way) for a robot standing in it, or one
        still moving in it after ``wait_s``."""
        began = time.monotonic()
        deadline = began + self.wait_s
        with self._changed:
            waited = False
            while True:
                moving = sorted(r for r, (theirs, rows) in self._moving.items()
                                if r != robot and segments_meet(sweep, per, theirs, rows))
                if not moving:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    raise Refused(FailureReason.NO_ROOM, f"{', '.join(moving)} still moving "
                                  f"where {robot}'s motions go after {self.wait_s:g} s",
                                  tuple(moving))
                if not waited:
                    _log.info("%s waits for %s to end a hyper-arc in its way", robot,
                              ", ".join(moving))
                    self.waits += 1
                    waited = True
                self._changed.wait(min(left, 1.0))
            still = sorted(r for r, boxes in standing.items()
                           if r != robot and r not in self._moving and overlap(sweep, boxes()))
            if still:
                raise Refused(FailureReason.NO_ROOM, f"{', '.join(still)} stands where "
                              f"{robot}'s motions go", tuple(still))
            self._moving[robot] = (sweep, per)
            return time.monotonic() - began if waited else 0.0

    def shrink(self, robot: str, left: Boxes) -> None:
        """``robot`` has moved on: its claim is now ``left`` (a part of what it held)."""
        with self._changed:
            if robot in self._moving:
                self._moving[robot] = (left, self._moving[robot][1])
                self._moves[robot] = self._moves.get(robot, 0) + 1
                self._changed.notify_all()

    def release(self, robot: str) -> None:
        """``robot``'s hyper-arc has ended: its claim goes."""
        with self._changed:
            self._moving.pop(robot, None)
            self._moves[robot] = self._moves.get(robot, 0) + 1
            self._changed.notify_all()

    def moves(self, robot: str) -> int:
        """How many motions of ``robot`` have ended (a count to wait on)."""
        with self._changed:
            return self._moves.get(robot, 0)

    def wait_moved(self, robot: str, since: int, timeout_s: float) -> bool:
        """Wait until a motion of ``robot`` has ended after ``since`` (:meth:`moves`), at
        most ``timeout_s``: whether one did."""
        with self._changed:
            return self._changed.wait_for(lambda: self._moves.get(robot, 0) > since,
                                          timeout_s)


class SharedSpace:
    """One robot's side of the claims: its sweeps, the claims it shares with the robots of
    ``others`` and their boxes where they stand (each asked when needed)."""

    def __init__(self, robot_id: str, model: RobotModel,
                 joint_names: Mapping[str, Sequence[str]], reservations: Reservations,
                 others: Mapping[str, Callable[[], Boxes]]) -> None:
        self.robot_id = robot_id
        self._model, self._joint_names = model, joint_names
        self._sweeper = Sweeper(model)
        self._reservations, self._others = reservations, dict(others)
        #: The claimed hyper-arc's sweep, step by step.
        self._steps: list[Boxes] = []

    def close(self) -> None:
        self._sweeper.close()

    def claim(self, executed: PlanState, steps: Sequence[Step]) -> float:
        """Reserve the space ``steps`` sweep from ``executed``, a hand's grown by the half
        diagonal of the largest thing it holds or takes: how long that waited for other
        robots (s); raises :class:`Refused` (``no_room``) for a robot in it."""
        joints = dict(zip(self._model.base_joints, executed.base, strict=False))
        for agent, q in executed.arms.items():
            joints.update(zip(self._joint_names[agent], q, strict=True))
        carried = {h.object_id for h in executed.held.values()} | {
            s.object_id for s in steps if isinstance(s, Motion) and s.object_id is not None}
        sizes = [executed.objects[o].size for o in carried if o in executed.objects]
        load_m = max((0.5 * math.sqrt(z.x ** 2 + z.y ** 2 + z.z ** 2) for z in sizes),
                     default=0.0)
        self._steps = self._sweeper.sweeps(joints, steps, load_m)
        return self._reservations.claim(self.robot_id, _joined(self._steps),
                                        self._sweeper.links, self._others)

    def passed(self, k: int) -> None:
        """Step ``k`` has executed: the claim keeps where the robot stands now and the
        sweeps of the steps after it."""
        per = self._sweeper.links
        here = next((b[-per:] for b in reversed(self._steps[:k + 1]) if len(b)), None)
        left = ([] if here is None else [here]) + self._steps[k + 1:]
        self._reservations.shrink(self.robot_id, _joined(left))

    def release(self) -> None:
        self._reservations.release(self.robot_id)
        self._steps = []

    def standing(self, snapshot: KbSnapshot) -> Boxes:
        """This robot's boxes where ``snapshot`` measured it, with what its hands hold."""
        arms = self._model.arm_agents
        held = [((o.pose.position.x, o.pose.position.y, o.pose.position.z),
                 (o.size.x, o.size.y, o.size.z))
                for o in snapshot.objects if o.attached_to in arms]
        return self._sweeper.standing(snapshot.joints(self.robot_id), held)
