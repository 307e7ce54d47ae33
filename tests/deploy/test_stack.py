"""The distributed stack for real: ``eaog run hanoi`` brings up the router and eight service
processes (explicit loopback port, multicast scouting off), runs a mission over Zenoh,
records every message, and takes the stack down. No fixed sleeps: every wait is on a line
the processes print, bounded in time."""

from __future__ import annotations

import base64
import io
import json
import os
import queue
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import PIL.Image
import pytest

from eaog.deploy.metrics import from_recording
from eaog.deploy.profile import DEFAULT_PROFILE, expanded, load_profile
from eaog.protocol.messages import ActionRequest
from eaog.services.recorder.node import identity
from eaog.services.recorder.recording import open_recording
from eaog.services.tmp_interface.node import JOURNAL
from eaog.services.transport.access import default_folder
from tests.conftest import GRAPHS
from tests.deploy.test_supervisor import gone
from tests.support import RouterProcess, free_port, line_queue, stop_process

#: Bound on a whole N=2/3 mission with stack start and stop (about 15 s here).
MISSION_S = 300.0

pytestmark = pytest.mark.integration

#: The stack's services, by liveliness name: the profile's list (for Hanoi: both arms).
STACK_SERVICES = tuple(s.token for s in expanded(load_profile(DEFAULT_PROFILE)).services)


def _eaog(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """One ``eaog`` command to its end (bounded), its output captured."""
    return subprocess.run([sys.executable, "-m", "eaog.deploy.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=MISSION_S, check=False)


def _profile(tmp_path: Path) -> tuple[Path, int]:
    """The shipped local profile on a free loopback port (its live view's too)."""
    port = free_port()
    text = DEFAULT_PROFILE.read_text(encoding="utf-8")
    assert "tcp/127.0.0.1:7447" in text and 'viewer_port = "8765"' in text
    path = tmp_path / "profile.toml"
    path.write_text(text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
                    .replace('viewer_port = "8765"', f'viewer_port = "{free_port()}"'),
                    encoding="utf-8")
    return path, port


@dataclass
class Mission:
    """``eaog run hanoi`` as a child process, its stderr read line by line."""

    process: subprocess.Popen[str]
    lines: queue.Queue[str | None]
    seen: list[str] = field(default_factory=list)
    killed_ns: int = 0

    def wait_line(self, pattern: str, timeout_s: float = MISSION_S) -> re.Match[str]:
        regex = re.compile(pattern)
        for line in self.seen:
            if (match := regex.search(line)) is not None:
                return match
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            self.seen.append(line)
            if (match := regex.search(line)) is not None:
                return match
        tail = "".join(self.seen[-30:])
        raise AssertionError(f"no line matching {pattern!r}; last lines:\n{tail}")

    def finish(self, timeout_s: float = MISSION_S) -> int:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=1.0)
            except queue.Empty:
                if self.process.poll() is not None:
                    break
                continue
            if line is None:
                break
            self.seen.append(line)
        return self.process.wait(max(1.0, end - time.monotonic()))

    def close(self) -> None:
        stop_process(self.process, 30)
        if self.process.stderr is not None:
            self.process.stderr.close()

    def pid_of(self, service: str) -> int:
        return int(self.wait_line(rf"\[supervisor\] started {service} \(pid (\d+)\)").group(1))

    def kill_midway(self, service: str, after: str, delay_s: float = 0.0) -> int:
        """SIGKILL ``service`` ``delay_s`` after a line matching ``after`` appears (the
        time in ``killed_ns``); the restarted pid."""
        first = self.pid_of(service)
        self.wait_line(after)
        time.sleep(delay_s)
        self.killed_ns = time.time_ns()
        os.kill(first, signal.SIGKILL)
        self.wait_line(rf"{service} was killed by SIGKILL; restart 1 of")
        return int(self.wait_line(rf"started {service} \(pid (?!{first}\))(\d+)\)").group(1))

    def stop_midway(self, service: str, after: str) -> int:
        """SIGSTOP ``service`` once a line matching ``after`` appears (it hangs, its pid
        alive); the pid the supervisor restarts it with once it notices."""
        first = self.pid_of(service)
        self.wait_line(after)
        os.kill(first, signal.SIGSTOP)
        self.wait_line(rf"{service} \(pid {first}\) has been stopped \(SIGSTOP\) for "
                       r"1\.\d s: frozen, not busy; killing it")
        self.wait_line(rf"{service} was killed by SIGKILL; restart 1 of")
        return int(self.wait_line(rf"started {service} \(pid (?!{first}\))(\d+)\)").group(1))

    def succeeded(self, report: Path) -> dict[str, Any]:
        """Wait for the run's end: exit code 0, a successful mission; its report."""
        try:
            code = self.finish()
        finally:
            self.close()
        assert code == 0, "".join(self.seen)[-4000:]
        data: dict[str, Any] = json.loads(report.read_text(encoding="utf-8"))
        assert data["success"] and data["final_state_ok"]
        return data


def _popen(tmp_path: Path, args: list[str], task: str = "hanoi"
           ) -> tuple[subprocess.Popen[str], queue.Queue[str | None]]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        [sys.executable, "-m", "eaog.deploy.cli", "run", task, *args],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    assert process.stderr is not None
    return process, line_queue(process.stderr)


def _start(tmp_path: Path, disks: int, *extra: str) -> tuple[Mission, Path, Path]:
    profile, _ = _profile(tmp_path)
    record, report = tmp_path / "run.mcap", tmp_path / "report.json"
    mission = Mission(*_popen(tmp_path, ["--disks", str(disks), "--profile", str(profile),
                                         "--record", str(record), "--json", str(report),
                                         *extra]))
    return mission, record, report




def _nothing_lost(report: dict[str, Any]) -> None:
    """Every message sent was recorded, up to the one a SIGKILL can catch in flight. zenoh's
    ``put`` returns once the sample is queued, and its own thread writes it to the socket
    microseconds later: a process killed between the put and its count leaves that message
    recorded but not counted; one killed between the count and the write leaves it counted
    but never sent (the restarted service sends again what it needs). SIGKILL cannot wait,
    so one message either way is the bound, never more."""
    messages = report["messages"]
    assert abs(messages["recorded"] - messages["sent"]) <= 1, messages


def _killed_midway(tmp_path: Path, service: str, after: str, *then: str
                   ) -> tuple[dict[str, Any], Path, int, list[re.Match[str]]]:
    """A 2-disk mission whose ``service`` is SIGKILLed once a line matching ``after``
    appears: its report (the mission succeeded), its recording, the restarted pid, and the
    lines matching ``then`` seen after the kill."""
    mission, record, report_path = _start(tmp_path, 2)
    try:
        again = mission.kill_midway(service, after)
        seen = [mission.wait_line(pattern) for pattern in then]
    except BaseException:
        mission.close()
        raise
    return mission.succeeded(report_path), record, again, seen


def test_mission_on_the_stack_is_recorded_whole_and_redecided(tmp_path: Path) -> None:
    mission, record, report_path = _start(tmp_path, 3)
    report = mission.succeeded(report_path)
    log = "".join(mission.seen)
    assert report["mode"] == "stack"
    assert report["depth"] == report["optimal_depth"] == 7
    # One OS process per service, none of them this one or the run's.
    pids = {s["name"]: s["pid"] for s in report["services"]}
    assert sorted(pids) == sorted(STACK_SERVICES)
    assert len(set(pids.values())) == len(pids)
    assert os.getpid() not in pids.values() and mission.process.pid not in pids.values()
    # Up and down cleanly: every child stopped on the first signal, with exit code 0.
    for name in (*STACK_SERVICES, "router"):
        assert f"[supervisor] {name} stopped (exited with code 0)" in log, name
    assert "SIGKILL" not in log and "SIGTERM" not in log and "restarting" not in log
    # Nothing lost: what the processes say they sent is what the recorder holds.
    messages = report["messages"]
    assert messages["sent"] == messages["recorded"] > 500, messages["differing"]  # which key
    assert messages["differing"] == {}
    assert set(messages["by_service"]) == {*STACK_SERVICES, "eaog-run"}
    # The file is whole and the report can be rebuilt from it alone.
    recording = open_recording(record)
    assert not recording.truncated
    # Every frame's colour image also travels as foxglove.CompressedImage (the frame's own
    # PNG), for Foxglove's Image panel.
    channels = {c.topic: c for c in recording.channels}
    image = channels["eaog/robot/pr2/camera/image"]
    assert image.schema_name == "foxglove.CompressedImage"
    assert image.count == channels["eaog/robot/pr2/camera/rep"].count > 0
    first = next(json.loads(m.payload) for m in recording.messages()
                 if m.key == "eaog/robot/pr2/camera/image")
    reply = next(r for r in (json.loads(m.payload) for m in recording.messages()
                             if m.key == "eaog/robot/pr2/camera/rep")
                 if r["stamp"] == first["timestamp"])
    assert first["format"] == "png" and first["data"] == reply["rgb"]
    with PIL.Image.open(io.BytesIO(base64.b64decode(first["data"]))) as png:
        assert png.mode == "RGB" and png.size == (reply["width"], reply["height"])
    assert recording.total >= messages["recorded"]
    rebuilt = from_recording(m.message for m in recording.decoded())
    assert rebuilt.mission_result is not None and rebuilt.mission_result.report is not None
    assert rebuilt.mission_result.report.depth == report["depth"]
    assert rebuilt.handovers() == report["handovers"] > 0
    agents = {a: [m.mp_attempts, m.mp_failures, m.motions_executed]
              for a, m in rebuilt.agents().items()}
    assert agents == {a: [m["mp_attempts"], m["mp_failures"], m["motions_executed"]]
                      for a, m in report["agents"].items()}
    assert all(m["motions_executed"] > 0 for m in report["agents"].values())
    assert rebuilt.perception().error_median_mm == pytest.approx(
        report["perception_error_median_mm"])
    # The rules the robot followed: the graph and scene as run, with their approval, and
    # every hyper-arc request naming that graph.
    assert rebuilt.rules is not None and rebuilt.rules.approved
    assert rebuilt.rules.graph_text == (GRAPHS / "hanoi.toml").read_text()
    assert rebuilt.rules.scene_text == (GRAPHS / "hanoi.scene.toml").read_text()
    assert rebuilt.rules.graph_sha256 == report["graph_sha256"]
    assert report["approval"] == rebuilt.rules.approval and "approved by" in report["approval"]
    requests = [m.message for m in recording.decoded() if isinstance(m.message, ActionRequest)]
    assert requests and {r.graph_sha256 for r in requests} == {report["graph_sha256"]}
    inspect = _eaog("inspect", str(record))
    assert inspect.returncode == 0, inspect.stderr
    assert "file is complete" in inspect.stdout
    assert f"graph hanoi.toml (sha256 {report['graph_sha256'][:12]}" in inspect.stdout
    assert f"reached the goal: network depth {report['depth']}" in inspect.stdout
    assert rebuilt.account() == (messages["sent"], messages["recorded"])
    assert f"{messages['sent']} sent by the stack's processes, {messages['recorded']} " \
        "recorded (all recorded)" in inspect.stdout
    # Offline review: the Task Planner alone makes every recorded decision again.
    redecided = _eaog("replay", str(record), "--redecide")
    assert redecided.returncode == 0, redecided.stdout + redecided.stderr
    assert "decisions replayed: all match the recording" in redecided.stdout


@pytest.mark.slow
@pytest.mark.parametrize("arm", ["left_arm", "right_arm"])
def test_a_killed_motion_planner_is_restarted_and_the_mission_succeeds(
        tmp_path: Path, arm: str) -> None:
    # The right arm picks first: its planner dies with work in hand, the left arm's before
    # its first plan.
    report, _, again, _ = _killed_midway(tmp_path, f"motion_planner_{arm}",
                                         r"\[graph +0\] pick_right")
    pids = {s["name"]: s["pid"] for s in report["services"]}
    assert pids[f"motion_planner_{arm}"] == again
    # The killed planner's count lives on in the state folder: nothing sent is unaccounted.
    _nothing_lost(report)


@pytest.mark.slow
def test_a_killed_router_is_restarted_and_nothing_is_lost(tmp_path: Path) -> None:
    """Every session loses the router at once: the clients reconnect to the new one on
    their own, calls in flight are asked again, and what was published while it was away
    is fetched by the recorder from the publishers' histories."""
    report, _, _, _ = _killed_midway(tmp_path, "router", r"\[graph +1\] ")
    assert report["depth"] == report["optimal_depth"] == 3
    assert report["messages"]["sent"] == report["messages"]["recorded"]


def _each_command_answered_once(record: Path) -> None:
    """No command ran twice: every execute request id has one answer, the driver's and the
    world's, however often it was asked."""
    for prefix in ("eaog/robot/", "eaog/world/"):
        acks: dict[str, set[bytes]] = {}
        for message in open_recording(record).messages():
            if message.key.startswith(prefix) and message.key.endswith("/execute/rep"):
                request_id = json.loads(message.payload)["request_id"]
                acks.setdefault(request_id, set()).add(message.payload)
        assert acks and all(len(answers) == 1 for answers in acks.values()), prefix


def test_a_killed_world_resumes_and_the_mission_succeeds(tmp_path: Path) -> None:
    """SIGKILL of the simulated world with a ring in a hand: the restarted one resumes the
    saved world (not the scene's start, which made the mission fail), and no command runs
    twice."""
    report, record, again, (resumed,) = _killed_midway(
        tmp_path, "world", r"\[graph +0\] pick_right",
        r"\[world\] eaog world: resumed the world of \S+world\.json"
        r" \((\d+) commands executed before\)")
    assert int(resumed.group(1)) >= 2  # at least the approach and the grasp
    assert {s["name"]: s["pid"] for s in report["services"]}["world"] == again
    _each_command_answered_once(record)
    _nothing_lost(report)


def test_a_killed_robot_driver_is_restarted_and_the_mission_succeeds(tmp_path: Path) -> None:
    """SIGKILL of the robot's driver mid-mission: only its robot waits; the restarted
    driver, holding nothing, is asked the commands again and gets the world's first answers:
    nothing runs twice and the mission succeeds."""
    report, record, again, _ = _killed_midway(tmp_path, "robot_pr2",
                                              r"\[graph +0\] pick_right")
    assert {s["name"]: s["pid"] for s in report["services"]}["robot_pr2"] == again
    _each_command_answered_once(record)
    _nothing_lost(report)


@pytest.mark.slow
def test_a_killed_tmp_interface_is_asked_again_at_once_and_the_mission_succeeds(
        tmp_path: Path) -> None:
    """The task planner's action call is re-sent to the restarted TMP Interface as soon as
    its token is back, not after the attempt's 300 s (the issue measured 320 s)."""
    report, _, again, _ = _killed_midway(tmp_path, "tmp_interface", r"\[graph +0\] pick_right")
    assert {s["name"]: s["pid"] for s in report["services"]}["tmp_interface"] == again
    assert report["mission_s"] < 300  # one attempt of the action call lasts 300 s
    _nothing_lost(report)


def test_a_tmp_interface_killed_mid_hyper_arc_finishes_it_once_restarted(
        tmp_path: Path) -> None:
    """SIGKILL of the TMP Interface between a hyper-arc's first motion and its answer (its
    journal says it began and has no result): the restarted one, asked the same id again,
    resumes the journalled steps instead of planning from a world the robot has left, and
    the mission ends as undisturbed (the optimal 3 moves, no expansion), every motion run
    once."""
    profile, port = _profile(tmp_path)
    record, report_path = tmp_path / "run.mcap", tmp_path / "report.json"
    mission = Mission(*_popen(tmp_path, ["--disks", "2", "--profile", str(profile),
                                         "--record", str(record), "--json", str(report_path)]))
    try:
        first = mission.pid_of("tmp_interface")
        mission.wait_line(r"\[graph +0\] pick_right +ok")
        journal = default_folder(f"tcp/127.0.0.1:{port}", "state") / JOURNAL
        end = time.monotonic() + MISSION_S
        while time.monotonic() < end and '"result":null' not in _text_of(journal):
            time.sleep(0.005)
        os.kill(first, signal.SIGKILL)
        mission.wait_line(r"tmp_interface was killed by SIGKILL; restart 1 of")
        mission.wait_line(r"resuming \S+ after a restart: \d+ steps, as planned")
    except BaseException:
        mission.close()
        raise
    report = mission.succeeded(report_path)
    assert report["depth"] == report["optimal_depth"] == 3 and not report["expansions"]
    executions: dict[str, set[bytes]] = {}
    for message in open_recording(record).messages():
        if message.key.endswith("/execute/rep"):
            executions.setdefault(json.loads(message.payload)["request_id"], set()).add(
                message.payload)
    assert executions and all(len(acks) == 1 for acks in executions.values())
    _nothing_lost(report)


def _text_of(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except OSError:
        return ""


@pytest.mark.slow
def test_a_killed_knowledge_base_resumes_its_revision_and_the_mission_succeeds(
        tmp_path: Path) -> None:
    """The restarted KB goes on at its revision with its facts, not the scene's start."""
    report, _, again, (resumed,) = _killed_midway(
        tmp_path, "knowledge_base", r"\[graph +1\] ",
        r"\[knowledge_base\] eaog knowledge_base: resumed revision (\d+)")
    assert int(resumed.group(1)) > 0
    assert {s["name"]: s["pid"] for s in report["services"]}["knowledge_base"] == again
    assert report["depth"] == report["optimal_depth"] == 3
    _nothing_lost(report)


@pytest.mark.slow
def test_a_killed_perception_is_restarted_and_the_mission_succeeds(tmp_path: Path) -> None:
    report, _, again, _ = _killed_midway(tmp_path, "perception", r"\[graph +1\] ")
    assert {s["name"]: s["pid"] for s in report["services"]}["perception"] == again
    _nothing_lost(report)


def test_a_killed_task_planner_resumes_the_mission_from_its_journal(tmp_path: Path) -> None:
    """SIGKILL of the task planner mid-mission: the restarted one resumes the journaled
    mission on its own (before the run client asks again), the client's re-sent request
    gets that mission's result, no hyper-arc runs twice, and the counts span the restart."""
    report, record, again, (resumed,) = _killed_midway(
        tmp_path, "task_planner", r"\[graph +1\] ",
        r"\[task_planner\] eaog task_planner: resuming mission \S+ \((\d+) hyper-arc")
    assert int(resumed.group(1)) >= 2
    assert {s["name"]: s["pid"] for s in report["services"]}["task_planner"] == again
    assert report["depth"] == report["optimal_depth"] == 3
    requests: dict[str, set[bytes]] = {}
    for message in open_recording(record).messages():
        if message.key == "eaog/tmpi/action/rep":
            requests.setdefault(json.loads(message.payload)["request_id"], set()).add(
                message.payload)
    assert requests and all(len(answers) == 1 for answers in requests.values())
    _nothing_lost(report)


@pytest.mark.slow
def test_a_hung_motion_planner_is_noticed_killed_and_restarted(tmp_path: Path) -> None:
    """SIGSTOP: the process lives but answers nothing. The supervisor sees the kernel hold it
    stopped, kills it after a second (not after the router's 20 s lease) and restarts it;
    the TMP Interface asks the new one at once."""
    mission, _, report_path = _start(tmp_path, 2)
    try:
        again = mission.stop_midway("motion_planner_pr2_right_arm", r"\[graph +0\] pick_right")
    except BaseException:
        mission.close()
        raise
    report = mission.succeeded(report_path)
    assert {s["name"]: s["pid"] for s in report["services"]}[
        "motion_planner_pr2_right_arm"] == again
    _nothing_lost(report)


def test_a_killed_recorder_loses_nothing(tmp_path: Path, router: RouterProcess) -> None:
    """SIGKILL of the recorder mid-mission: the restarted one continues the recording in
    run.1.mcap and fetches from the publishers' histories what the killed one never wrote
    (its open chunk, and the samples of its downtime); the two files read as one recording
    with every message once."""
    report, record, _, (continuing,) = _killed_midway(
        tmp_path, "recorder", r"\[graph +1\] ",
        r"\[recorder\] eaog recorder: continuing the recording of (\S+) in (\S+)")
    assert continuing.group(1).endswith("run.mcap") and report["recording"].endswith(
        "run.1.mcap") and continuing.group(2) == report["recording"]
    messages = report["messages"]
    assert messages["sent"] == messages["recorded"]
    whole = open_recording(record)
    assert [part.path.name for part in whole.parts] == ["run.mcap", "run.1.mcap"]
    assert whole.parts[0].truncated and not whole.truncated
    assert whole.total >= messages["recorded"]
    seen = [identity(m.key, m.publish_time_ns, m.payload) for m in whole.messages()]
    assert len(set(seen)) == len(seen) == whole.total
    inspect = _eaog("inspect", str(record))
    assert inspect.returncode == 0, inspect.stderr
    assert "2 files: continued in run.1.mcap by a restarted recorder" in inspect.stdout
    assert "recording is complete" in inspect.stdout
    # Replay and the offline review take the two files as one.
    replayed = _eaog("replay", str(record), "--connect", router.endpoint, "--rate", "100")
    assert replayed.returncode == 0, replayed.stderr
    assert f"published {whole.total} messages" in replayed.stdout
    redecided = _eaog("replay", str(record), "--redecide")
    assert redecided.returncode == 0, redecided.stdout + redecided.stderr
    assert "match the recording" in redecided.stdout
    joined = tmp_path / "joined.mcap"
    recovered = _eaog("recover", str(record), str(joined))
    assert recovered.returncode == 0, recovered.stderr
    assert not open_recording(joined).truncated and open_recording(joined).total == whole.total


@pytest.mark.slow
def test_a_mission_succeeds_with_the_robot_behind_a_slow_link(tmp_path: Path) -> None:
    """The robot (as on a spacecraft) reaches the router through a link that delays each
    direction by 0.2 s (`eaog run --delay robot=0.2`: the supervisor runs the proxy):
    every execution, camera frame and joint query pays 0.4 s more per round trip, sessions
    hold, and nothing is executed twice or lost."""
    profile, _ = _profile(tmp_path)
    record, report_path = tmp_path / "slow.mcap", tmp_path / "slow.json"
    mission = Mission(*_popen(tmp_path, ["--disks", "2", "--profile", str(profile),
                                         "--record", str(record), "--json", str(report_path),
                                         "--delay", "robot=0.2"]))
    proxy = mission.wait_line(r"\[supervisor\] robot reaches the router through a delay "
                              r"proxy: 0\.2 s each way \(127\.0\.0\.1:(\d+)\)")
    assert f"--connect tcp/127.0.0.1:{proxy.group(1)}" in mission.wait_line(
        r"\[supervisor\] started robot \(pid \d+\): .*").group(0)
    report = mission.succeeded(report_path)
    assert report["messages"]["sent"] == report["messages"]["recorded"]
    acks: dict[str, set[bytes]] = {}
    for m in open_recording(record).messages():
        if m.key.endswith("/execute/rep"):
            acks.setdefault(json.loads(m.payload)["request_id"], set()).add(m.payload)
    assert acks and all(len(payloads) == 1 for payloads in acks.values())
    assert not any(b"duplicate" in p for payloads in acks.values() for p in payloads)


def test_run_connects_to_a_running_stack_and_refuses_one_it_cannot_use(
        tmp_path: Path) -> None:
    import io

    from eaog.deploy.profile import load_profile
    from eaog.deploy.supervisor import Supervisor

    profile, port = _profile(tmp_path)
    endpoint = f"tcp/127.0.0.1:{port}"
    variables = {"disks": "1", "record": str(tmp_path / "up.mcap")}

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return _eaog("run", "hanoi", *args, cwd=tmp_path)

    with Supervisor(load_profile(profile), output=io.StringIO(), variables=variables):
        wrong_seed = run("--disks", "1", "--connect", endpoint, "--seed", "5")
        assert wrong_seed.returncode == 1
        assert "runs with seed 0, not 5" in wrong_seed.stderr
        wrong_disks = run("--disks", "2", "--connect", endpoint)
        assert wrong_disks.returncode == 1 and "it lacks disk2" in wrong_disks.stderr
        assert "--set params=disks=2" in wrong_disks.stderr
        taken = run("--disks", "1", "--profile", str(profile))
        assert taken.returncode == 1
        assert f"a router already answers at {endpoint}" in taken.stderr
        done = run("--disks", "1", "--connect", endpoint, "--json", "-")
        assert done.returncode == 0, done.stderr[-3000:]
        report = json.loads(done.stdout)
        assert report["mode"] == "stack" and report["success"] and report["seed"] == 0
        assert report["recording"] == str(tmp_path / "up.mcap")
        again = run("--disks", "1", "--connect", endpoint)
        assert again.returncode == 1 and "a mission already ran on it" in again.stderr


def test_a_stack_takes_missions_one_after_another_reset_between(tmp_path: Path) -> None:
    """`eaog up` keeps its stack: a mission, a second refused (the world is not at the
    start), `eaog reset`, a mission again; each accounts for every message recorded,
    those of the earlier runs included."""
    profile, port = _profile(tmp_path)
    endpoint = f"tcp/127.0.0.1:{port}"
    up = subprocess.Popen(
        [sys.executable, "-m", "eaog.deploy.cli", "up", "--profile", str(profile), "--set",
         "disks=1", "--set", f"record={tmp_path / 'up.mcap'}"], cwd=tmp_path,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert up.stdout is not None
    stack = Mission(up, line_queue(up.stdout))
    try:
        stack.wait_line(r"\[supervisor\] stack up")

        def mission() -> dict[str, Any]:
            done = _eaog("run", "hanoi", "--disks", "1", "--connect", endpoint, "--json", "-",
                         cwd=tmp_path)
            assert done.returncode == 0, done.stderr[-3000:]
            report: dict[str, Any] = json.loads(done.stdout)
            assert report["success"] and report["final_state_ok"]
            assert report["messages"]["sent"] == report["messages"]["recorded"]
            return report

        first = mission()
        refused = _eaog("run", "hanoi", "--disks", "1", "--connect", endpoint, cwd=tmp_path)
        assert refused.returncode == 1 and "`eaog reset` puts it back" in refused.stderr
        reset = _eaog("reset", "--connect", endpoint)
        assert reset.returncode == 0, reset.stderr
        assert "is back at its task's start" in reset.stdout
        stack.wait_line(r"\[supervisor\] reset: done, every service is back")
        second = mission()
        assert second["messages"]["by_service"]["other operator tools"] > 0
        assert second["messages"]["recorded"] > first["messages"]["recorded"]
        # The recorder ran on: one recording of both missions.
        assert second["recording"] == first["recording"] == str(tmp_path / "up.mcap")
    finally:
        up.send_signal(signal.SIGINT)
        stop_process(up, 60.0)
    nobody = _eaog("reset", "--connect", endpoint)
    assert nobody.returncode == 1 and "no stack of `eaog up`" in nobody.stderr


@pytest.mark.slow
def test_two_runs_at_once_on_one_machine_each_bring_up_their_own_stack(
        tmp_path: Path) -> None:
    """Without --profile or --port, each run's router takes a free loopback port (7447 may
    well be someone else's), and says which."""
    runs = []
    for name in ("one", "two"):
        folder = tmp_path / name
        folder.mkdir()
        runs.append(subprocess.Popen(
            [sys.executable, "-m", "eaog.deploy.cli", "run", "hanoi", "--disks", "1",
             "--json", "report.json"], cwd=folder, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True))
    outputs = [run.communicate(timeout=MISSION_S) for run in runs]
    ports = set()
    for (_, err), run, name in zip(outputs, runs, ("one", "two"), strict=True):
        assert run.returncode == 0, err[-3000:]
        report = json.loads((tmp_path / name / "report.json").read_text())
        assert report["success"] and report["final_state_ok"]
        assert report["messages"]["sent"] == report["messages"]["recorded"]
        said = re.search(r"the stack's router listens on tcp/127\.0\.0\.1:(\d+)", err)
        assert said is not None, err[:2000]
        ports.add(said.group(1))
    assert len(ports) == 2


def test_a_run_ended_by_sigterm_takes_its_stack_down(tmp_path: Path) -> None:
    """SIGTERM (what a CI runner or a process manager sends) ends `eaog run` as Ctrl-C
    does: the stack it brought up is stopped, and none of its processes is left behind."""
    mission, _, _ = _start(tmp_path, 2)
    try:
        pids = [int(mission.wait_line(rf"\[supervisor\] started {name} \(pid (\d+)\)")
                    .group(1)) for name in ("router", "robot_pr2", "task_planner")]
        mission.wait_line(r"\[graph +0\] ")
        mission.process.send_signal(signal.SIGTERM)
        assert mission.finish() == 128 + signal.SIGTERM
    finally:
        mission.close()
    end = time.monotonic() + 30.0
    while time.monotonic() < end and not all(gone(pid) for pid in pids):
        time.sleep(0.1)
    assert all(gone(pid) for pid in pids), pids
