"""A robot's driver moves and senses its robot in the shared world: each trajectory runs once
in the world however often it is asked (by a retry, or by a restarted driver), the driver
publishes the joints the world left and every frame it took, a request for another agent is
refused where the key says who moves."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from eaog.graphs.robot import shipped_robot
from eaog.protocol import keys
from eaog.protocol.messages import (
    CameraRequest,
    CompressedImage,
    ExecuteRequest,
    FailureReason,
    JointStates,
    Outcome,
    Trajectory,
    TruthRequest,
)
from eaog.services.program import program
from eaog.services.transport import INPROC, Node, TransportConfig
from eaog.services.world.node import WorldService
from tests.pr2 import HOME

pytestmark = pytest.mark.integration

TASK = ["--task", "hanoi", "--params", "disks=3"]
PR2_MODEL = shipped_robot("pr2")


@dataclass
class Running:
    """A service program's body in a thread, and how to stop it."""

    stop: threading.Event
    thread: threading.Thread
    served: object

    def end(self) -> None:
        self.stop.set()
        self.thread.join(timeout=15.0)
        assert not self.thread.is_alive()


def start(name: str, args: list[str], transport: TransportConfig) -> Running:
    """Run ``eaog service NAME ARGS`` in a thread; return once it is ready."""
    config, _ = program(name).prepare(args, transport, announce=False)
    stop, ready, served = threading.Event(), threading.Event(), []

    def on_ready(service: object) -> None:
        served.append(service)
        ready.set()

    thread = threading.Thread(target=program(name).run, args=(config, transport, stop, on_ready),
                              daemon=True)
    thread.start()
    assert ready.wait(60.0), f"{name} did not come up"
    return Running(stop, thread, served[0])


@dataclass
class Stack:
    transport: TransportConfig
    world: Running
    client: Node

    @property
    def service(self) -> WorldService:
        assert isinstance(self.world.served, WorldService)
        return self.world.served


@pytest.fixture
def stack() -> Iterator[Stack]:
    transport = TransportConfig(connect=(f"{INPROC}driver-{uuid.uuid4().hex[:8]}",))
    world = start("world", TASK, transport)
    try:
        with Node(transport, name="tmp_interface") as client:
            yield Stack(transport, world, client)
    finally:
        world.end()


def arm_request(request_id: str, agent: str = "right_arm", lift: float = 0.3) -> ExecuteRequest:
    home = list(HOME[agent])
    end = [home[0] + lift, *home[1:]]
    names = list(PR2_MODEL.arm(agent).joints)
    return ExecuteRequest(request_id, agent, Trajectory(names, [home, end]))


def test_a_trajectory_runs_once_in_the_world_however_often_it_is_asked(stack: Stack) -> None:
    """The driver's answer is the world's; its joint states are published; a retry and a
    restarted driver both get the first ack, and the world ran the request once."""
    driver = start("robot", [*TASK, "--robot", "pr2"], stack.transport)
    heard: list[JointStates] = []
    stack.client.subscribe(keys.JOINT_STATES, heard.append, robot="pr2")
    request = arm_request("d1")
    before = stack.service.executed()
    ack = stack.client.call(keys.EXECUTE, request, robot="pr2", agent="right_arm")
    assert ack.outcome is Outcome.SUCCEEDED and ack.motion_s > 0.0, ack.detail
    assert ack.joints is not None
    again = stack.client.call(keys.EXECUTE, request, robot="pr2", agent="right_arm")
    assert again == ack
    driver.end()
    restarted = start("robot", [*TASK, "--robot", "pr2"], stack.transport)
    try:
        after_restart = stack.client.call(keys.EXECUTE, request, robot="pr2", agent="right_arm")
    finally:
        restarted.end()
    assert after_restart.outcome is Outcome.SUCCEEDED
    assert after_restart.joints == ack.joints
    assert stack.service.executed() == before + 1
    deadline = threading.Event()
    for _ in range(100):  # the topic's sample arrives on its own worker thread
        if heard:
            break
        deadline.wait(0.05)
    assert heard and heard[0].positions == ack.joints.positions


def test_a_request_for_another_agent_is_refused_on_the_keys_agent(stack: Stack) -> None:
    driver = start("robot", [*TASK, "--robot", "pr2"], stack.transport)
    try:
        ack = stack.client.call(keys.EXECUTE, arm_request("d2", "left_arm"), robot="pr2",
                                agent="right_arm")
    finally:
        driver.end()
    assert (ack.outcome, ack.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
    assert "'left_arm' on right_arm's key" in ack.detail


def test_a_frame_is_published_and_its_ground_truth_kept(stack: Stack) -> None:
    driver = start("robot", [*TASK, "--robot", "pr2"], stack.transport)
    images: list[CompressedImage] = []
    stack.client.subscribe(keys.CAMERA_IMAGE, images.append, robot="pr2")
    try:
        image = stack.client.call(keys.CAMERA, CameraRequest("c1"), robot="pr2")
    finally:
        driver.end()
    with Node(stack.transport, name="operator") as operator:
        truth = operator.call(keys.TRUTH, TruthRequest("t1", frame=image.stamp), robot="pr2")
    assert truth.found and {o.object_id for o in truth.objects} >= {"disk1", "rodA"}
    wait = threading.Event()
    for _ in range(100):
        if images:
            break
        wait.wait(0.05)
    assert images and images[0].data == image.rgb and images[0].frame_id == image.camera
