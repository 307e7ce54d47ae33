"""Devices as agents: timed cycles on what the knowledge base says is inside, each refusal
with its reason, and the cycle's facts in the knowledge base when it ends."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from eaog.protocol import keys
from eaog.protocol.messages import (
    BoxShape,
    DeviceCommand,
    DeviceRequest,
    Fact,
    FailureReason,
    KbQuery,
    KbSnapshot,
    KbUpdate,
    ObjectState,
    Outcome,
    Pose,
    Stamp,
    Vec3,
)
from eaog.services.device.device import Device, DeviceConfig
from eaog.services.transport import Node
from tests.support import services_in_process

CONFIG = DeviceConfig(name="steriliser", action="sterilise", effect="sterilised", cycle_s=0.3)


def box(object_id: str) -> ObjectState:
    return ObjectState(object_id=object_id, category="sample", pose=Pose(Vec3(1, 0, 1)),
                       size=Vec3(0.05, 0.05, 0.05), shape=BoxShape(Vec3(0.025, 0.025, 0.025)))


def world(*inside: str) -> KbSnapshot:
    return KbSnapshot(revision=3, stamp=Stamp(0), objects=[box("sample1"), box("glass1")],
                      facts=[Fact("in", [o, "steriliser"]) for o in inside])


def start(rid: str, *objects: str, action: str = "sterilise",
          device: str = "steriliser") -> DeviceRequest:
    return DeviceRequest(rid, device, DeviceCommand.START, action, list(objects))


def test_a_cycle_runs_then_its_facts_enter_the_kb() -> None:
    committed: list[tuple[list[Fact], str]] = []
    device = Device(CONFIG, lambda facts, rid: committed.append((facts, rid)) or 7)
    started = device.handle(start("s1", "sample1"), world("sample1", "glass1"))
    assert (started.outcome, started.running) == (Outcome.SUCCEEDED, True)
    assert 0 < started.remaining_s <= 0.3 and started.cycles == 0
    busy = device.handle(start("s2", "glass1"), world("sample1", "glass1"))
    assert (busy.outcome, busy.reason) == (Outcome.INFEASIBLE, FailureReason.DEVICE_BUSY)
    assert device.wait_idle(5.0)
    done = device.handle(DeviceRequest("st", "steriliser", DeviceCommand.STATUS), None)
    assert (done.running, done.cycles, done.kb_revision) == (False, 1, 7)
    assert done.facts == [Fact("sterilised", ["sample1"])]  # only what it was started on
    assert committed == [([Fact("sterilised", ["sample1"])], "s1")]



def test_a_cycle_cut_short_by_a_kill_ends_in_the_restarted_device(tmp_path: Path) -> None:
    """Killed mid-cycle (its timer never fires), the device's successor resumes the cycle
    from the state file: it ends when it would have, its facts are committed once under
    the cycle's request id, and the count goes on."""
    state = str(tmp_path / "steriliser.json")
    first_commits: list[str] = []
    first = Device(CONFIG, lambda facts, rid: first_commits.append(rid) or 1, state)
    assert first.handle(start("s-1", "sample1"), world("sample1")).outcome is \
        Outcome.SUCCEEDED
    first.close()  # the kill: the cycle's timer dies with the process
    committed: list[tuple[list[Fact], str]] = []
    second = Device(CONFIG, lambda facts, rid: committed.append((facts, rid)) or 9, state)
    assert second.resumed_cycle
    assert second.wait_idle(10.0)
    assert not first_commits and committed == [([Fact("sterilised", ["sample1"])], "s-1")]
    status = second.handle(DeviceRequest("s-2", "steriliser", DeviceCommand.STATUS), None)
    assert status.cycles == 1 and status.kb_revision == 9 and not status.running
    third = Device(CONFIG, lambda facts, rid: 0, state)
    assert not third.resumed_cycle  # the ended cycle is not run again

@pytest.mark.parametrize(("request_", "inside", "outcome", "reason", "words"), [
    (start("e", "sample1"), (), Outcome.INFEASIBLE, FailureReason.DEVICE_EMPTY, "is empty"),
    (start("n", "sample1"), ("glass1",), Outcome.INFEASIBLE, FailureReason.NOT_INSIDE,
     "sample1 not in steriliser (inside: glass1)"),
    (start("u", "sample9"), ("glass1",), Outcome.REJECTED, FailureReason.UNKNOWN_OBJECT,
     "no object sample9"),
    (start("a", "sample1", action="incubate"), ("sample1",), Outcome.REJECTED,
     FailureReason.INVALID_REQUEST, "does 'sterilise', not 'incubate'"),
    (start("d", "sample1", device="heater"), ("sample1",), Outcome.REJECTED,
     FailureReason.INVALID_REQUEST, "this is steriliser, not heater"),
])
def test_refusals_say_why_and_start_nothing(request_: DeviceRequest, inside: tuple[str, ...],
                                            outcome: Outcome, reason: FailureReason,
                                            words: str) -> None:
    device = Device(CONFIG, lambda facts, rid: pytest.fail("nothing may be committed"))
    ack = device.handle(request_, world(*inside))
    assert (ack.outcome, ack.reason, ack.running) == (outcome, reason, False)
    assert words in ack.detail


def test_bad_device_configs_are_refused() -> None:
    with pytest.raises(ValueError, match="cycle_s"):
        DeviceConfig(name="heater", action="incubate", effect="incubated", cycle_s=-1)
    with pytest.raises(ValueError, match="letters"):
        DeviceConfig(name="heater/1", action="incubate", effect="incubated")


def test_the_device_service_and_the_knowledge_base_over_a_node() -> None:
    """``eaog service device`` beside the real KB, composed over an in-process network."""
    device = ["--agent", "steriliser", "--action", "sterilise", "--effect", "sterilised",
              "--cycle-s", "0.2"]
    with services_in_process(("knowledge_base", ["--params", "disks=1"]), ("device", device)) \
            as transport, Node(transport, name="test") as client:
        client.wait_for(["knowledge_base", "device_steriliser"], 60)
        empty = client.call(keys.DEVICE, start("c0", "disk1"), agent="steriliser")
        assert empty.reason is FailureReason.DEVICE_EMPTY
        client.call(keys.KB_UPDATE, KbUpdate("put", "test",
                                             add_facts=[Fact("in", ["disk1", "steriliser"])]))
        started = client.call(keys.DEVICE, start("c1", "disk1"), agent="steriliser")
        assert started.outcome is Outcome.SUCCEEDED and started.running
        busy = client.call(keys.DEVICE, start("c2", "disk1"), agent="steriliser")
        assert busy.reason is FailureReason.DEVICE_BUSY
        done = started
        for k in range(200):  # bounded: the cycle lasts 0.2 s
            done = client.call(keys.DEVICE, DeviceRequest(f"st{k}", "steriliser",
                                                          DeviceCommand.STATUS),
                               agent="steriliser")
            if not done.running:
                break
            threading.Event().wait(0.05)
        assert (done.running, done.cycles) == (False, 1)
        snapshot = client.call(keys.KB_QUERY, KbQuery("after", min_revision=done.kb_revision))
        assert Fact("sterilised", ["disk1"]) in snapshot.facts
        assert snapshot.revision >= done.kb_revision > 0
