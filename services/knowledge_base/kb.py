"""The Knowledge Base's core: symbolic facts and geometric poses under one revision number.

Every change bumps the revision; a change that names an ``expected_revision`` is applied only
if the KB is still there (compare-and-set), so two writers cannot silently overwrite each
other. Updates are idempotent per request id: a retried update gets its first answer.

No transport here: ``node.py`` serves it (``keys.KB_QUERY``, ``keys.KB_UPDATE`` and
``keys.KB_DETECT``, perception's detections through the gate) and publishes
``keys.KB_SNAPSHOT`` at every revision.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence

import msgspec

from eaog.graphs.scene_model import STANDARD_FIXTURES
from eaog.protocol.messages import (
    Detections,
    Fact,
    FailureReason,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    KbUpdateResult,
    ObjectState,
    Outcome,
    Pose,
    RobotState,
    Stamp,
    Vec3,
)

#: Update answers kept for retried request ids (oldest forgotten first): a retry comes
#: within a call's deadline, long before this many other updates.
ANSWERS_KEPT = 4096
#: How far one detection may put an object from where the KB holds it (m): farther, it is
#: not that object moving (a fit on another one, a faulty or forged camera), however many
#: frames agree. A disturbance pushes things centimetres; what the robot carries the KB
#: follows through the TMP Interface's updates, not through the camera.
JUMP_M = 0.5
#: Heights (m) an object's centre may be seen at: the scene check's rooms are at most 5 m
#: high.
SEEN_Z_M = (-0.1, 5.0)


class KbState(msgspec.Struct, forbid_unknown_fields=True):
    """Everything a restarted KB must resume: its revision (mirrors and compare-and-set
    writers go by it), facts, objects, the robots, and the answers to recent update ids."""

    revision: int
    facts: list[Fact]
    objects: list[ObjectState]
    robots: dict[str, RobotState]
    answers: list[KbUpdateResult]
    perception_updates: int = 0
    perception_rejected: int = 0
    contradicted: list[str] = []


def _fact_key(fact: Fact) -> tuple[str, tuple[str, ...]]:
    return (fact.predicate, tuple(fact.args))


class KnowledgeBase:
    """World model: objects by id, a set of facts, each robot's joints; versioned."""

    def __init__(self, objects: Sequence[ObjectState] = (), facts: Iterable[Fact] = (),
                 robots: Mapping[str, RobotState] | None = None,
                 fixed_categories: Iterable[str] = STANDARD_FIXTURES,
                 room: Sequence[float] | None = None,
                 robot_ids: Iterable[str] | None = None) -> None:
        """``robot_ids``: the world's robots (the scene's), the only ones a state is taken
        for (None: any). ``fixed_categories`` are the map: perception never moves them (a
        rod seen past an arm is fitted centimetres off, and a gate relative to the last pose
        would let such errors walk it away). ``room``: the floor ``[x_min, x_max, y_min,
        y_max]`` (m) no detection outside of which is believed."""
        self.revision = 0
        self._objects: dict[str, ObjectState] = {o.object_id: o for o in objects}
        self._facts: dict[tuple[str, tuple[str, ...]], Fact] = {_fact_key(f): f for f in facts}
        self._robots: dict[str, RobotState] = dict(robots or {})
        self.robot_ids = None if robot_ids is None else frozenset(robot_ids)
        self._answers: OrderedDict[str, KbUpdateResult] = OrderedDict()
        self.perception_updates = 0
        self.perception_rejected = 0
        self.last_rejected: list[str] = []  # ids the gate refused in the last frame
        #: Detections farther than this from the KB's pose, or less sure, are not applied.
        self.gate_m = 0.01
        self.max_sigma_m = 0.005
        #: Detections nearer than this to the KB's pose confirm it instead of replacing it
        #: (a deadband): a ring's fit scatters by a few tenths of a millimetre from frame to
        #: frame, and a belief rewritten by every frame is a world the TMP Interface could
        #: never predict, so a hyper-arc planned while the robot executes the one before
        #: would always be planned again. Well under the planners' 1 mm contact tolerance.
        self.confirm_m = 0.0005
        #: A sharp detection outside the gate (sigma at most ``relocate_sigma_m``) is held,
        #: not applied; the next sharp one of the same object within ``relocate_agree_m`` of
        #: it moves the belief there whole (the object was moved: a disturbance). Measured:
        #: the bad fits of undisturbed runs were 23-47 mm off with sigma 4.5-41 mm (4.5: a
        #: Habitat container's top face cut short by what stood before it, taken in at the
        #: 5 mm of ``max_sigma_m`` it moved the container 27 mm off); the moved objects were
        #: seen with 0.3 mm (a ring) and 2.1 mm (a wholly seen container's face).
        self.relocate_sigma_m = 0.0025
        self.relocate_agree_m = 0.003
        self._pending: dict[str, Vec3] = {}
        #: Objects an execution found not where they are believed (``KbUpdate.contradicted``):
        #: two agreeing detections move them at ``max_sigma_m``, the gate's own bar, not only
        #: at ``relocate_sigma_m``, or at a sigma ``contradicted_sigmas`` times smaller than
        #: the distance they move it. A sample pushed inside the steriliser is seen through
        #: its open top at sigma 4 mm, never sharper, and the hand hit it at each try; a box
        #: taken from a belief 44 mm off, held that far off in the fingers, is seen at
        #: 5.1 mm, and every placement planned from the belief hit the bin's wall.
        self._contradicted: set[str] = set()
        self.contradicted_sigmas = 6.0
        self.last_pending: list[str] = []
        self.last_disputed: list[str] = []  # detected outside the gate in the last frame
        self.last_relocated: list[str] = []
        self.relocations = 0
        self.fixed_categories = frozenset(fixed_categories)
        self.room = None if room is None else tuple(room)
        #: Why each detection of the last frame was refused, by object id.
        self.last_why: dict[str, str] = {}

    # --- keeping ----------------------------------------------------------------------------

    def state(self) -> KbState:
        return KbState(self.revision, list(self._facts.values()), list(self._objects.values()),
                       dict(self._robots), list(self._answers.values()),
                       self.perception_updates,
                       self.perception_rejected, sorted(self._contradicted))

    def restore(self, state: KbState) -> None:
        """Take the saved state whole; the map (fixed categories, gates) stays this KB's."""
        self.revision = state.revision
        self._facts = {_fact_key(f): f for f in state.facts}
        self._objects = {o.object_id: o for o in state.objects}
        self._robots = dict(state.robots)
        self._answers = OrderedDict((a.request_id, a) for a in state.answers)
        self.perception_updates = state.perception_updates
        self.perception_rejected = state.perception_rejected
        self._contradicted = set(state.contradicted)

    # --- reading ----------------------------------------------------------------------------

    def snapshot(self) -> KbSnapshot:
        return KbSnapshot(revision=self.revision, stamp=Stamp.from_ns(time.time_ns()),
                          facts=list(self._facts.values()), objects=list(self._objects.values()),
                          robots=dict(self._robots), fixed=sorted(self.fixed_categories))

    def query(self, request: KbQuery) -> KbSnapshot:
        """The current snapshot (the caller retries if it needs a later revision)."""
        return self.snapshot()

    def object(self, object_id: str) -> ObjectState:
        try:
            return self._objects[object_id]
        except KeyError:
            raise KeyError(f"the knowledge base has no object {object_id!r}") from None

    def facts(self, predicate: str) -> list[Fact]:
        return [f for f in self._facts.values() if f.predicate == predicate]

    def holds(self, predicate: str, *args: str) -> bool:
        return (predicate, args) in self._facts

    # --- writing ----------------------------------------------------------------------------

    def update(self, request: KbUpdate) -> KbUpdateResult:
        """Apply a compare-and-set change; the same request id is applied at most once."""
        if request.request_id in self._answers:
            return self._answers[request.request_id]
        wrong = self._unworldly(request.objects) or self._not_the_robots(request.robots)
        if request.expected_revision is not None and request.expected_revision != self.revision:
            result = KbUpdateResult(request.request_id, Outcome.REJECTED, self.revision,
                                    FailureReason.STALE_REVISION)
        elif wrong is not None:
            result = KbUpdateResult(request.request_id, Outcome.REJECTED, self.revision,
                                    FailureReason.INVALID_REQUEST, wrong)
        else:
            for fact in request.remove_facts:
                self._facts.pop(_fact_key(fact), None)
            for fact in request.add_facts:
                self._facts[_fact_key(fact)] = fact
            for obj in request.objects:
                self._objects[obj.object_id] = obj
            self._contradicted.update(o for o in request.contradicted if o in self._objects)
            self._robots.update(request.robots)
            self.revision += 1
            result = KbUpdateResult(request.request_id, Outcome.SUCCEEDED, self.revision)
        self._answers[request.request_id] = result
        while len(self._answers) > ANSWERS_KEPT:
            self._answers.popitem(last=False)
        return result

    def _unworldly(self, objects: Sequence[ObjectState]) -> str | None:
        """Why an update's objects cannot be the world's, or None: the world holds the
        scene's objects, each of its shape and size, and obstacles found on the way, all in
        the room."""
        for obj in objects:
            known = self._objects.get(obj.object_id)
            if known is None and obj.category != "obstacle":
                return (f"no object {obj.object_id[:80]!r} in this world (only an obstacle "
                        "found on the way may be added)")
            if known is not None and (obj.category, obj.size, obj.shape) != (
                    known.category, known.size, known.shape):
                return f"{obj.object_id}: its category, size or shape is not this world's"
            where = self._outside(obj.pose.position)
            if where is not None:
                return f"{obj.object_id}: {where}"
        return None

    def _not_the_robots(self, robots: Mapping[str, RobotState]) -> str | None:
        """Why robot states are not this world's robots', or None: each is of a robot of
        the world, and once the KB knows a robot's joints (its first report), every state
        of it names the same ones (a robot does not grow a joint)."""
        for rid, robot in robots.items():
            if self.robot_ids is not None and rid not in self.robot_ids:
                return (f"no robot {rid[:80]!r} in this world (its robots: "
                        f"{', '.join(sorted(self.robot_ids))})")
            known = self._robots.get(rid)
            if known is not None and known.joint_names and (
                    set(robot.joint_names) != set(known.joint_names)):
                return (f"robot {rid}'s joints are {len(known.joint_names)} known ones; this "
                        f"state names {len(robot.joint_names)} others")
        return None

    def _outside(self, seen: Vec3) -> str | None:
        """Why a point cannot hold an object's centre (off the room's floor, or at a height
        no room has), or None."""
        if self.room is not None:
            x0, x1, y0, y1 = self.room
            if not (x0 <= seen.x <= x1 and y0 <= seen.y <= y1):
                return (f"seen at ({seen.x:.3g}, {seen.y:.3g}) m: outside the room "
                        f"[{x0:g}, {x1:g}] x [{y0:g}, {y1:g}]")
        if not SEEN_Z_M[0] <= seen.z <= SEEN_Z_M[1]:
            return f"seen {seen.z:.3g} m high: no room is ({SEEN_Z_M[0]:g}-{SEEN_Z_M[1]:g} m)"
        return None

    def _implausible(self, seen: Vec3, belief: Vec3) -> str | None:
        """Why an object cannot be where a detection puts it, or None: outside the room, or
        farther from its belief than any disturbance moves a thing (``JUMP_M``)."""
        outside = self._outside(seen)
        if outside is not None:
            return outside
        jump = math.dist((seen.x, seen.y, seen.z), (belief.x, belief.y, belief.z))
        if jump > JUMP_M:
            return (f"seen {jump:.3g} m from where it is held: farther than a disturbance "
                    f"moves a thing ({JUMP_M:g} m)")
        return None

    def apply_detections(self, detections: Detections) -> list[str]:
        """Fold perception into the model: a resting object takes the detected horizontal
        position when the detection is sure (sigma) and close to what the KB expects (gate);
        its height stays the one its support implies (a ring cannot float); a held object
        takes the detected position whole. A detection within ``confirm_m`` of the belief
        confirms it and changes nothing. A detection outside the gate is counted, not
        applied: a partly hidden ring can be fitted far off, and one bad fit must not move a
        disk off its rod; only two sharp ones that agree move it (``relocate_sigma_m``).
        Returns the ids of the objects changed."""
        changed: list[ObjectState] = []
        self.last_rejected, self.last_pending, self.last_relocated = [], [], []
        self.last_disputed, self.last_why = [], {}
        for d in detections.detections:
            current = self._objects.get(d.object_id)
            if current is None or current.category in self.fixed_categories:
                continue
            here = current.pose.position
            implausible = self._implausible(d.pose.position, here)
            if implausible is not None:  # never held as pending: no frame makes it so
                self._pending.pop(d.object_id, None)
                self.perception_rejected += 1
                self.last_rejected.append(d.object_id)
                self.last_disputed.append(d.object_id)
                self.last_why[d.object_id] = implausible
                continue
            dx, dy = d.pose.position.x - here.x, d.pose.position.y - here.y
            sure = d.position_sigma_m <= self.max_sigma_m
            far = (dx * dx + dy * dy) ** 0.5 > self.gate_m
            sharp = (max(self.max_sigma_m, math.hypot(dx, dy) / self.contradicted_sigmas)
                     if d.object_id in self._contradicted else self.relocate_sigma_m)
            if far and d.position_sigma_m <= sharp:
                seen = d.pose.position
                before = self._pending.pop(d.object_id, None)
                if before is None or math.hypot(seen.x - before.x,
                                                seen.y - before.y) > self.relocate_agree_m:
                    self._pending[d.object_id] = seen
                    self.perception_rejected += 1
                    self.last_rejected.append(d.object_id)
                    self.last_pending.append(d.object_id)
                    self.last_disputed.append(d.object_id)
                    self.last_why[d.object_id] = (f"outside the {self.gate_m * 1000:g} mm "
                                                  "gate: held until a second sharp frame "
                                                  "agrees")
                    continue
                # Two sharp frames agree: the object is elsewhere. Its support is unknown
                # here, so it takes the detected height too.
                self.relocations += 1
                self._contradicted.discard(d.object_id)
                self.last_relocated.append(d.object_id)
                changed.append(msgspec.structs.replace(current, pose=Pose(
                    Vec3(seen.x, seen.y, seen.z), current.pose.orientation,
                    current.pose.frame)))
                continue
            self._pending.pop(d.object_id, None)
            if far or not sure:
                self.perception_rejected += 1
                self.last_rejected.append(d.object_id)
                if far:
                    self.last_disputed.append(d.object_id)
                self.last_why[d.object_id] = (
                    f"outside the {self.gate_m * 1000:g} mm gate and not sharp enough to "
                    "move it" if far else f"not sure enough (sigma "
                    f"{d.position_sigma_m * 1000:.1f} mm over {self.max_sigma_m * 1000:g} mm)")
                continue
            # A held object has no support: all of the detection is news (it is how the TMP
            # Interface learns the true grasp); a resting one keeps its support's height.
            held = current.attached_to is not None
            dz = d.pose.position.z - here.z if held else 0.0
            if (dx * dx + dy * dy + dz * dz) ** 0.5 <= self.confirm_m:
                continue  # confirmed
            z = d.pose.position.z if held else here.z
            pose = Pose(Vec3(d.pose.position.x, d.pose.position.y, z),
                        current.pose.orientation, current.pose.frame)
            changed.append(msgspec.structs.replace(current, pose=pose))
        if changed:
            self.update(KbUpdate(request_id=f"perception-{detections.stamp.to_ns()}",
                                 source="perception", objects=changed))
            self.perception_updates += 1
        return [o.object_id for o in changed]
