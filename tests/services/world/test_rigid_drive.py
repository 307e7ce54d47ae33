"""A drive moves the whole robot rigidly: contacts of its links with each other cannot change
and do not stop it, though pybullet's contact depth for two meshes touching changes from
step to step (a TIAGo carrying a sample, its arm 0.2 mm into its head tilted down, was
stopped 128 steps into a drive in the Habitat lab: 1.2 mm deep there). Every body of a
robot has its camera aimed, as the simulated robot holds it, so the planners check the arm
against the head where it is."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from eaog.graphs.robot import load_robot
from eaog.protocol.messages import ExecuteRequest, Outcome, Trajectory
from eaog.services.pr2.collision import ArmChecker
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.world.sim import RobotSim

TIAGO = load_robot("tiago")
#: The TIAGo's arm as it held a sample close for a drive (Habitat lab, seed 3): arm_3_link
#: 0.2 mm into head_2_link with the head tilted down as the robot file aims it, 4 cm clear of
#: a level head.
CARRYING = {"arm_1_joint": 1.401, "arm_2_joint": 1.0908, "arm_3_joint": -1.4796,
            "arm_4_joint": 1.9191, "arm_5_joint": -2.0821, "arm_6_joint": 1.2215,
            "arm_7_joint": 1.4879}


@pytest.fixture
def sim() -> Iterator[RobotSim]:
    world = RobotSim(None, [], model=TIAGO, pose=(1.044, -0.248, -0.009))
    try:
        yield world
    finally:
        world.close()


def test_a_drive_is_not_stopped_by_the_robot_touching_itself(sim: RobotSim) -> None:
    # The arm 5 mm into the head: what an arm motion there would be stopped by, and what
    # no drive changes.
    sim.robot.set_joint_positions({**CARRYING, "arm_2_joint": CARRYING["arm_2_joint"] + 0.02})
    assert ("head_2_link", "arm_3_link") in {
        tuple(sorted(pair, reverse=True)) for pair in sim.contacts.deepest("arm", ())}
    assert not any(a in sim.robot.link and b in sim.robot.link
                   for a, b in sim.contacts.deepest(BASE_AGENT, ()))
    # The drive that was stopped (the lab's workbench towards its devices), in one go.
    ack = sim.execute(ExecuteRequest("drive", BASE_AGENT, Trajectory(
        list(TIAGO.base_joints), [[0.287, -0.045, -1.169]])))
    assert ack.outcome is Outcome.SUCCEEDED, ack.detail
    assert sim.base == pytest.approx((0.287, -0.045, -1.169))


def test_the_planners_see_the_head_aimed() -> None:
    aim = dict(TIAGO.cameras[0].aim)
    with ArmChecker(TIAGO, "arm", []) as checker:
        assert checker.robot.get_joint_positions(list(aim)) == pytest.approx(aim)
