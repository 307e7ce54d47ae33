"""What the TMP Interface reports off its place (the Task Planner's recoveries act on it):
real PR2, IK, OMPL planners and simulator in the tidy scene, without the transport."""

from __future__ import annotations

from collections.abc import Iterator

import msgspec
import pytest

from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    KbUpdate,
    Outcome,
    Pose,
    Vec3,
)
from tests.support import TaskWorld, task_world


@pytest.fixture
def table() -> Iterator[TaskWorld]:
    with task_world("tidy", {"boxes": 2}, seed=1) as world:
        yield world


def _push(world: TaskWorld, oid: str, dx: float) -> None:
    """Push ``oid`` in the world and let the KB know, as two agreeing frames would."""
    assert world.sim._shift(oid, dx, 0.0) is None  # the simulator's own disturbance
    obj = next(o for o in world.kb.snapshot().objects if o.object_id == oid)
    p = obj.pose.position
    moved = msgspec.structs.replace(obj, pose=Pose(Vec3(p.x + dx, p.y, p.z),
                                                   obj.pose.orientation))
    world.kb.update(KbUpdate(f"push-{oid}", "perception", objects=[moved]))


def _bin(world: TaskWorld, box: int) -> ActionRequest:
    actions = [Action(ActionKind.PICK, arm, {"object": f"box{box}", "at": f"table_spot{box}"})
               for arm in ("right_arm",)]
    actions.append(Action(ActionKind.PLACE, "right_arm", {"object": f"box{box}", "at": "bin"}))
    return ActionRequest(f"bin{box}", 0, f"bin/{box}/right_arm", actions)


def test_a_box_pushed_off_its_spot_is_reported_and_its_own_pick_takes_it_from_there(
        table: TaskWorld) -> None:
    """box1 pushed 5 cm off table_spot1 (a point place: 3 cm): reported displaced from the
    place the KB's fact still holds it at, through a hyper-arc that moves only box2; then
    the task's own pick "at table_spot1" grounds from where it is seen, and nothing is off
    any more."""
    assert table.tmpi.displaced() == []
    _push(table, "box1", 0.05)
    (seen,) = table.tmpi.displaced()
    assert (seen.object, seen.category, seen.place, seen.seen_at) == (
        "box1", "box", "table_spot1", "table_spot1")
    assert seen.off_m == pytest.approx(0.05, abs=1e-3)
    result = table.tmpi.attempt(_bin(table, 2))  # box2 into the bin: box1 stays off
    assert result.outcome is Outcome.SUCCEEDED, result.detail
    assert [d.object for d in result.displaced] == ["box1"]
    assert table.kb.holds("on", "box1", "table_spot1")  # the belief stands, displaced
    result = table.tmpi.attempt(_bin(table, 1))
    assert result.outcome is Outcome.SUCCEEDED, result.detail
    assert result.displaced == [] and table.kb.holds("in", "box1", "bin")


def test_what_another_robots_hand_holds_is_left_to_that_robot(table: TaskWorld) -> None:
    """box2 in a hand of another robot (an agent this robot's part has no arm of, as the KB
    has it from that robot's part): this robot's hyper-arc records box1 in the bin and
    leaves box2's hold, pose and facts as they were (it wrote them as no hand's, before)."""
    from eaog.protocol.messages import Fact

    box2 = next(o for o in table.kb.snapshot().objects if o.object_id == "box2")
    held = msgspec.structs.replace(box2, attached_to="helper_arm")
    table.kb.update(KbUpdate("helper-takes-box2", "tmp_interface", objects=[held],
                             remove_facts=[Fact("on", ["box2", "table_spot2"])],
                             add_facts=[Fact("holding", ["helper_arm", "box2"])]))
    result = table.tmpi.attempt(_bin(table, 1))
    assert result.outcome is Outcome.SUCCEEDED, result.detail
    after = table.kb.snapshot()
    facts = {(f.predicate, tuple(f.args)) for f in after.facts}
    assert ("holding", ("helper_arm", "box2")) in facts and ("in", ("box1", "bin")) in facts
    assert not any(f.args and f.args[0] == "box2" for f in after.facts
                   if f.predicate != "holding")
    assert next(o for o in after.objects if o.object_id == "box2") == held
