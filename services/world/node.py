"""The world service: the simulated physics every robot of the scene lives in (one
:class:`RobotSim`, one ground truth), served over a Node as ``world``.

A real deployment has no such process: its robots move in the one real world. Here each
robot's driver (``services/robot``, ``robot_{robot}``) moves and senses its robot through
this service, on keys that carry the robot and that only that robot's driver may ask.
Drivers hold no world state, so a killed or frozen driver stops its own robot only.

- Serves: ``keys.WORLD_EXECUTE`` for each robot's agents (``ExecuteRequest`` ->
  ``ExecuteAck``, at most once per request id: a retry gets the first ack, with the joints
  it left), ``keys.WORLD_STATE`` (a robot's joints), ``keys.WORLD_CAMERA`` (one frame of a
  robot's camera) and, for evaluation only, ``keys.TRUTH`` (where the objects really were
  when a frame was taken; no deciding service asks it).
- Disturbances: with ``--disturb FILE`` (a ``DisturbancePlan``, ``services/disturb.py``)
  the world moves, misplaces and lets slip what the plan says, checked against the scene
  before anything is served; the ground-truth answers list what was applied.
- Liveliness: ``eaog/alive/world``.
- State: with ``--state FILE`` (default ``$EAOG_STATE_DIR/world.json``, a folder the
  supervisor gives each stack) the world is saved atomically after every command and, when
  the file exists at start, resumed: a restarted world is where the killed one was, every
  hand holding what it held, and answers a retried command with its first ack instead of
  running it again. A command cut short by the kill was not saved, so the world is as
  before it and its retry runs it once.

The simulator is one pybullet client, not thread-safe, and each served key has its own worker
thread: one lock serialises every handler. With ``--motion-time-scale S`` a motion takes S
times its time at the robot's speed limits, step by step, and the lock is let go while a
step's time passes: motions of different robots (or of two arms) then go on at the same
time, each step checked against the others where they are at that moment.

    eaog service world --task hanoi --params disks=3
"""

from __future__ import annotations

import argparse
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Final

import msgspec

from eaog.graphs.task import add_task_arguments, task_choice
from eaog.protocol import keys
from eaog.protocol.messages import (
    CameraImage,
    CameraRequest,
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    GroundTruth,
    JointStates,
    Outcome,
    RobotStateQuery,
    Stamp,
    TruthRequest,
)
from eaog.services.disturb import NONE, DisturbancePlan, load_plan
from eaog.services.persist import STATE_DIR_ENV, state_file
from eaog.services.pr2.camera import frame_to_image
from eaog.services.pr2.scene import PR2Task, rod_layout
from eaog.services.program import Program
from eaog.services.transport import Node, TransportConfig
from eaog.services.world.embodied import Pace, at_once
from eaog.services.world.sim import RobotSim, load_state, save_state

SERVICE: Final = "world"
#: The slowest a simulated motion may be made (``--motion-time-scale``): ten times the robot.
MAX_MOTION_TIME_SCALE: Final = 10.0


class WorldNodeConfig(PR2Task, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The task whose world this is (its scene's objects and robots at their start)."""

    #: Frames whose ground truth is kept for ground-truth requests.
    frames_remembered: int = 512
    #: Show the simulation in a window (needs a display).
    gui: bool = False
    #: Where the world is saved after every command and resumed from at start (None: not
    #: saved, a restart starts from the scene).
    state_file: str | None = None
    #: A disturbance plan file (TOML or JSON; None: the world does only what it is told).
    disturb: str | None = None
    #: How long a motion takes, as a multiple of its time at the robot's speed limits
    #: (``ExecuteAck.motion_s``): 0, at once (the simulator's own pace); 1, as the robot
    #: would, so that planning ahead hides behind execution as it would on the robot.
    motion_time_scale: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.frames_remembered < 1:
            raise ValueError("frames_remembered must be at least 1")
        if not 0.0 <= self.motion_time_scale <= MAX_MOTION_TIME_SCALE:
            raise ValueError(f"--motion-time-scale {self.motion_time_scale:g}: between 0 (at "
                             f"once) and {MAX_MOTION_TIME_SCALE:g}")
        plan = self.disturbance_plan()
        if plan is not None:  # an object the scene has not: refused before anything runs
            plan.check(self.load().scene.objects, self.load().scene.fixtures)

    def disturbance_plan(self) -> DisturbancePlan | None:
        return load_plan(self.disturb)


class WorldService:
    """The simulator behind one lock, with the handlers of every world key."""

    def __init__(self, sim: RobotSim, frames_remembered: int = 512,
                 state_file: str | None = None, motion_time_scale: float = 0.0) -> None:
        self._sim = sim
        self._state_file = state_file
        self._motion_time_scale = motion_time_scale
        self._lock = threading.Lock()
        self._truth: OrderedDict[int, GroundTruth] = OrderedDict()
        self._frames_remembered = frames_remembered

    def execute_on(self, robot: str, agent: str) -> Callable[[ExecuteRequest], ExecuteAck]:
        """The handler of ``robot``'s ``agent`` key: run the request once (the simulator's
        ledger answers a retry with its first ack) and say where it left the robot's
        joints. A request for another agent that arrives there is refused, never run (the
        key, not the body, says which agent may move)."""
        def execute(request: ExecuteRequest) -> ExecuteAck:
            if request.agent != agent:
                return ExecuteAck(request.request_id, Outcome.REJECTED,
                                  FailureReason.INVALID_REQUEST,
                                  f"a request for {request.agent!r} on {agent}'s key")
            with self._lock:
                ack = self._sim.execute(request, robot, self._pacer())
                if self._state_file is not None:  # before anyone hears of the command's end
                    save_state(self._state_file, self._sim.state())
                return msgspec.structs.replace(ack, joints=self._sim.joint_states(robot=robot))
        return execute

    def _pacer(self) -> Pace:
        """The clock of one motion: each step waits until its time since the motion began
        (S times the steps' times at the robot's speed limits), the world's lock let go
        meanwhile; at S = 0, at once."""
        scale = self._motion_time_scale
        if scale <= 0.0:
            return at_once
        due = time.monotonic()

        def pace(step_s: float) -> None:
            nonlocal due
            due += step_s * scale
            wait = due - time.monotonic()
            if wait > 0.0:
                self._lock.release()
                try:
                    time.sleep(wait)
                finally:
                    self._lock.acquire()
        return pace

    def state_of(self, robot: str) -> Callable[[RobotStateQuery], JointStates]:
        def state(request: RobotStateQuery) -> JointStates:
            with self._lock:
                return self._sim.joint_states(robot=robot)
        return state

    def executed(self, robot: str | None = None) -> int:
        """How many request ids the world ran for a robot (None: for all), each once."""
        with self._lock:
            return self._sim.executed(robot)

    def camera_of(self, robot: str) -> Callable[[CameraRequest], CameraImage]:
        """The handler of ``robot``'s camera key: one frame, its ground truth kept under its
        stamp (one table for every camera: a stamp names one frame)."""
        def camera(request: CameraRequest) -> CameraImage:
            with self._lock:
                stamp = Stamp.from_ns(time.time_ns())
                frame = self._sim.camera_frame(robot)
                image = frame_to_image(frame, request.request_id, stamp)
                self._truth[stamp.to_ns()] = self._ground_truth("", stamp, stamp)
                while len(self._truth) > self._frames_remembered:
                    self._truth.popitem(last=False)
                self._sim.looked()  # after the frame's truth: a move due now is the next's
                if self._state_file is not None and not self._sim.disturber.plan.empty:
                    save_state(self._state_file, self._sim.state())  # the looks counted
                return image
        return camera

    def truth(self, request: TruthRequest) -> GroundTruth:
        with self._lock:
            now = Stamp.from_ns(time.time_ns())
            if request.frame is None:
                return self._ground_truth(request.request_id, now, None)
            seen = self._truth.get(request.frame.to_ns())
            if seen is None:
                return GroundTruth(request_id=request.request_id, stamp=now,
                                   frame=request.frame, found=False)
            return msgspec.structs.replace(seen, request_id=request.request_id)

    def _ground_truth(self, request_id: str, stamp: Stamp, frame: Stamp | None) -> GroundTruth:
        return GroundTruth(request_id=request_id, stamp=stamp, frame=frame,
                           objects=self._sim.ground_truth(), stacks=self._sim.stacks(),
                           disturbances=list(self._sim.disturber.applied))


def run(config: WorldNodeConfig, transport: TransportConfig, stop: threading.Event,
        ready: Callable[[WorldService], None] | None = None) -> None:
    """Serve the world until ``stop``; node and physics client closed on every way out."""
    task = config.load()
    scene = task.scene
    first, *more = scene.robots
    plan = config.disturbance_plan()
    with RobotSim(rod_layout(scene.objects), scene.objects, model=first.model,
                  pose=first.pose, robot_id=first.id, more_robots=more, gui=config.gui,
                  disturb=plan, room=scene.room, fixtures=scene.fixtures) as sim, \
            Node(transport, name=SERVICE) as node:
        if plan is not None and not plan.empty:
            print("eaog world: disturbances planned: " + "; ".join(plan.describe()), flush=True)
        saved = None if config.state_file is None else load_state(config.state_file)
        if saved is not None:
            sim.restore(saved)
            print(f"eaog world: resumed the world of {config.state_file} "
                  f"({sim.executed()} commands executed before)", flush=True)
        service = WorldService(sim, config.frames_remembered, config.state_file,
                               config.motion_time_scale)
        for robot in scene.robots:
            for agent in robot.model.agents:
                node.serve(keys.WORLD_EXECUTE, service.execute_on(robot.id, agent),
                           robot=robot.id, agent=agent)
            node.serve(keys.WORLD_STATE, service.state_of(robot.id), robot=robot.id)
            node.serve(keys.WORLD_CAMERA, service.camera_of(robot.id), robot=robot.id)
            node.serve(keys.TRUTH, service.truth, robot=robot.id)
        node.declare_alive(SERVICE, parameters=dict(task.params))
        if ready is not None:
            ready(service)
        stop.wait()


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_task_arguments(parser)
    parser.add_argument("--gui", action="store_true", help="show the simulation (a display)")
    parser.add_argument("--state", metavar="FILE",
                        help=f"save the world here after every command and resume it at start "
                        f"(default ${STATE_DIR_ENV}/{SERVICE}.json when that is set, as the "
                        "supervisor does)")
    parser.add_argument("--motion-time-scale", type=float, default=0.0, metavar="S",
                        help="each motion takes S times its time at the robot's speed limits "
                        "(0, the default: at once; 1: as the robot would)")
    parser.add_argument("--disturb", metavar="FILE", default=NONE,
                        help="a disturbance plan (TOML or JSON: objects moved, misplaced at "
                        "the start, grasps that slip; see services/disturb.py), or "
                        f"'{NONE}'")


def _configure(args: argparse.Namespace) -> WorldNodeConfig:
    return WorldNodeConfig(**task_choice(args), gui=args.gui,
                           disturb=None if args.disturb == NONE else args.disturb,
                           motion_time_scale=args.motion_time_scale,
                           state_file=state_file(args.state, f"{SERVICE}.json"))


PROGRAM = Program(
    SERVICE, "The simulated world: its robots and its task's scene (the ground truth).",
    _arguments, _configure, run,
    lambda config, service: f"{config.task} {dict(config.load().params)}")
