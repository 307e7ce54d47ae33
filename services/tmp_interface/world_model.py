"""The world the TMP Interface believes, kept between motions and hyper-arcs: where it starts
from (the KB's, with the grasps of what the hands hold), how each motion advances it, and
what is written back into the KB once the robot has executed (measured joints, moved and held
objects, the placement facts the skills read off that world).

Apart from the interface because grounding, executing, a motion stopped short, the safe
stop and plan-ahead all advance and record the same world; they share this object instead
of the interface's private state. It owns the one thing that outlives a hyper-arc: the world
as the last one left it (``last``), whose values the next one keeps where they agree.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import msgspec

from eaog.graphs.robot import RobotModel
from eaog.graphs.scene import Scene
from eaog.protocol.messages import (
    Fact,
    GripperCommand,
    KbSnapshot,
    KbUpdate,
    ObjectState,
)
from eaog.services.pr2.grasp import compose, grip_width, invert
from eaog.services.pr2.model import BASE_AGENT, gap_of
from eaog.services.pr2.scene import pose_from
from eaog.services.tmp_interface.reach import Reach
from eaog.services.tmp_interface.skills import Skill
from eaog.services.tmp_interface.state import PLACED, TAKEN_FROM, Held, Motion, PlanState

if TYPE_CHECKING:
    from eaog.services.tmp_interface.interface import KnowledgeBase, Robot

#: Facts about where movable objects are: rewritten from the executed world after each
#: hyper-arc (the devices' own facts, such as ``sterilised``, are theirs to write).
PLACEMENT_PREDICATES = frozenset({"on", "in", "holding", TAKEN_FROM})


def _about(fact: Fact) -> str | None:
    """The object a placement fact is about (``holding(agent, object)``, ``on(object,
    place)``...)."""
    index = 1 if fact.predicate == "holding" else 0
    return fact.args[index] if len(fact.args) > index else None


def initial_gaps(snapshot: KbSnapshot, model: RobotModel, robot: str) -> dict[str, float]:
    """Robot ``robot``'s finger gaps as measured (the inverse of each gripper's gap fit)."""
    joints = snapshot.joints(robot)
    return {a: gap_of(model, a, joints) for a in model.arm_agents}


class WorldModel:
    """The TMP Interface's world between motions (see the module docstring): ``skills``
    say which objects they move (``covers``) and read the placement facts off a world."""

    def __init__(self, kb: KnowledgeBase, robot: Robot, reach: Reach,
                 skills: Sequence[Skill]) -> None:
        self.kb = kb
        self.robot = robot
        self.reach = reach
        self.skills = skills
        self.joint_names = reach.joint_names
        #: The world as the last hyper-arc left it, as far as the TMP Interface knows: the
        #: next one starts from the KB's, with this one's values where they agree.
        self._last: PlanState | None = None

    @property
    def last(self) -> PlanState | None:
        """The world as the last record left it (None: nothing recorded yet)."""
        return self._last

    def start_places(self, scene: Scene) -> None:
        """The symbolic state starts where the scene puts things: the placement facts the
        skills read off the scene's start world, for each object the KB holds none of (a
        restarted process adds none: what it holds since is the KB's). Read off the world
        as first seen, a container misplaced into the row containers are set aside in
        would be believed set aside already."""
        snapshot = self.kb.snapshot()
        start = {o.object_id: o for o in scene.objects}
        world = PlanState.from_snapshot(
            msgspec.structs.replace(snapshot, objects=[start.get(o.object_id, o)
                                                       for o in snapshot.objects]),
            self.joint_names, {}, self.reach.model, self.reach.stand,
            robot=self.reach.robot_id)
        known = {f.args[0] for f in snapshot.facts
                 if f.predicate in PLACEMENT_PREDICATES and f.args}
        facts = [f for skill in self.skills for f in skill.facts(world)
                 if f.args and f.args[0] not in known]
        if facts:
            self.kb.update(KbUpdate(request_id=f"tmp_interface/start-places/{snapshot.revision}",
                                    source="tmp_interface", add_facts=facts))

    def start(self, snapshot: KbSnapshot) -> PlanState:
        """The world a hyper-arc (or a safe stop) starts from: ``snapshot``'s, the fingers as
        measured, what the hands hold adopted, and the last world's values where they agree."""
        model = self.reach.model
        robot = self.reach.robot_id
        state = PlanState.from_snapshot(snapshot, self.joint_names,
                                        initial_gaps(snapshot, model, robot), model,
                                        self.reach.stand, robot=robot)
        self.adopt_held(snapshot, state)
        if self._last is not None:
            state.take_round_off_from(self._last)
        return state

    def adopt_held(self, snapshot: KbSnapshot, state: PlanState) -> None:
        """Objects the KB says are in a gripper: recover their grasp from the arm's pose."""
        for obj in snapshot.objects:
            if obj.attached_to in self.reach.model.arm_agents:
                tool = self.reach.tool(obj.attached_to, state.arms[obj.attached_to],
                                       state.base)
                state.touched.add(obj.object_id)
                state.held[obj.attached_to] = Held(obj.object_id,
                                                   compose(invert(tool),
                                                           state.poses[obj.object_id]))
                if obj.shape is not None:
                    state.gaps[obj.attached_to] = grip_width(obj.shape)

    def advance(self, state: PlanState, motion: Motion) -> None:
        """The world after ``motion`` and its gripper command."""
        agent = motion.agent
        if agent == BASE_AGENT:
            state.base = list(motion.goal)
            for arm, in_hand in state.held.items():
                tool = self.reach.tool(arm, state.arms[arm], state.base)
                state.poses[in_hand.object_id] = compose(tool, in_hand.tool_t_object)
            return
        state.arms[agent] = list(motion.goal)
        tool = self.reach.tool(agent, motion.goal, state.base)
        held = state.held.get(agent)
        if held is not None:
            state.poses[held.object_id] = compose(tool, held.tool_t_object)
        if motion.gripper_after is GripperCommand.GRASP and motion.object_id is not None:
            obj = motion.object_id
            state.believed.pop(obj, None)  # taken: where it rests next is what counts
            state.touched.add(obj)
            state.held[agent] = Held(obj, compose(invert(tool), state.poses[obj]))
            shape = state.objects[obj].shape
            if shape is not None:
                state.gaps[agent] = grip_width(shape)
        elif motion.gripper_after is GripperCommand.RELEASE:
            released = state.held.pop(agent, None)
            if released is not None:  # set down (taken by an earlier try, too): where it
                state.believed.pop(released.object_id, None)  # rests is what counts
                state.touched.add(released.object_id)
            if motion.gap is not None:
                state.gaps[agent] = motion.gap

    def carry_held(self, world: PlanState) -> None:
        """Put every held object where its hand is now."""
        for agent, held in world.held.items():
            tool = self.reach.tool(agent, world.arms[agent], world.base)
            world.poses[held.object_id] = compose(tool, held.tool_t_object)

    def covered(self, obj: ObjectState) -> bool:
        """Whether a skill moves ``obj`` (what is not covered stays where the KB has it)."""
        return any(skill.covers(obj) for skill in self.skills)

    def record(self, request_id: str, world: PlanState, contradicted: Sequence[str] = (),
               taken: Mapping[str, str] | None = None) -> None:
        """Write what was executed into the KB: measured joints, moved and held objects, and
        the placement facts the skills read off that world (``on``, ``in``, ``holding``);
        ``world`` becomes ``last``. ``taken``: what a hyper-arc that failed picked, and where
        from; while it stays in the hand, the symbolic state holds it there
        (``TAKEN_FROM``). Letting perception look after it is the caller's."""
        snapshot = self.kb.snapshot()
        measured = self.robot.measured_state()
        joints = dict(zip(measured.joint_names, measured.joint_positions, strict=True))
        model = self.reach.model
        if model.base_joints:
            world.base = [joints.get(n, v) for n, v in zip(model.base_joints, world.base,
                                                           strict=True)]
        for agent in model.arm_agents:  # an arm stopped short of its goal: held objects with it
            world.arms[agent] = [joints.get(n, v) for n, v in
                                 zip(self.joint_names[agent], world.arms[agent], strict=True)]
        self.carry_held(world)
        # Only what this robot's hands held, took or set down is its to rewrite: the rest
        # stands where the KB has it, as perception saw it or as another robot's hyper-arc
        # (running beside this one) recorded it; what another robot holds is that robot's.
        theirs = {f.args[1] for f in snapshot.facts if f.predicate == "holding"
                  and len(f.args) == 2 and f.args[0] not in model.arm_agents}
        movable = {o.object_id for o in snapshot.objects if self.covered(o)
                   and o.object_id in world.touched and o.object_id not in theirs}
        objects = [msgspec.structs.replace(obj, pose=pose_from(*world.poses[obj.object_id]),
                                           attached_to=world.holder_of(obj.object_id))
                   for obj in snapshot.objects
                   if obj.object_id in movable and obj.object_id in world.poses]
        old = [f for f in snapshot.facts if f.predicate in PLACEMENT_PREDICATES
               and movable.intersection(f.args)]
        new = [Fact("holding", [agent, h.object_id]) for agent, h in world.held.items()]
        # Only what a hand took moves in the symbolic state (a grasp drops the object's
        # belief): one no hand took keeps its placement fact wherever it is seen, and is
        # displaced from it (``displaced``). A container misplaced 5 cm towards the row it
        # is set aside in stood in that row's region, so the facts read off the world put
        # it there, and its own pick "at" its home was refused until the depth bound
        # (Habitat (3,2), misplaced 5 cm, seed 9).
        kept = {oid for oid in world.believed if world.holder_of(oid) is None}
        for skill in self.skills:
            new.extend(f for f in skill.facts(world)
                       if not (f.predicate in PLACED and f.args and f.args[0] in kept))
        new.extend(f for f in old if f.predicate in PLACED and f.args and f.args[0] in kept)
        # An object the hyper-arc left standing at no place was pushed there (nothing is
        # set down outside a place): the state still holds it where it was, and it is
        # displaced from there (``displaced``) until a recovery or the task moves it.
        placed = {f.args[0] for f in new if f.args}
        new.extend(f for f in old if f.predicate != "holding" and f.args
                   and f.args[0] not in placed and world.holder_of(f.args[0]) is None)
        still = {f.args[0]: f.args[1] for f in old if f.predicate == TAKEN_FROM
                 and len(f.args) == 2}
        for oid, place in {**(taken or {}), **still}.items():
            if world.holder_of(oid) is not None:
                new.append(Fact(TAKEN_FROM, [oid, place]))
        new = [f for f in new if _about(f) in movable]
        self.kb.update(KbUpdate(request_id=f"{request_id}/kb",
                                source="tmp_interface", remove_facts=old, add_facts=new,
                                objects=objects, robots={self.reach.robot_id: measured},
                                contradicted=list(contradicted)))
        self._last = world.copy()
