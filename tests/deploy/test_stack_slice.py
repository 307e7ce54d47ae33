"""The first slice of the real stack, end to end: the supervisor brings up router, recorder,
knowledge base and right-arm motion planner from the documented profile (on a free loopback
port, recording into tmp_path); a client queries the KB, plans, retries a plan by id, asks for
an impossible goal; then the recording must hold every request and reply the client sent and
received (sent == recorded). Waits are liveliness or replies, never sleeps."""

from __future__ import annotations

import io
import itertools
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest

from eaog.deploy.profile import load_profile
from eaog.deploy.supervisor import Supervisor
from eaog.protocol import codec, keys
from eaog.protocol.keys import CallPolicy, Channel, Rpc
from eaog.protocol.messages import (
    BoxShape,
    FailureReason,
    JointGoal,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    ObjectState,
    Outcome,
    PlanRequest,
    Pose,
    Vec3,
)
from eaog.services.recorder.recording import open_recording
from eaog.services.transport import Node, TransportConfig
from tests.pr2 import HOME
from tests.support import free_port

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
PROFILE = REPO / "deploy" / "profiles" / "stack-test.toml"
AGENT = "right_arm"
#: Bound on one call on a shared 2-core machine (a plan takes milliseconds to a second).
CALL_S = 30.0
CALL = CallPolicy(deadline_s=CALL_S)
#: HOME with the shoulder pan 0.3 rad towards the table: free (checked against the Hanoi scene
#: with the planner's own ArmChecker when this test was written).
NEAR_HOME = [HOME[AGENT][0] + 0.3, *HOME[AGENT][1:]]
#: Top-down IK solution for (0.60, -0.15, table top - 2 cm): the fingertips are in the table.
IN_TABLE = [0.2054, 0.9137, 0.4484, -0.7551, 2.8680, -1.3702, 3.0389]
#: A 10 cm box around the tool frame at NEAR_HOME (0.356, -0.286, 0.996); HOME stays free.
OBSTACLE = ObjectState("obstacle", "obstacle", Pose(Vec3(0.356, -0.286, 0.996)),
                       Vec3(0.1, 0.1, 0.1), shape=BoxShape(Vec3(0.05, 0.05, 0.05)))




class Lines(io.StringIO):
    """A thread-safe sink for the stack's output (printed after the test, shown on failure)."""

    def __init__(self) -> None:
        super().__init__()
        self._lock = threading.Lock()

    def write(self, text: str) -> int:
        with self._lock:
            return super().write(text)

    def text(self) -> str:
        with self._lock:
            return self.getvalue()


class Stack(msgspec.Struct):
    supervisor: Supervisor
    endpoint: str
    recording: Path
    output: Lines


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    """The documented profile, moved to a free port and a recording in ``tmp_path``."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    recording = tmp_path / "stack.mcap"
    text = PROFILE.read_text()
    assert '"tcp/127.0.0.1:7447"' in text and '"stack-test.mcap"' in text
    profile = tmp_path / "stack.toml"
    profile.write_text(text.replace('"tcp/127.0.0.1:7447"', f'"{endpoint}"')
                       .replace('"stack-test.mcap"', f'"{recording}"'))
    output = Lines()
    supervisor = Supervisor(load_profile(profile), output=output)
    try:
        supervisor.start()
        yield Stack(supervisor, endpoint, recording, output)
    finally:
        supervisor.stop()
        print(output.text())


def plan_request(request_id: str, goal: list[float], revision: int) -> PlanRequest:
    return PlanRequest(request_id=request_id, agent=AGENT, start=list(HOME[AGENT]),
                       goal=JointGoal(goal), kb_revision=revision, seed=1, time_limit_s=5.0)


def test_stack_answers_and_records_everything(stack: Stack) -> None:
    run = uuid.uuid4().hex[:8]
    ids: set[str] = set()

    def rid(name: str) -> str:
        ids.add(f"{name}-{run}")
        return f"{name}-{run}"

    # The test plays the TMP Interface (the profile admits its identity; the router's ACL
    # lets no one else ask for plans).
    as_tmpi = TransportConfig(connect=(stack.endpoint,),
                              credentials=str(stack.supervisor.credentials("tmp_interface")))
    as_operator = TransportConfig(connect=(stack.endpoint,),
                                  credentials=str(stack.supervisor.credentials()))
    with Node(as_tmpi, name="test-client") as client, \
            Node(as_operator, name="test-watcher") as watcher:
        snapshot = client.call(keys.KB_QUERY, KbQuery(rid("query")), policy=CALL)
        by_category = Counter(o.category for o in snapshot.objects)
        assert by_category == {"table": 1, "rod": 3, "disk": 2}
        assert {(f.predicate, *f.args) for f in snapshot.facts} == {
            ("on", "disk1", "rodA"), ("on", "disk2", "rodA")}

        free = plan_request(rid("near-home"), NEAR_HOME, snapshot.revision)
        first = client.call(keys.PLAN, free, policy=CALL, robot="pr2", agent=AGENT)
        assert (first.outcome, first.reason) == (Outcome.SUCCEEDED, FailureReason.NONE), first
        assert first.trajectory is not None and len(first.trajectory.points) >= 2
        assert first.trajectory.points[0] == list(HOME[AGENT])
        assert first.trajectory.points[-1] == NEAR_HOME

        # A retry of the same id is answered from the cache: the very same result, including
        # the time it took, so the planner did not plan again.
        again = client.call(keys.PLAN, free, policy=CALL, robot="pr2", agent=AGENT)
        assert again == first

        sunk = client.call(keys.PLAN, plan_request(rid("in-table"), IN_TABLE, snapshot.revision),
                           policy=CALL, robot="pr2", agent=AGENT)
        assert (sunk.outcome, sunk.reason) == (Outcome.INFEASIBLE,
                                               FailureReason.GOAL_IN_COLLISION), sunk
        assert sunk.trajectory is None and "table" in sunk.detail

        # The KB publishes each new revision; the planner mirrors it before planning against
        # it (a request for a revision it has not seen yet is REJECTED as stale: ask again).
        published: list[KbSnapshot] = []
        seen = threading.Event()

        def on_snapshot(message: KbSnapshot) -> None:
            published.append(message)
            seen.set()

        watcher.subscribe(keys.KB_SNAPSHOT, on_snapshot)  # the TMP Interface may not read it
        add = KbUpdate(rid("add-obstacle"), "test", expected_revision=snapshot.revision,
                       objects=[OBSTACLE])
        added = client.call(keys.KB_UPDATE, add, policy=CALL)
        assert (added.outcome, added.revision) == (Outcome.SUCCEEDED, snapshot.revision + 1)
        stale = client.call(keys.KB_UPDATE, msgspec.structs.replace(add, request_id=rid(
            "stale")), policy=CALL)
        assert (stale.outcome, stale.reason) == (Outcome.REJECTED, FailureReason.STALE_REVISION)
        assert seen.wait(CALL_S) and published[-1].revision == added.revision
        assert "obstacle" in {o.object_id for o in published[-1].objects}
        end = time.monotonic() + CALL_S
        for attempt in itertools.count():
            blocked = client.call(keys.PLAN, plan_request(rid(f"blocked-{attempt}"),
                                                          NEAR_HOME, added.revision),
                                  policy=CALL, robot="pr2", agent=AGENT)
            if blocked.reason is not FailureReason.STALE_REVISION or time.monotonic() > end:
                break
        assert (blocked.outcome, blocked.reason) == (Outcome.INFEASIBLE,
                                                     FailureReason.GOAL_IN_COLLISION), blocked
        assert "obstacle" in blocked.detail
        counters = client.counters()

    stack.supervisor.stop()
    recording = open_recording(stack.recording)
    assert not recording.truncated, recording.note
    mine: Counter[str] = Counter()
    # The concrete keys of the client's calls, and what travels on each.
    channels: dict[str, Channel[Any]] = {
        channel.key(**_fields(rpc)): channel
        for rpc in (keys.KB_QUERY, keys.KB_UPDATE, keys.PLAN)
        for channel in (rpc.requests, rpc.replies)}
    for message in recording.messages():
        channel = channels.get(message.key)
        if channel is not None and codec.decode(message.payload,
                                                channel.message).request_id in ids:
            mine[message.key] += 1
    sent = {k: v for k, v in counters.sent.items() if k.endswith("/req")}
    received = {k: v for k, v in counters.received.items() if k.endswith("/rep")}
    # At least one sample per call (more if a call retried): nothing else, and all recorded.
    least: list[tuple[Rpc[Any, Any], int]] = [(keys.KB_QUERY, 1), (keys.KB_UPDATE, 2),
                                             (keys.PLAN, 4)]
    for rpc, count in least:
        req, rep = rpc.requests.key(**_fields(rpc)), rpc.replies.key(**_fields(rpc))
        assert sent.get(req, 0) >= count and received.get(rep, 0) >= count, counters
    assert len(sent) == len(received) == len(least), counters
    assert mine == Counter({**sent, **received}), (mine, counters)


def _fields(rpc: Rpc[Any, Any]) -> dict[str, str]:
    return {"robot": "pr2", "agent": AGENT} if rpc is keys.PLAN else {}
