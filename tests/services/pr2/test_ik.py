"""Arm IK on the real PR2 model: rim grasps the arms can and cannot reach, verified by
forward kinematics read straight from pybullet."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from eaog.services.pr2 import grasp
from eaog.services.pr2.ik import ArmIK, quat_angle, topdown_quat
from eaog.services.pr2.model import connect
from eaog.services.pr2.scene import HanoiLayout
from eaog.services.tmp_interface.skills import ring_grasp
from tests.pr2 import HOME, Pr2

LAYOUT = HanoiLayout(disks=3)


@pytest.fixture(scope="module")
def robot() -> Iterator[Pr2]:
    client = connect()
    try:
        yield Pr2(client)
    finally:
        p.disconnect(physicsClientId=client)


def top_ring_grasp(rod: str, theta: float) -> tuple[tuple[float, float, float],
                                                     tuple[float, float, float, float]]:
    """The rim grasp on the top ring of a full tower on ``rod``."""
    center = LAYOUT.disk_center_on_rod(rod, LAYOUT.disks - 1)
    return ring_grasp.rim_grasp(center, LAYOUT.outer_radius(1), LAYOUT.hole_radius, theta)


def fk(robot: Pr2, agent: str, q: list[float]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    p.resetJointStatesMultiDof(robot.body, robot.arm_joints(agent), [[v] for v in q],
                               physicsClientId=robot.client)
    state = p.getLinkState(robot.body, robot.tool_link(agent), computeForwardKinematics=True,
                           physicsClientId=robot.client)
    return tuple(state[4]), tuple(state[5])


def test_ik_targets_are_in_the_world_wherever_the_base_stands(robot: Pr2) -> None:
    """pybullet takes IK targets in the base's frame; ArmIK converts from the world's."""
    ik = ArmIK(robot, "right_arm", seed=4)
    try:
        robot.set_joint_positions({"base_x": 1.0, "base_y": 1.0, "base_yaw": math.pi / 2})
        assert robot.joint_positions()["base_yaw"] == pytest.approx(math.pi / 2)
        # 0.6 m ahead of the base and 0.2 m to its right: ahead is +y, right is +x here.
        target = ((1.2, 1.6, 0.85), topdown_quat(math.pi / 2))
        q = ik.solve(*target, restarts=20)
        assert q is not None
        reached, quat = fk(robot, "right_arm", q)
        assert math.dist(reached, target[0]) < 1e-3
        assert quat_angle(quat, target[1]) < 1e-2
        # The same target seen from the origin is out of reach.
        robot.set_base((0.0, 0.0, 0.0))
        assert ik.solve(*target, restarts=5) is None
    finally:
        robot.set_base((0.0, 0.0, 0.0))


@pytest.mark.parametrize("yaw", [-math.pi, -1.0, 0.0, 0.5, math.pi / 2, 2.5])
def test_topdown_quat_points_the_tool_x_axis_down(yaw: float) -> None:
    expected = p.multiplyTransforms((0, 0, 0), p.getQuaternionFromEuler((0, 0, yaw)),
                                    (0, 0, 0), p.getQuaternionFromEuler((0, math.pi / 2, 0)))[1]
    q = topdown_quat(yaw)
    assert np.allclose(q, expected, atol=1e-6) or np.allclose(q, -np.asarray(expected), atol=1e-6)
    matrix = np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)
    assert np.allclose(matrix[:, 0], (0, 0, -1), atol=1e-6)  # approach: down
    assert np.allclose(matrix[:, 1], (-math.sin(yaw), math.cos(yaw), 0), atol=1e-6)


@pytest.mark.parametrize(("agent", "rod", "theta"), [
    ("right_arm", "A", 5 * math.pi / 6),  # the rim facing the right shoulder
    ("left_arm", "C", -5 * math.pi / 6),
])
def test_arm_reaches_a_rim_grasp_on_its_own_side(robot: Pr2, agent: str, rod: str,
                                                 theta: float) -> None:
    other = "left_arm" if agent == "right_arm" else "right_arm"
    before = robot.get_arm(agent), robot.get_arm(other)
    ik = ArmIK(robot, agent, seed=1)
    position, orientation = top_ring_grasp(rod, theta)
    q = ik.solve(position, orientation, best_of=3)
    assert q is not None
    lower, upper = robot.limits(agent)
    assert np.all(np.asarray(q) >= lower) and np.all(np.asarray(q) <= upper)
    # the solver leaves the robot as it found it: IK moves only this arm, and puts it back
    assert (robot.get_arm(agent), robot.get_arm(other)) == before
    reached, turned = fk(robot, agent, q)
    robot.set_arm(agent, HOME[agent])
    assert math.dist(reached, position) < 0.01
    assert quat_angle(turned, orientation) < 0.05
    assert ik.calls == 1 and ik.attempts >= 3


@pytest.mark.parametrize(("agent", "rod"), [("right_arm", "C"), ("left_arm", "A")])
def test_no_ik_for_a_rim_grasp_on_the_far_rod(robot: Pr2, agent: str, rod: str) -> None:
    """Rod C stands beyond the right arm's reach (and rod A beyond the left's): no candidate
    rim angle of the top ring, nor of a ring on the table, has an IK solution."""
    ik = ArmIK(robot, agent, seed=2)
    for level in (0, LAYOUT.disks - 1):
        center = LAYOUT.disk_center_on_rod(rod, level)
        for theta in ring_grasp.candidate_thetas():
            position, orientation = ring_grasp.rim_grasp(center, LAYOUT.outer_radius(1),
                                                    LAYOUT.hole_radius, theta)
            assert ik.solve(position, orientation, restarts=15) is None, (level, theta)
    assert ik.attempts == 2 * 12 * 15


def test_check_vetoes_solutions_and_seeds_come_first(robot: Pr2) -> None:
    ik = ArmIK(robot, "right_arm", seed=3)
    position, orientation = top_ring_grasp("A", 5 * math.pi / 6)
    assert ik.solve(position, orientation, restarts=5, check=lambda q: False) is None
    assert ik.attempts == 5
    q = ik.solve(position, orientation, restarts=20)
    assert q is not None
    attempts = ik.attempts
    again = ik.solve(position, orientation, seeds=[q], restarts=0)
    assert again is not None and np.allclose(again, q, atol=1e-3)
    assert ik.attempts == attempts + 1 and ik.calls == 3


def test_rim_grasp_geometry() -> None:
    center = (0.5, -0.4, 0.6)
    position, orientation = ring_grasp.rim_grasp(center, 0.12, 0.08, math.pi / 2, dz=0.1)
    assert np.allclose(position, (0.5, -0.3, 0.6 + ring_grasp.GRASP_DZ + 0.1))
    matrix = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    assert np.allclose(matrix[:, 1], (0, 1, 0), atol=1e-6)  # fingers close radially (along y)
    assert len(set(ring_grasp.candidate_thetas(12))) == 12
    facing = ring_grasp.thetas_toward(center, (0.0, -0.19))
    assert abs(facing[0] - math.pi * 5 / 6) < 1e-9
    assert ring_grasp.open_gap(0.12, 0.08, 0.09) == pytest.approx(0.05)
    assert ring_grasp.closed_gap(0.12, 0.08) == pytest.approx(0.04)
    # the ring seen from the tool, composed back with the tool pose, is the ring
    tool = ring_grasp.rim_grasp(center, 0.12, 0.08, 1.0)
    ring = (center, (0.0, 0.0, 0.0, 1.0))
    back = grasp.compose(tool, grasp.object_in_tool(tool, ring))
    assert np.allclose(back[0], center) and quat_angle(back[1], ring[1]) < 1e-6


def test_near_picks_the_answer_nearest_the_start_of_a_short_move(robot: Pr2) -> None:
    """The end of a descent is the answer next to where it starts, not the one farthest
    from the limits (which may be the arm folded the other way round the target)."""
    ik = ArmIK(robot, "right_arm", seed=2)
    center = LAYOUT.disk_center_on_rod("A", LAYOUT.disks - 1)
    pre = ring_grasp.rim_grasp(center, LAYOUT.outer_radius(1), LAYOUT.hole_radius, math.pi, 0.05)
    low = ring_grasp.rim_grasp(center, LAYOUT.outer_radius(1), LAYOUT.hole_radius, math.pi)
    q_pre = ik.solve(*pre, restarts=20)
    assert q_pre is not None
    answers = [ik.solve(*low, seeds=[q_pre], restarts=40, best_of=b, near=q_pre)
               for b in (3, 6)]
    farthest = ik.solve(*low, seeds=[q_pre], restarts=40, best_of=6)
    assert all(q is not None for q in answers) and farthest is not None
    nearest = [ik.joint_distance(q, q_pre) for q in answers if q is not None]
    # Collecting more answers can only bring the nearest one closer; the limit-margin
    # choice among the same six is no nearer than it.
    assert nearest[1] <= nearest[0] + 1e-9
    assert nearest[1] <= ik.joint_distance(farthest, q_pre) + 1e-9
    assert nearest[1] < 0.5  # a 5 cm descent is a small move of the joints
    # ... and the wrist does not get there the long way round: no whole turns in between.
    assert all(math.dist(q, q_pre) == pytest.approx(d) for q, d in zip(answers, nearest,
                                                                      strict=True))
    for q in answers:
        assert q is not None
        reached, _ = fk(robot, "right_arm", q)
        assert math.dist(reached, low[0]) < 1e-2


def test_an_answer_is_turned_to_the_nearest_whole_turn_of_its_seed(robot: Pr2) -> None:
    ik = ArmIK(robot, "left_arm", seed=0)
    continuous = [robot.is_continuous(j) for j in robot.arm_joints("left_arm")]
    assert any(continuous)  # forearm and wrist roll
    q = list(HOME["left_arm"])
    turned = [v + (2 * math.pi if c else 0) for v, c in zip(q, continuous, strict=True)]
    assert ik.unwrapped(turned, q) == pytest.approx(q)
    target = fk(robot, "left_arm", q)
    # Seeded a turn away, the answer is that turn (answers are wrapped to +-pi first)...
    answer = ik.solve(*target, seeds=[turned], restarts=0)
    assert answer is not None and math.dist(answer, turned) < 1e-3
    # ...but never past the two turns the planner plans within.
    far = [v + (4 * math.pi if c else 0) for v, c in zip(q, continuous, strict=True)]
    _, upper = ik.limits
    assert all(abs(v) <= hi + 1e-9 for v, hi, c in zip(ik.unwrapped(q, far), upper, continuous,
                                                        strict=True) if c)
