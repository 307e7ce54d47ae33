"""Helpers shared by the tests that start real processes and sockets."""

from __future__ import annotations

import contextlib
import queue
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, Any

from eaog.graphs.robot import shipped_robot
from eaog.services.transport import TransportConfig

PR2_MODEL = shipped_robot("pr2")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def stop_process(process: subprocess.Popen[Any], timeout_s: float) -> None:
    """Terminate, then kill; always reaps the process and closes its output pipe."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout_s)
    if process.stdout is not None:
        process.stdout.close()


#: Bound on the router coming up (its ``ready`` line) and on it going down.
ROUTER_START_S = 30.0
ROUTER_STOP_S = 15.0




def line_queue(stream: IO[str]) -> queue.Queue[str | None]:
    """A queue fed with ``stream``'s lines by a daemon thread (None at EOF)."""
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        for line in stream:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    return lines


@dataclass
class RouterProcess:
    process: subprocess.Popen[str]
    port: int
    lines: queue.Queue[str | None]

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def stop(self) -> None:
        stop_process(self.process, ROUTER_STOP_S)


def start_router(*extra: str, scheme: str = "tcp") -> RouterProcess:
    """Spawn ``python -m eaog.services.transport.router`` on a free port (listening on
    ``SCHEME/127.0.0.1:PORT``; ``endpoint`` still says ``tcp/``); returns once it printed
    its ``ready`` line (retries another port if one was taken meanwhile)."""
    for _ in range(3):
        port = free_port()
        process = subprocess.Popen(
            [sys.executable, "-m", "eaog.services.transport.router",
             "--listen", f"{scheme}/127.0.0.1:{port}", *extra],
            stdout=subprocess.PIPE, text=True)
        assert process.stdout is not None
        router = RouterProcess(process, port, line_queue(process.stdout))
        try:
            line = router.lines.get(timeout=ROUTER_START_S)
        except queue.Empty:
            line = None
        if line is not None and line.startswith("eaog router ready"):
            return router
        router.stop()
    raise RuntimeError("the router did not start on three free ports")


def client_config(endpoint: str, **overrides: Any) -> TransportConfig:
    return TransportConfig(mode="client", connect=(endpoint,), **overrides)


@contextlib.contextmanager
def services_in_process(*services: tuple[str, list[str]]) -> Iterator[TransportConfig]:
    """The named service programs (with their arguments), each in a thread over a fresh
    in-process network, as ``eaog run --in-process`` composes them; stopped on the way out.
    Yields the network's transport for the test's own node."""
    from eaog.services.program import program

    transport = TransportConfig(connect=(f"inproc/test-{uuid.uuid4().hex[:8]}",))
    stop = threading.Event()
    threads = []
    for name, args in services:
        _, body = program(name).prepare(args, transport, announce=False)
        threads.append(threading.Thread(target=body, args=(stop,), daemon=True,
                                        name=f"test:{name}"))
        threads[-1].start()
    try:
        yield transport
    finally:
        stop.set()
        for thread in threads:
            thread.join(timeout=15)


# --- a whole task world in one process: the robot, KB, planners and devices as cores ---------


class MirroredPlanner:
    """A motion planner core that refreshes its world from the KB whenever the KB has
    changed (what the motion planner's node does on each ``eaog/kb/snapshot``)."""

    def __init__(self, planner: Any, kb: Any) -> None:
        self.planner, self.kb, self.revision = planner, kb, -1

    def plan(self, request: Any) -> Any:
        if self.kb.revision != self.revision:
            self.planner.update_world(self.kb.snapshot())
            self.revision = self.kb.revision
        return self.planner.plan(request)


class RobotLink:
    """The robot core as the TMP Interface sees it: execute, and its measured joints."""

    def __init__(self, sim: Any) -> None:
        self.sim = sim
        self.execute = sim.execute

    def measured_state(self) -> Any:
        from eaog.protocol.messages import RobotState

        states = self.sim.joint_states()
        return RobotState(joint_names=list(states.names), joint_positions=list(states.positions))

    def measured_states(self) -> dict[str, Any]:
        """The KB's form: the robot's measured state by its id in the world."""
        return {next(iter(self.sim.robots)): self.measured_state()}


class DeviceLink:
    """Device cores answering the TMP Interface's commands with the KB as it is now; their
    effects enter the KB directly."""

    def __init__(self, kb: Any, devices: dict[str, tuple[str, str]], cycle_s: float) -> None:
        from eaog.protocol.messages import KbUpdate
        from eaog.services.device.device import Device, DeviceConfig

        self.kb = kb

        def commit(facts: list[Any], request_id: str) -> int:
            return int(kb.update(KbUpdate(request_id=f"{request_id}/done", source="device",
                                          add_facts=facts)).revision)

        self.devices = {name: Device(DeviceConfig(name=name, action=action, effect=effect,
                                                  cycle_s=cycle_s), commit)
                        for name, (action, effect) in devices.items()}

    def command(self, request: Any) -> Any:
        return self.devices[request.device].handle(request, self.kb.snapshot())

    def close(self) -> None:
        for device in self.devices.values():
            device.close()


class Eyes:
    """Perception's real service looking through the simulator's camera into the KB's gate,
    its calls answered in process (what ``keys.CAMERA`` and ``keys.KB_DETECT`` serve)."""

    def __init__(self, sim: Any, kb: Any) -> None:
        from eaog.services.knowledge_base.node import KnowledgeBaseService
        from eaog.services.perception.detector import Perception
        from eaog.services.perception.node import PerceptionService

        self.sim, self.looks = sim, 0
        self.gate = KnowledgeBaseService(kb, lambda _: None)
        snapshot = kb.snapshot()
        catalogue = Perception(snapshot.objects, frozenset(snapshot.fixed))
        self.service = PerceptionService(self, catalogue, 0)  # type: ignore[arg-type]

    def call(self, key: Any, request: Any, **fields: str) -> Any:
        from eaog.protocol import keys
        from eaog.protocol.messages import Stamp
        from eaog.services.pr2.camera import frame_to_image

        if key == keys.CAMERA:
            return frame_to_image(self.sim.camera_frame(), request.request_id,
                                  Stamp.from_ns(time.time_ns()))
        assert key == keys.KB_DETECT, key
        return self.gate.detect(request)

    def __call__(self) -> Any:
        from eaog.protocol.messages import PerceiveRequest

        self.looks += 1
        return self.service.perceive(PerceiveRequest(f"look{self.looks}", "pr2"))


@dataclass
class TaskWorld:
    sim: Any
    kb: Any
    tmpi: Any
    planners: dict[str, Any]
    devices: DeviceLink
    scene: Any


def act(kind: str, agent: str, **params: str) -> Any:
    """An ``Action`` of ``kind`` ("pick", "navigate", ...) for ``agent``."""
    from eaog.protocol.messages import Action

    return Action(kind, agent, params)


@contextlib.contextmanager
def robot_stops(world: TaskWorld, when: Any, hit: list[str]) -> Iterator[list[str]]:
    """The robot stops, as on contact with ``hit``, the first motion for which ``when``
    (an ``ExecuteRequest`` -> bool) holds; the ids it stopped are yielded. Everything else
    it executes."""
    from eaog.protocol.messages import ExecuteAck, FailureReason, Outcome

    execute = world.tmpi.robot.execute
    stopped: list[str] = []

    def stopping(request: Any) -> Any:
        if not stopped and when(request):
            stopped.append(request.request_id)
            return ExecuteAck(request.request_id, Outcome.FAILED,
                              FailureReason.EXECUTION_COLLISION, "stopped (injected)", hit=hit)
        return execute(request)

    world.tmpi.robot.execute = stopping
    try:
        yield stopped
    finally:
        world.tmpi.robot.execute = execute


HABITAT_DEVICES = {"steriliser": ("sterilise", "sterilised"), "heater": ("incubate", "incubated")}


@contextlib.contextmanager
def task_world(task: str, params: dict[str, int], *, seed: int = 1,
               devices: dict[str, tuple[str, str]] | None = None,
               cycle_s: float = 0.05, eyes: bool = False) -> Iterator[TaskWorld]:
    """A task's scene on the real PR2 with real planners (both arms and the base), the KB and
    device cores, wired in one process: skills tested without the transport. ``eyes``:
    perception looks after every hyper-arc (``Eyes``), as on the stack."""
    from eaog.graphs.scene import scene_of
    from eaog.services.knowledge_base.kb import KnowledgeBase
    from eaog.services.motion_planner.base import BasePlanner, BasePlannerConfig
    from eaog.services.motion_planner.service import MotionPlanner, MotionPlannerConfig
    from eaog.services.tmp_interface.interface import TmpConfig, TmpInterface
    from eaog.services.world.sim import RobotSim
    from tests.pr2 import ARM_AGENTS

    scene = scene_of(task, params)
    sim = RobotSim(None, scene.objects, model=PR2_MODEL)
    robot = RobotLink(sim)
    kb = KnowledgeBase(list(scene.objects), scene.facts, robot.measured_states())
    planners: dict[str, Any] = {a: MotionPlanner(PR2_MODEL, a, MotionPlannerConfig())
                                for a in ARM_AGENTS}
    room = scene.room or (-3.0, 3.0, -3.0, 3.0)
    planners["base"] = BasePlanner(PR2_MODEL, BasePlannerConfig(bounds=room))
    link = DeviceLink(kb, HABITAT_DEVICES if devices is None else devices, cycle_s)
    tmpi = TmpInterface(kb, {a: MirroredPlanner(p, kb) for a, p in planners.items()}, robot,
                        TmpConfig(seed=seed), model=PR2_MODEL, scene=scene, devices=link,
                        after_execution=Eyes(sim, kb) if eyes else None)
    try:
        yield TaskWorld(sim, kb, tmpi, planners, link, scene)
    finally:
        tmpi.close()
        link.close()
        for planner in planners.values():
            planner.close()
        sim.close()
