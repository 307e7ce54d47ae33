"""The height a held object is carried at on a drive follows the arm's reach: the PR2's
1.05 m as before, a TIAGo's (reach_z up to 1.0 m) 0.9 m, where its IK reaches the carry
pose at every heading of a top-down hand, and none at the PR2's 1.05 m (what stopped a
TIAGo from driving with a sample in the Habitat lab: ``no_ik``, out of reach)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pybullet as p
import pytest

from eaog.graphs.robot import load_robot
from eaog.services.pr2.ik import ArmIK, topdown_quat
from eaog.services.pr2.model import RobotBody, connect
from eaog.services.tmp_interface.skills.navigate import CARRY, carry_height


def test_the_pr2_carries_as_before() -> None:
    pr2 = load_robot("pr2")
    assert [carry_height(pr2.arm(a).reach_z) for a in pr2.arm_agents] == [CARRY[2]] * 2


@pytest.fixture(scope="module")
def tiago_ik() -> Iterator[ArmIK]:
    client = connect()
    try:
        yield ArmIK(RobotBody(client, load_robot("tiago"), self_collision=False), "arm")
    finally:
        p.disconnect(client)


def _reached(ik: ArmIK, z: float, side: float) -> int:
    """How many of eight top-down headings IK reaches at the carry pose at ``z``."""
    home = list(ik.robot.model.arm("arm").home)
    return sum(ik.solve((CARRY[0], CARRY[1] * side, z), topdown_quat(k * math.pi / 4),
                        seeds=[home], restarts=24) is not None for k in range(8))


def test_a_tiago_carries_lower_where_it_reaches_every_heading(tiago_ik: ArmIK) -> None:
    z = carry_height(tiago_ik.robot.model.arm("arm").reach_z)
    # The side its shoulder is on (the base at the origin, facing +x), as ``Reach.side``.
    shoulder = tiago_ik.robot.link_pose(tiago_ik.robot.arm_joints("arm")[0])[0]
    side = 0.0 if abs(shoulder[1]) < 0.01 else math.copysign(1.0, shoulder[1])
    assert z == pytest.approx(0.9)
    assert _reached(tiago_ik, z, side) == 8
    assert _reached(tiago_ik, CARRY[2], side) == 0
