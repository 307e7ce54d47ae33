"""The robot service: one robot's driver (``robot_{robot}``), on that robot's keys only.

It stands where a real robot's controller would: it takes the TMP Interface's trajectories
and perception's camera requests for its robot and has them carried out in the world (the
``world`` service, ``services/world``: the simulated physics all robots share, which also
keeps time: a motion lasts as long as the world's ``--motion-time-scale`` says). It holds no
world state: a killed driver is restarted
and answers a retried command with the world's first ack (the world runs each request id
once), and while it is down or frozen only its own robot's agents wait.

- Serves: ``keys.EXECUTE`` for each agent of its robot (``eaog/robot/{robot}/{agent}/execute``,
  ``ExecuteRequest`` -> ``ExecuteAck``; at most once per request id), ``keys.ROBOT_STATE``
  (measured joints) and ``keys.CAMERA`` (one head-camera frame).
- Calls: ``keys.WORLD_EXECUTE``, ``keys.WORLD_STATE``, ``keys.WORLD_CAMERA`` of its robot.
- Publishes: ``keys.JOINT_STATES`` after every executed trajectory (event-driven, not
  periodic, so a quiet stack is quiet and its messages can be counted), and
  ``keys.CAMERA_IMAGE`` with every frame taken (its colour PNG as
  ``foxglove.CompressedImage``, the very bytes of the frame's ``rgb``, for viewing the
  recording).
- Liveliness: ``eaog/alive/robot_{robot}``.

    eaog service robot --task hanoi --params disks=3 --robot pr2
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable
from typing import Final

from eaog.graphs.task import add_task_arguments, task_choice
from eaog.protocol import keys
from eaog.protocol.messages import (
    CameraImage,
    CameraRequest,
    CompressedImage,
    ExecuteAck,
    ExecuteRequest,
    JointStates,
    RobotStateQuery,
)
from eaog.services.pr2.scene import PR2Task
from eaog.services.program import Program
from eaog.services.transport import Node, TransportConfig

SERVICE: Final = "robot"


class RobotNodeConfig(PR2Task, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The task, and the scene's robot this process drives."""

    #: The scene's ``[[robot]] id`` (None: the task's robot).
    robot: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.load().robot_named(self.robot)

    @property
    def robot_id(self) -> str:
        return self.load().robot_named(self.robot).id

    @property
    def service(self) -> str:
        """Its identity and liveliness name: ``robot_{robot}``."""
        return keys.EXECUTE.owner_of(robot=self.robot_id)


class RobotDriver:
    """One robot's handlers: each asks the world, then says what happened."""

    def __init__(self, node: Node, robot: str) -> None:
        self._node = node
        self._robot = robot

    def execute_on(self, agent: str) -> Callable[[ExecuteRequest], ExecuteAck]:
        """The handler of ``agent``'s execute key. A request for another agent is passed on
        as it is, on this agent's world key, which refuses it: the key says who moves."""
        def execute(request: ExecuteRequest) -> ExecuteAck:
            ack = self._node.call(keys.WORLD_EXECUTE, request, robot=self._robot, agent=agent)
            if ack.joints is not None:
                self._node.publish(keys.JOINT_STATES, ack.joints, robot=self._robot)
            return ack
        return execute

    def state(self, request: RobotStateQuery) -> JointStates:
        return self._node.call(keys.WORLD_STATE, request, robot=self._robot)

    def camera(self, request: CameraRequest) -> CameraImage:
        image = self._node.call(keys.WORLD_CAMERA, request, robot=self._robot)
        self._node.publish(keys.CAMERA_IMAGE, CompressedImage(
            timestamp=image.stamp, frame_id=image.camera, data=image.rgb, format="png"),
            robot=self._robot)
        return image


def run(config: RobotNodeConfig, transport: TransportConfig, stop: threading.Event,
        ready: Callable[[RobotDriver], None] | None = None) -> None:
    """Drive the robot until ``stop``; the node closed on every way out."""
    robot = config.load().robot_named(config.robot)
    with Node(transport, name=config.service) as node:
        driver = RobotDriver(node, robot.id)
        for agent in robot.model.agents:
            node.serve(keys.EXECUTE, driver.execute_on(agent), agent=agent, robot=robot.id)
        node.serve(keys.ROBOT_STATE, driver.state, robot=robot.id)
        node.serve(keys.CAMERA, driver.camera, robot=robot.id)
        node.declare_alive(config.service, parameters=dict(config.load().params))
        if ready is not None:
            ready(driver)
        stop.wait()


def _arguments(parser: argparse.ArgumentParser) -> None:
    add_task_arguments(parser)
    parser.add_argument("--robot", metavar="ID",
                        help="the scene's robot ([[robot]] id) this process drives (default: "
                        "the task's robot)")


def _configure(args: argparse.Namespace) -> RobotNodeConfig:
    return RobotNodeConfig(**task_choice(args), robot=args.robot)


PROGRAM = Program(
    SERVICE, "One robot's driver: its agents' motions and its camera, carried out in the world.",
    _arguments, _configure, run,
    lambda config, service: f"{config.robot_id}: {config.task} {dict(config.load().params)}")

