"""One wiring: the profile's services composed in one process make the decisions they make as
separate processes over Zenoh, and an in-process run records like the stack does."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from eaog.deploy.compose import Composition, program_argv
from eaog.deploy.mission import VIEWER, run_hanoi
from eaog.deploy.profile import DEFAULT_PROFILE, ProfileError, expanded, load_profile
from eaog.deploy.redecide import redecide
from eaog.deploy.supervisor import StackFailed
from eaog.protocol import keys
from eaog.protocol.messages import ActionRequest, ActionResult
from eaog.services.recorder.recording import open_recording
from tests.support import free_port


def _actions(path: Path) -> list[tuple[str, str, str]]:
    """Every hyper-arc the Task Planner asked for, in order, with its outcome and reason."""
    decoded = list(open_recording(path).decoded((keys.ACTION.requests, keys.ACTION.replies)))
    asked = {m.message.request_id: m.message for m in decoded
             if isinstance(m.message, ActionRequest)}
    answers = [m.message for m in decoded if isinstance(m.message, ActionResult)]
    seen: dict[str, tuple[str, str, str]] = {}
    for result in answers:
        request = asked[result.request_id]
        seen.setdefault(result.request_id,
                        (request.hyperarc, result.outcome.value, result.reason.value))
    return list(seen.values())


@pytest.mark.integration
def test_in_process_and_stack_make_the_same_decisions(tmp_path: Path) -> None:
    local = load_profile(DEFAULT_PROFILE)
    router = msgspec.structs.replace(local.router, listen=(f"tcp/127.0.0.1:{free_port()}",))
    profile = msgspec.structs.replace(local, router=router)
    composed = run_hanoi(2, 1, in_process=True, profile=profile, progress=None,
                         record=tmp_path / "in-process.mcap")
    stacked = run_hanoi(2, 1, profile=profile, progress=None, record=tmp_path / "stack.mcap")
    assert composed.mode == "in-process" and stacked.mode == "stack"
    for run in (composed, stacked):
        assert run.success and run.final_state_ok, run.message
        assert run.messages is not None and run.messages.sent == run.messages.recorded > 100
    # The same services: every one of the profile's, each answering for itself (but the
    # viewer, left out in one process: there it would hold the GIL beside the robot).
    services = expanded(profile, {"disks": "2"}).services
    assert {s.name for s in composed.services} | {VIEWER} == {s.name for s in stacked.services} \
        == {s.token for s in services}
    assert VIEWER not in {s.name for s in composed.services}
    assert len({s.pid for s in composed.services}) == 1  # all in this one process
    assert len({s.pid for s in stacked.services}) == len(services)
    # The same decisions, step by step, and the same geometry behind them.
    assert _actions(tmp_path / "in-process.mcap") == _actions(tmp_path / "stack.mcap")
    assert composed.moves == stacked.moves and composed.alternatives == stacked.alternatives
    assert {a: (m.mp_attempts, m.mp_failures, m.motions_executed)
            for a, m in composed.agents.items()} == \
        {a: (m.mp_attempts, m.mp_failures, m.motions_executed)
         for a, m in stacked.agents.items()}
    # Each recording re-decides to the end with the other's decisions.
    for path in ("in-process.mcap", "stack.mcap"):
        verdict = redecide(tmp_path / path)
        assert verdict.matches and verdict.complete, verdict.first_mismatch


def test_profile_commands_name_their_service_program() -> None:
    assert program_argv(["python", "-m", "eaog.deploy.cli", "service", "robot", "--disks",
                         "3"]) == ("robot", ["--disks", "3"])
    assert program_argv(["python", "-m", "eaog.services.knowledge_base", "--connect",
                         "x"]) == ("knowledge_base", ["--connect", "x"])
    with pytest.raises(ProfileError, match="not an eaog service"):
        program_argv(["python", "-m", "http.server"])
    with pytest.raises(ProfileError, match="not an eaog service"):
        program_argv(["/usr/bin/env", "true"])


def test_the_default_profile_composes_every_service_and_refuses_a_bad_argument(
        tmp_path: Path) -> None:
    profile = load_profile(DEFAULT_PROFILE)
    every = Composition(profile, {"disks": "2", "record": str(tmp_path / "run.mcap")})
    assert every.tokens == tuple(s.token for s in expanded(profile).services)
    assert "motion_planner_pr2_right_arm" in every.tokens  # one per arm of the Hanoi graph
    habitat = Composition(profile, {"task": "habitat", "params": "samples=1"},
                          leave_out=("recorder",))
    assert {"motion_planner_pr2_base", "device_steriliser", "device_heater"} <= set(habitat.tokens)
    assert every.endpoint.startswith("inproc/")
    without = Composition(profile, {"disks": "2"}, leave_out=("recorder",))
    assert "recorder" not in without.tokens
    with pytest.raises(ProfileError, match=r"tmp_interface: bad arguments .*--seed x"):
        Composition(profile, {"disks": "2", "seed": "x"}, leave_out=("recorder",))


def test_a_service_that_cannot_start_names_itself_and_stops_the_rest() -> None:
    profile = load_profile(DEFAULT_PROFILE)
    # The TMP Interface waits for planners that are left out: it never becomes ready.
    planners = tuple(s.name for s in profile.services if s.name.startswith("motion_planner"))
    spec = msgspec.structs.replace(profile, ready_timeout_s=5.0, services=tuple(
        s for s in profile.services if s.name not in planners))
    composition = Composition(spec, {"disks": "1"}, leave_out=("recorder",))
    with pytest.raises(StackFailed, match="tmp_interface") as caught:
        composition.start()
    assert "tmp_interface" in caught.value.failed
    assert composition.errors() == {}  # stopped while waiting for its peers: no error
