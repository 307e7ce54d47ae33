"""The Knowledge Base: revisions, compare-and-set, idempotent updates, gated perception."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from eaog.protocol.messages import (
    Detection,
    Detections,
    Fact,
    FailureReason,
    KbSnapshot,
    KbUpdate,
    Outcome,
    Pose,
    RobotState,
    Stamp,
    Vec3,
)
from eaog.services.knowledge_base.kb import ANSWERS_KEPT, KbState, KnowledgeBase
from eaog.services.knowledge_base.node import KnowledgeBaseService
from eaog.services.persist import read_state
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects


def _kb() -> KnowledgeBase:
    return KnowledgeBase(hanoi_objects(HanoiLayout(2)), [Fact("on", ["disk1", "rodA"])])


def test_every_change_bumps_the_revision_and_compare_and_set_refuses_stale_writers() -> None:
    kb = _kb()
    assert kb.snapshot().revision == 0
    first = kb.update(KbUpdate("u1", "test", expected_revision=0,
                               add_facts=[Fact("holding", ["right_arm", "disk1"])],
                               remove_facts=[Fact("on", ["disk1", "rodA"])]))
    assert first.outcome is Outcome.SUCCEEDED and first.revision == 1
    assert kb.holds("holding", "right_arm", "disk1") and not kb.holds("on", "disk1", "rodA")
    stale = kb.update(KbUpdate("u2", "test", expected_revision=0,
                               add_facts=[Fact("on", ["disk1", "rodB"])]))
    assert stale.outcome is Outcome.REJECTED and stale.reason is FailureReason.STALE_REVISION
    assert kb.revision == 1 and not kb.holds("on", "disk1", "rodB")


def test_a_retried_update_is_applied_once() -> None:
    kb = _kb()
    update = KbUpdate("same", "test", add_facts=[Fact("clean", ["glass1"])])
    assert kb.update(update) == kb.update(update)
    assert kb.revision == 1


def _seen(x: float, y: float, sigma: float = 0.001, frame: int = 2) -> Detections:
    pose = Pose(Vec3(x, y, 0.9))  # the height is ignored: the support decides it
    return Detections(Stamp(1, frame), "head",
                      [Detection("disk1", "disk", pose, Vec3(0.2, 0.2, 0.03), sigma)])


def test_perception_moves_resting_objects_within_the_gate_only() -> None:
    kb = _kb()
    before = kb.object("disk1").pose.position
    assert kb.apply_detections(_seen(before.x + 0.004, before.y - 0.002)) == ["disk1"]
    after = kb.object("disk1").pose.position
    assert (after.x, after.y, after.z) == (before.x + 0.004, before.y - 0.002, before.z)
    assert kb.apply_detections(_seen(before.x + 0.05, before.y)) == []  # outside the gate
    assert kb.apply_detections(_seen(before.x, before.y, sigma=0.02)) == []  # unsure
    assert kb.perception_rejected == 2
    assert kb.object("disk1").pose.position == after


def test_a_detection_within_the_deadband_confirms_the_belief_and_changes_nothing() -> None:
    """A fit scattering by tenths of a millimetre must not rewrite the world each frame
    (the TMP Interface plans the next hyper-arc against the world it predicts)."""
    kb = _kb()
    at = kb.object("disk1").pose.position
    revision = kb.revision
    assert kb.apply_detections(_seen(at.x + 0.0003, at.y - 0.0003)) == []  # 0.42 mm off
    assert kb.revision == revision and kb.object("disk1").pose.position == at
    assert kb.apply_detections(_seen(at.x + 0.0004, at.y - 0.0004, frame=3)) == ["disk1"]
    held = msgspec.structs.replace(kb.object("disk1"), attached_to="right_arm")
    kb.update(KbUpdate("grasp", "test", objects=[held]))
    at = kb.object("disk1").pose.position
    assert kb.apply_detections(_seen(at.x, at.y, frame=4)) == ["disk1"]  # 0.3 m higher
    assert kb.object("disk1").pose.position.z == 0.9


def test_perception_never_moves_the_map() -> None:
    kb = _kb()
    rod = kb.object("rodA").pose.position
    seen = Detections(Stamp(1, 3), "head", [Detection("rodA", "rod", Pose(Vec3(rod.x + 0.003,
                                                                            rod.y, rod.z)),
                                                      Vec3(0.02, 0.02, 0.1), 0.001)])
    assert kb.apply_detections(seen) == []
    assert kb.object("rodA").pose.position == rod


def test_a_restarted_kb_resumes_its_revision_facts_and_answers(tmp_path: Path) -> None:
    """The service saves the KB at every revision; a new process resuming the file is the
    same KB: revision, facts, poses, and a retried update answered, not applied again."""
    state = tmp_path / "kb.json"
    published: list[KbSnapshot] = []
    service = KnowledgeBaseService(_kb(), published.append, str(state))
    update = KbUpdate("u1", "test", add_facts=[Fact("holding", ["right_arm", "disk1"])],
                      remove_facts=[Fact("on", ["disk1", "rodA"])])
    first = service.update(update)
    at = next(o for o in published[-1].objects if o.object_id == "disk1").pose.position
    assert service.detect(_seen(at.x + 0.004, at.y)).accepted == ["disk1"]
    saved = read_state(state, KbState, "kb")
    assert saved is not None and saved.revision == published[-1].revision == 2
    again = _kb()
    again.restore(saved)
    assert again.snapshot().facts == published[-1].facts
    assert again.snapshot().objects == published[-1].objects
    assert again.update(update) == first and again.revision == 2
    state.write_text("{not json", encoding="utf-8")
    with pytest.raises(ValueError, match=r"kb .*kb\.json"):
        read_state(state, KbState, "kb")


def test_update_answers_are_bounded() -> None:
    kb = _kb()
    for n in range(ANSWERS_KEPT + 10):
        kb.update(KbUpdate(f"u{n}", "test", add_facts=[Fact("clean", [f"g{n}"])]))
    assert len(kb.state().answers) == ANSWERS_KEPT
    assert kb.state().answers[0].request_id == "u10"


def test_an_object_seen_elsewhere_on_two_agreeing_frames_is_moved_there() -> None:
    """A disturbance moves an object past the gate: the first sharp detection there (sigma
    at most 2.5 mm) is held (``pending``), the next that agrees within 3 mm moves the belief
    whole; one that does not agree, or a less sharp one, moves nothing."""
    kb = _kb()
    at = kb.object("disk1").pose.position
    assert kb.apply_detections(_seen(at.x + 0.03, at.y)) == []
    assert kb.last_pending == ["disk1"] and kb.last_rejected == ["disk1"]
    assert kb.apply_detections(_seen(at.x + 0.03, at.y + 0.01, frame=3)) == []  # 1 cm apart
    assert kb.object("disk1").pose.position == at
    assert kb.apply_detections(_seen(at.x + 0.03, at.y + 0.012, sigma=0.004, frame=4)) == []
    assert kb.last_pending == [] and kb.last_rejected == ["disk1"]  # sure, not sharp: refused
    assert kb.apply_detections(_seen(at.x + 0.03, at.y + 0.011, frame=5)) == []
    assert kb.apply_detections(_seen(at.x + 0.031, at.y + 0.012, frame=6)) == ["disk1"]
    assert kb.last_relocated == ["disk1"] and kb.relocations == 1
    moved = kb.object("disk1").pose.position
    assert (moved.x, moved.y, moved.z) == (at.x + 0.031, at.y + 0.012, 0.9)  # height too


def test_an_object_the_hand_found_elsewhere_moves_on_detections_only_sure_not_sharp(
        ) -> None:
    """Contact contradicts the belief (``KbUpdate.contradicted``: the fingers hit the object
    they closed around): two agreeing detections at sigma 4 mm, past the relocation's 2.5 mm
    bar but within the gate's 5 mm, move it, once; uncontradicted, they move nothing."""
    kb = _kb()
    at = kb.object("disk1").pose.position
    for frame in (2, 3):
        assert kb.apply_detections(_seen(at.x + 0.022, at.y, sigma=0.004, frame=frame)) == []
    assert kb.object("disk1").pose.position == at
    kb.update(KbUpdate("touched", "tmp_interface", contradicted=["disk1", "ghost"]))
    assert kb.state().contradicted == ["disk1"]  # an object it holds only; kept on restart
    assert kb.apply_detections(_seen(at.x + 0.022, at.y, sigma=0.004, frame=4)) == []
    assert kb.last_pending == ["disk1"]
    assert kb.apply_detections(_seen(at.x + 0.0225, at.y, sigma=0.004, frame=5)) == ["disk1"]
    assert kb.object("disk1").pose.position.x == pytest.approx(at.x + 0.0225)
    assert kb.state().contradicted == []  # taken in: the sharp bar holds again
    assert kb.apply_detections(_seen(at.x + 0.05, at.y, sigma=0.004, frame=6)) == []
    assert kb.apply_detections(_seen(at.x + 0.05, at.y, sigma=0.004, frame=7)) == []
    assert kb.object("disk1").pose.position.x == pytest.approx(at.x + 0.0225)


def test_a_contradicted_belief_far_off_moves_on_detections_a_sixth_as_unsure() -> None:
    """A box taken from a belief 44 mm off sits that far off in the fingers, seen at 5.1 mm
    (the hand hides it): contradicted, two agreeing detections move it, since the move is
    over six sigmas; seen at 9 mm, they do not."""
    kb = _kb()
    at = kb.object("disk1").pose.position
    kb.update(KbUpdate("touched", "tmp_interface", contradicted=["disk1"]))
    for frame in (2, 3):
        assert kb.apply_detections(_seen(at.x + 0.044, at.y, sigma=0.009, frame=frame)) == []
    assert kb.object("disk1").pose.position == at
    assert kb.apply_detections(_seen(at.x + 0.044, at.y, sigma=0.0051, frame=4)) == []
    assert kb.apply_detections(_seen(at.x + 0.044, at.y, sigma=0.0051, frame=5)) == ["disk1"]
    assert kb.object("disk1").pose.position.x == pytest.approx(at.x + 0.044)


def test_a_detection_outside_the_gate_disputes_the_belief_sure_or_not() -> None:
    """What the goal's verification reads: an object seen outside the gate is in doubt,
    whether the detection was sharp (pending), merely sure, or not sure at all; one seen
    within the gate, even unsure, is not; nor is one the KB just moved there."""
    kb = _kb()
    at = kb.object("disk1").pose.position
    for sigma in (0.002, 0.004, 0.02):
        kb.apply_detections(_seen(at.x + 0.03, at.y, sigma=sigma))
        assert kb.last_disputed == ["disk1"], sigma
        kb.apply_detections(_seen(at.x, at.y, frame=9))  # seen home again: clears pending
    kb.apply_detections(_seen(at.x + 0.004, at.y, sigma=0.02, frame=10))  # near, unsure
    assert kb.last_rejected == ["disk1"] and kb.last_disputed == []
    kb.apply_detections(_seen(at.x + 0.03, at.y, frame=11))
    kb.apply_detections(_seen(at.x + 0.03, at.y, frame=12))  # two agreeing sharp frames
    assert kb.last_relocated == ["disk1"] and kb.last_disputed == []


def test_a_camera_that_repeats_an_impossible_frame_never_moves_the_belief() -> None:
    """What a faulty or forged camera sends, frame after frame, sharp and agreeing: an
    object outside the room, or a jump no disturbance makes, is refused every time with
    the reason, and never held as pending (so no second frame can make it so)."""
    kb = KnowledgeBase(hanoi_objects(HanoiLayout(2)), room=(-1.0, 1.5, -1.5, 1.5))
    at = kb.object("disk1").pose.position
    for x, y, why in ((at.x + 50.0, at.y, "outside the room"),
                      (at.x + 0.6, at.y, "farther than a disturbance moves a thing")):
        for frame in range(5):
            assert kb.apply_detections(_seen(x, y, sigma=0.0001, frame=frame)) == []
            assert kb.last_rejected == ["disk1"] and kb.last_pending == []
            assert why in kb.last_why["disk1"], kb.last_why
        assert kb.object("disk1").pose.position == at and kb.relocations == 0
    # Within reason, two agreeing sharp frames still move it (a disturbance).
    kb.apply_detections(_seen(at.x + 0.2, at.y, frame=7))
    assert kb.last_why["disk1"].startswith("outside the 10 mm gate: held")
    assert kb.apply_detections(_seen(at.x + 0.2, at.y, frame=8)) == ["disk1"]


def test_the_wire_refuses_what_no_world_holds() -> None:
    """The frame the hostile tester sent (a pose of 1e308, size -1, sigma -5) does not
    decode: no service sees it."""
    from eaog.protocol import codec

    good = _seen(0.5, 0.0)
    codec.decode(codec.encode(good), Detections)
    for bad in (b'"x":1e308', b'"position_sigma_m":-5', b'"x":-1.0,"y":0.2,"z":0.03}'):
        text = codec.encode(good)
        if bad.startswith(b'"x":1e308'):
            text = text.replace(b'"x":0.5', bad, 1)
        elif bad.startswith(b'"position_sigma_m"'):
            text = text.replace(b'"position_sigma_m":0.001', bad, 1)
        else:
            text = text.replace(b'"x":0.2,"y":0.2,"z":0.03}', bad, 1)
        assert text != codec.encode(good), bad
        with pytest.raises(msgspec.ValidationError):
            codec.decode(text, Detections)


def test_an_update_holds_this_worlds_objects_in_this_room_only() -> None:
    """What a writer with the right credentials may still not write: an object moved off the
    room's floor, one resized, one no scene holds (an obstacle found on the way may come)."""
    kb = KnowledgeBase(hanoi_objects(HanoiLayout(2)), room=(-1.0, 1.5, -1.5, 1.5))
    disk = kb.object("disk1")
    at = disk.pose.position
    wrong = {
        "outside the room": msgspec.structs.replace(disk, pose=Pose(Vec3(-900.0, at.y, at.z))),
        "not this world's": msgspec.structs.replace(disk, size=Vec3(9.0, 9.0, 9.0)),
        "no object 'ghost' in this world": msgspec.structs.replace(disk, object_id="ghost"),
    }
    for why, obj in wrong.items():
        result = kb.update(KbUpdate(f"u-{why}", "tmp_interface", objects=[obj]))
        assert (result.outcome, result.reason) == (Outcome.REJECTED,
                                                   FailureReason.INVALID_REQUEST), why
        assert why in result.detail, result.detail
    assert kb.revision == 0 and kb.object("disk1") == disk
    box = msgspec.structs.replace(disk, object_id="box", category="obstacle")
    assert kb.update(KbUpdate("u-box", "tmp_interface", objects=[box])).outcome is \
        Outcome.SUCCEEDED


def test_a_robot_state_names_the_robots_own_joints() -> None:
    kb = _kb()
    first = RobotState(["r_a", "r_b"], [0.0, 0.1])
    assert kb.update(KbUpdate("joints", "tmp_interface", robots={"pr2": first})).outcome is \
        Outcome.SUCCEEDED
    ghost = RobotState(["r_a", "ghost"], [0.0, 0.1])
    result = kb.update(KbUpdate("ghost", "tmp_interface", robots={"pr2": ghost}))
    assert (result.outcome, result.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
    assert "robot pr2's joints are 2 known ones" in result.detail
    assert kb.snapshot().robots == {"pr2": first}
    assert kb.snapshot().joints("pr2") == {"r_a": 0.0, "r_b": 0.1}


def test_each_robot_of_the_world_has_its_own_state_and_no_other_robot_has_one() -> None:
    """Two robots of one model: each one's joints under its id, neither overwriting the
    other's; a state of a robot the world does not hold is refused."""
    kb = KnowledgeBase(hanoi_objects(HanoiLayout(2)), robot_ids=["a", "b"])
    a, b = RobotState(["j"], [0.1]), RobotState(["j"], [0.2])
    assert kb.update(KbUpdate("a", "tmp_interface", robots={"a": a})).outcome is \
        Outcome.SUCCEEDED
    assert kb.update(KbUpdate("b", "tmp_interface", robots={"b": b})).outcome is \
        Outcome.SUCCEEDED
    assert kb.snapshot().robots == {"a": a, "b": b}
    stranger = kb.update(KbUpdate("c", "tmp_interface", robots={"c": a}))
    assert (stranger.outcome, stranger.reason) == (Outcome.REJECTED,
                                                    FailureReason.INVALID_REQUEST)
    assert "no robot 'c' in this world (its robots: a, b)" in stranger.detail
