"""Hostile payloads answered without harm: whatever a request key receives is either served,
answered ``Rejected`` naming the problem (when its request id can be read), or counted;
never a traceback, never a handler called on garbage. Over zenoh and in process."""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import msgspec
import pytest

from eaog.protocol import codec, keys
from eaog.protocol.messages import (
    FailureReason,
    KbQuery,
    KbSnapshot,
    MissionRequest,
    Outcome,
    Rejected,
    Stamp,
)
from eaog.services.recorder import McapRecorder
from eaog.services.recorder.recording import open_recording
from eaog.services.transport import RequestRejected, Sample
from tests.services.transport.conftest import BOTH, NodeFactory

WAIT_S = 10.0
DEEP = b'{"type":"kb_query","request_id":"d","min_revision":' + b"[" * 100_000 + b"]" * 100_000 \
    + b"}"


@pytest.mark.parametrize(("payload", "says"), [
    (b"not json", "malformed"),
    (b'{"request_id": "x"}', "missing required field `type`"),
    (b'{"type": "kb_update", "request_id": "x", "source": "s"}', "Invalid value 'kb_update'"),
    (b'{"type": "kb_query", "request_id": "x", "min_revision": "NaN"}', "Expected `int`"),
    (DEEP, "Expected `int`"),
])
def test_the_codec_refuses_what_is_not_the_message(payload: bytes, says: str) -> None:
    with pytest.raises(msgspec.DecodeError, match=f"(?i){says}"):
        codec.decode(payload, KbQuery)


def test_deep_nesting_and_size_are_decode_errors_not_crashes() -> None:
    nested = b'{"type":"mission_request","request_id":"m","task":"t","parameters":' + \
        b"[" * 200_000 + b"]" * 200_000 + b"}"
    with pytest.raises(msgspec.DecodeError):
        codec.decode(nested, MissionRequest)
    with pytest.raises(msgspec.DecodeError, match="over the limit"):
        codec.decode(b'{"type":"kb_query","request_id":"' + b"a" * 1000 + b'"}', KbQuery,
                     max_bytes=100)


@BOTH
def test_unreadable_requests_are_answered_rejected_and_the_handler_never_sees_them(
        make_node: NodeFactory) -> None:
    server, fuzzer = make_node("knowledge_base"), make_node("fuzzer", max_payload_bytes=2**20)
    calls: list[KbQuery] = []

    def handle(query: KbQuery) -> KbSnapshot:
        calls.append(query)
        return KbSnapshot(revision=7, stamp=Stamp(0))

    server.serve(keys.KB_QUERY, handle)
    server.declare_alive("knowledge_base")
    fuzzer.wait_for(["knowledge_base"], WAIT_S)
    replies: queue.Queue[Sample] = queue.Queue()
    rep_key, req_key = keys.KB_QUERY.replies.key(), keys.KB_QUERY.requests.key()
    fuzzer.subscribe_raw(rep_key, replies.put)
    fuzzer.wait_subscribers([rep_key], WAIT_S)
    hostile = {b"r1": b"not json", b"r2": b'{"request_id": "r2"}', b"r3": DEEP,
               b"r4": b'{"type":"kb_query","request_id":"' + b"z" * (5 * 2**20) + b'"}'}
    for rid, payload in hostile.items():
        fuzzer.publish_raw(req_key, payload, attachment=rid)
    # Without a readable id there is no one to answer: counted, not replied to.
    fuzzer.publish_raw(req_key, b'{"type":"kb_query","request_id":""}')
    fuzzer.publish_raw(req_key, b"garbage", attachment=b"\x00\xff")
    got = {}
    for _ in hostile:
        sample = replies.get(timeout=WAIT_S)
        rejected = codec.decode_reply(sample.payload, KbSnapshot)
        assert isinstance(rejected, Rejected)
        got[rejected.request_id] = rejected
    assert set(got) == {"r1", "r2", "r3", "r4"}
    assert all(r.reason.value == "invalid_request" and req_key in r.detail for r in got.values())
    assert "missing required field `type`" in got["r2"].detail
    assert "over the limit" in got["r4"].detail
    # The empty id is found on the service's worker thread: wait for the counts to settle.
    assert server.wait_counters(lambda c: (c.rejected_requests, c.unanswerable_requests)
                                == (4, 2), WAIT_S), server.counters()
    assert server.counters().decode_errors == 5
    assert calls == []  # the handler never saw any of it
    # The service still serves.
    reply = fuzzer.call(keys.KB_QUERY, KbQuery("fine"))
    assert reply.revision == 7 and [q.request_id for q in calls] == ["fine"]


@BOTH
def test_a_rejected_reply_fails_the_call_with_the_reason(make_node: NodeFactory) -> None:
    """A caller whose request the server could not read hears why at once, not a timeout."""
    caller, answerer = make_node("caller"), make_node("answerer")
    req_key, rep_key = keys.KB_QUERY.requests.key(), keys.KB_QUERY.replies.key()

    def answer(sample: Sample) -> None:
        assert sample.attachment is not None
        rid = sample.attachment.decode()
        answerer.publish_raw(rep_key, codec.encode(Rejected(rid, f"{req_key}: unreadable")),
                             attachment=sample.attachment)

    answerer.subscribe_raw(req_key, lambda s: threading.Thread(target=answer, args=(s,)).start())
    caller.wait_subscribers([req_key], WAIT_S)
    with pytest.raises(RequestRejected, match="unreadable"):
        caller.call(keys.KB_QUERY, KbQuery("q1"))


def test_a_mission_names_a_task_never_a_path(make_node: NodeFactory) -> None:
    from eaog.services.task_planner.node import TaskPlannerService

    service = TaskPlannerService(make_node("task_planner"))
    for task in ("/etc/hostname", "../graphs/hanoi", "graphs/hanoi.toml", "towers"):
        result = service.mission(MissionRequest(f"m-{task}", task))
        assert result.outcome is Outcome.REJECTED, task
        assert result.detail.startswith(f"unknown task {task!r} (this planner serves: ")
        assert "habitat" in result.detail and "hanoi" in result.detail
        assert "Errno" not in result.detail and "TOML" not in result.detail


def test_the_task_planner_serves_the_task_it_was_started_with(make_node: NodeFactory,
                                                              tmp_path: Path) -> None:
    """A stack started for a user's task (a graph file of theirs) serves it by its name,
    and no other."""
    import shutil

    from eaog.services.task_planner.node import TaskPlannerConfig, TaskPlannerService

    example = Path(__file__).resolve().parents[3] / "docs" / "examples" / "pantry"
    for name in ("pantry.toml", "pantry.scene.toml"):
        shutil.copy(example / name, tmp_path / name)
    config = TaskPlannerConfig(task=str(tmp_path / "pantry.toml"))
    assert config.tasks() == {"pantry": tmp_path / "pantry.toml"}
    service = TaskPlannerService(make_node("task_planner"), tasks=config.tasks())
    refused = service.mission(MissionRequest("m-1", "hanoi", {"disks": 1}))
    assert refused.outcome is Outcome.REJECTED
    assert refused.detail == "unknown task 'hanoi' (this planner serves: pantry)"
    with pytest.raises(ValueError, match="no graph named 'nowhere'"):
        TaskPlannerConfig(task="nowhere")


def test_a_mission_on_a_graph_no_approval_matches_is_refused(make_node: NodeFactory,
                                                              tmp_path: Path) -> None:
    from eaog.graphs.approval import scene_of
    from eaog.graphs.spec import resolve_graph
    from eaog.services.task_planner.node import TaskPlannerService

    approvals = tmp_path / "approvals.json"  # none: nothing approved
    node = make_node("task_planner")
    service = TaskPlannerService(node, approvals=approvals)
    result = service.mission(MissionRequest("m-1", "hanoi", {"disks": 2}))
    assert result.outcome is Outcome.REJECTED
    assert "hanoi.toml has never been approved" in result.detail
    assert "eaog graph approve" in result.detail
    relaxed = TaskPlannerService(node, approval="unapproved", approvals=approvals)
    hanoi = resolve_graph("hanoi")
    assert relaxed._approved(hanoi, scene_of(hanoi)).startswith(
        "UNAPPROVED (the Task Planner runs with --approval unapproved): ")


def test_a_recording_with_hostile_samples_stays_readable(tmp_path: Path) -> None:
    path = tmp_path / "hostile.mcap"
    good = codec.encode(KbQuery("ok"))
    with McapRecorder(path) as recorder:
        recorder.record(keys.KB_QUERY.requests.key(), good, 1)
        recorder.record(keys.KB_QUERY.requests.key(), DEEP, 2)
        recorder.record(keys.KB_QUERY.requests.key(), b"not json", 3)
        recorder.record(keys.KB_QUERY.requests.key(), good, 4)
    recording = open_recording(path)
    values = [d.message for d in recording.decoded()]
    assert values == [KbQuery("ok"), KbQuery("ok")]
    assert recording.invalid[keys.KB_QUERY.requests.key()] == 2


def test_the_robot_moves_only_the_agent_its_key_names() -> None:
    """A body naming the left arm, sent on the right arm's execute key, is refused and
    nothing moves (the key says which agent may move, not the body)."""
    from eaog.protocol.messages import ExecuteRequest, RobotStateQuery, Trajectory
    from eaog.services.transport import Node
    from tests.pr2 import HOME
    from tests.support import services_in_process

    with services_in_process(("world", ["--params", "disks=1"]),
                             ("robot", ["--params", "disks=1"])) as transport, \
            Node(transport, name="tmp_interface") as node:
        node.wait_for(["robot_pr2"], WAIT_S)
        before = node.call(keys.ROBOT_STATE, RobotStateQuery("s1"), robot="pr2")
        left = [f"l_{j}" for j in ("shoulder_pan_joint", "shoulder_lift_joint",
                                   "upper_arm_roll_joint", "elbow_flex_joint",
                                   "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint")]
        moved = [HOME["left_arm"][0] - 0.3, *HOME["left_arm"][1:]]
        ack = node.call(keys.EXECUTE, ExecuteRequest("x1", "left_arm", Trajectory(left, [moved])),
                        robot="pr2", agent="right_arm")
        assert (ack.outcome, ack.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST), ack
        assert "right_arm's key" in ack.detail
        after = node.call(keys.ROBOT_STATE, RobotStateQuery("s2"), robot="pr2")
        assert after.positions == before.positions
        # On its own key the same body runs.
        ok = node.call(keys.EXECUTE, ExecuteRequest("x2", "left_arm", Trajectory(left, [moved])),
                       robot="pr2", agent="left_arm")
        assert ok.outcome is Outcome.SUCCEEDED, ok.detail
