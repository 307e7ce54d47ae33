"""The robot service: one simulated robot of the scene (:class:`RobotSim`, the robot in its
task's world) served over a Node, as ``robot_{robot}`` on its robot's keys.

- Serves: ``keys.EXECUTE`` for each agent (``eaog/robot/{robot}/{agent}/execute``,
  ``ExecuteRequest`` -> ``ExecuteAck``; at most once per request id, a retry gets the first ack),
  ``keys.ROBOT_STATE`` (measured joints), ``keys.CAMERA`` (one head-camera frame) and, for
  evaluation only, ``keys.TRUTH`` (where the objects really were when a frame was taken; no
  deciding service asks it).
- Publishes: ``keys.JOINT_STATES`` after every executed trajectory (event-driven, not
  periodic, so a quiet stack is quiet and its messages can be counted), and
  ``keys.CAMERA_IMAGE`` with every frame taken (its colour PNG as
  ``foxglove.CompressedImage``, the very bytes of the frame's ``rgb``, for viewing the
  recording).
- Disturbances: with ``--disturb FILE`` (a ``DisturbancePlan``, ``services/disturb.py``)
  the simulator moves, misplaces and lets slip what the plan says, checked against the
  scene before anything is served; the ground-truth answers list what was applied.
- Liveliness: ``eaog/alive/robot_{robot}``.
- State: with ``--state FILE`` (default ``$EAOG_STATE_DIR/robot_{robot}.json``, a folder the
  supervisor gives each stack) the world is saved atomically after every command and, when
  the file exists at start, resumed: a restarted robot is where the killed one was, holding
  what it held, and answers a retried command with its first ack instead of running it
  again. A command cut short by the kill was not saved, so the world is as before it and
  its retry runs it once.

The simulator is one pybullet client, not thread-safe, and each served key has its own worker
thread: one lock serialises every handler, so the two arms never move at the same time.

    eaog service robot --task hanoi --params disks=3 --robot pr2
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
    CompressedImage,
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
from eaog.services.robot.sim import RobotSim, load_state, save_state
from eaog.services.transport import Node, TransportConfig

SERVICE: Final = "robot"
#: The slowest a simulated motion may be made (``--motion-time-scale``): ten times the robot.
MAX_MOTION_TIME_SCALE: Final = 10.0


class RobotNodeConfig(PR2Task, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The task whose world the simulator is (its scene's objects at their start), and the
    scene's robot this process is."""

    #: The scene's ``[[robot]] id`` (None: the task's robot).
    robot: str | None = None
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
        self.load().robot_named(self.robot)
        plan = self.disturbance_plan()
        if plan is not None:  # an object the scene has not: refused before anything runs
            plan.check(self.load().scene.objects, self.load().scene.fixtures)

    def disturbance_plan(self) -> DisturbancePlan | None:
        return load_plan(self.disturb)

    @property
    def robot_id(self) -> str:
        return self.load().robot_named(self.robot).id

    @property
    def service(self) -> str:
        """Its identity and liveliness name: ``robot_{robot}``."""
        return keys.EXECUTE.owner_of(robot=self.robot_id)


class RobotService:
    """The simulator behind one lock, with the handlers of every robot key."""

    def __init__(self, sim: RobotSim, publish_joints: Callable[[JointStates], None],
                 publish_image: Callable[[CompressedImage], None], frames_remembered: int = 512,
                 state_file: str | None = None, motion_time_scale: float = 0.0) -> None:
        self._sim = sim
        self._motion_time_scale = motion_time_scale
        self._state_file = state_file
        self._publish_joints = publish_joints
        self._publish_image = publish_image
        self._lock = threading.Lock()
        self._truth: OrderedDict[int, GroundTruth] = OrderedDict()
        self._frames_remembered = frames_remembered

    def execute(self, request: ExecuteRequest) -> ExecuteAck:
        with self._lock:
            ack = self._sim.execute(request)
            # The motion under way: the robot is busy for its time (a kill meanwhile leaves
            # the world unsaved, as before it: the retry runs it once).
            time.sleep(ack.motion_s * self._motion_time_scale)
            if self._state_file is not None:  # before anyone hears of the command's end
                save_state(self._state_file, self._sim.state())
            joints = self._sim.joint_states()
            self._publish_joints(joints)
            return msgspec.structs.replace(ack, joints=joints)

    def execute_on(self, agent: str) -> Callable[[ExecuteRequest], ExecuteAck]:
        """The handler of ``agent``'s execute key: a request for another agent that arrives
        there is refused, never run (the key, not the body, says which agent may move)."""
        def execute(request: ExecuteRequest) -> ExecuteAck:
            if request.agent != agent:
                return ExecuteAck(request.request_id, Outcome.REJECTED,
                                  FailureReason.INVALID_REQUEST,
                                  f"a request for {request.agent!r} on {agent}'s key")
            return self.execute(request)
        return execute

    def state(self, request: RobotStateQuery) -> JointStates:
        with self._lock:
            return self._sim.joint_states()

    def camera(self, request: CameraRequest) -> CameraImage:
        with self._lock:
            stamp = Stamp.from_ns(time.time_ns())
            frame = self._sim.camera_frame()
            image = frame_to_image(frame, request.request_id, stamp)
            self._publish_image(CompressedImage(timestamp=stamp, frame_id=frame.camera,
                                                data=image.rgb, format="png"))
            self._truth[stamp.to_ns()] = self._ground_truth("", stamp, stamp)
            while len(self._truth) > self._frames_remembered:
                self._truth.popitem(last=False)
            self._sim.looked()  # after the frame's truth: a move due now is the next frame's
            if self._state_file is not None and not self._sim.disturber.plan.empty:
                save_state(self._state_file, self._sim.state())  # the looks counted
            return image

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


def run(config: RobotNodeConfig, transport: TransportConfig, stop: threading.Event,
        ready: Callable[[RobotService], None] | None = None) -> None:
    """Serve the robot until ``stop``; node and physics client closed on every way out."""
    task = config.load()
    scene = task.scene
    robot = task.robot_named(config.robot)
    plan = config.disturbance_plan()
    ours = {"robot": robot.id}
    with RobotSim(rod_layout(scene.objects), scene.objects, model=robot.model,
                  pose=robot.pose, gui=config.gui, disturb=plan, room=scene.room,
                  fixtures=scene.fixtures) as sim, Node(transport, name=config.service) as node:
        if plan is not None and not plan.empty:
            print("eaog robot: disturbances planned: " + "; ".join(plan.describe()), flush=True)
        saved = None if config.state_file is None else load_state(config.state_file)
        if saved is not None:
            sim.restore(saved)
            print(f"eaog robot: resumed the world of {config.state_file} "
                  f"({sim.executed()} commands executed before)", flush=True)
        service = RobotService(
            sim, lambda joints: node.publish(keys.JOINT_STATES, joints, **ours),
            lambda image: node.publish(keys.CAMERA_IMAGE, image, **ours),
            config.frames_remembered, config.state_file, config.motion_time_scale)
        for agent in robot.model.agents:
            node.serve(keys.EXECUTE, service.execute_on(agent), agent=agent, **ours)
        node.serve(keys.ROBOT_STATE, service.state, **ours)
        node.serve(keys.CAMERA, service.camera, **ours)
        node.serve(keys.TRUTH, service.truth, **ours)
        node.declare_alive(config.service, parameters=dict(config.load().params))
        if ready is not None:
            ready(service)
        stop.wait()


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_task_arguments(parser)
    parser.add_argument("--robot", metavar="ID",
                        help="the scene's robot ([[robot]] id) this process is (default: the "
                        "task's robot)")
    parser.add_argument("--gui", action="store_true", help="show the simulation (a display)")
    parser.add_argument("--state", metavar="FILE",
                        help=f"save the world here after every command and resume it at start "
                        f"(default ${STATE_DIR_ENV}/robot_ID.json when that is set, as the "
                        "supervisor does)")
    parser.add_argument("--motion-time-scale", type=float, default=0.0, metavar="S",
                        help="each motion takes S times its time at the robot's speed limits "
                        "(0, the default: at once; 1: as the robot would)")
    parser.add_argument("--disturb", metavar="FILE", default=NONE,
                        help="a disturbance plan (TOML or JSON: objects moved, misplaced at "
                        "the start, grasps that slip; see services/disturb.py), or "
                        f"'{NONE}'")


def _configure(args: argparse.Namespace) -> RobotNodeConfig:
    config = RobotNodeConfig(**task_choice(args), robot=args.robot, gui=args.gui,
                             disturb=None if args.disturb == NONE else args.disturb,
                             motion_time_scale=args.motion_time_scale)
    return msgspec.structs.replace(config,
                                   state_file=state_file(args.state, f"{config.service}.json"))


PROGRAM = Program(
    SERVICE, "The simulated robot and its task's scene (the ground truth).", _arguments,
    _configure, run,
    lambda config, service: f"{config.task} {dict(config.load().params)}")
