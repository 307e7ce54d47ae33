"""The arm collision checker on the real PR2 and Hanoi scene: it agrees with a brute-force
distance query pair by pair, and holding, moving and handing over objects behave."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from eaog.graphs.robot import shipped_robot
from eaog.protocol.messages import BoxShape, ObjectState, Pose, Vec3
from eaog.services.pr2 import grasp
from eaog.services.pr2.collision import ArmChecker
from eaog.services.pr2.ik import ArmIK, quat_angle, topdown_quat
from eaog.services.pr2.model import srdf_disabled_pairs
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects
from eaog.services.tmp_interface.skills import ring_grasp
from tests.pr2 import HOME

PR2_MODEL = shipped_robot("pr2")
#: Each arm pinches the rim on its own side of the ring during a handover.
HANDOVER_THETA = {"right_arm": -math.pi / 2, "left_arm": math.pi / 2}

LAYOUT = HanoiLayout(disks=3)
TOP = LAYOUT.disk_center_on_rod("A", LAYOUT.disks - 1)  # disk1, on top of rod A
OUTER = LAYOUT.outer_radius(1)
HOLE = LAYOUT.hole_radius
THETA = 5 * math.pi / 6


@pytest.fixture(scope="module")
def checker() -> Iterator[ArmChecker]:
    with ArmChecker(PR2_MODEL, "right_arm", hanoi_objects(LAYOUT)) as ck:
        yield ck


@pytest.fixture(scope="module")
def q_grasp(checker: ArmChecker) -> list[float]:
    """The right arm pinching the top ring's wall (fingers closed on it)."""
    checker.set_gripper_gap(ring_grasp.open_gap(OUTER, HOLE, 0.09))
    ik = ArmIK(checker.robot, "right_arm", seed=4)
    q = ik.solve(*ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA), check=checker.valid, best_of=3)
    assert q is not None
    return q


def brute_force_valid(ck: ArmChecker, q: list[float]) -> bool:
    """The same question answered with ``getClosestPoints`` over an explicit list of pairs
    (collision filters do not apply to it), pair by pair."""
    robot, client, depth = ck.robot, ck.client, -ck.tolerance
    ck.set_arm(q)
    shaped = {j for j in range(-1, robot.num_joints)
              if p.getCollisionShapeData(robot.body, j, physicsClientId=client)}
    moving = [j for j in ck.moving if j in shaped]
    others = [j for j in shaped if j not in set(ck.moving)]
    disabled = {frozenset((robot.link[a], robot.link[b])) for a, b in srdf_disabled_pairs(PR2_MODEL)
                if a in robot.link and b in robot.link}

    def skipped(a: int, b: int) -> bool:
        return (frozenset((a, b)) in disabled or robot.parent_of.get(a) == b
                or robot.parent_of.get(b) == a)

    def hit(body_a: int, body_b: int, link_a: int, link_b: int) -> bool:
        return any(c[8] < depth for c in p.getClosestPoints(
            body_a, body_b, 0.0, linkIndexA=link_a, linkIndexB=link_b, physicsClientId=client))

    held = ck.bodies[ck.held] if ck.held else None
    obstacles = [b for b in ck.bodies.values() if b != held]
    for a in moving:
        for b in moving + others:
            if a != b and not (b in moving and b < a) and not skipped(a, b) \
                    and hit(robot.body, robot.body, a, b):
                return False
        if any(hit(robot.body, body, a, -1) for body in obstacles):
            return False
    if held is not None:
        excluded = set(robot.gripper_links(ck.agent))
        if ck.other_held == ck.held:
            excluded |= {link for other in ck.others for link in robot.gripper_links(other)}
        if any(hit(held, robot.body, -1, j) for j in shaped - excluded):
            return False
        if any(hit(held, body, -1, -1) for body in obstacles):
            return False
    return True


def sample(ck: ArmChecker, rng: np.random.Generator, n: int,
           near: list[float] | None = None) -> list[list[float]]:
    lower, upper = ck.robot.limits(ck.agent)
    if near is None:
        qs = rng.uniform(lower, upper, size=(n, 7))
    else:  # close to a grasp: many configurations graze the rings, rods and table
        qs = np.clip(np.asarray(near) + rng.normal(0.0, 0.15, size=(n, 7)), lower, upper)
    return [[float(v) for v in q] for q in qs]


def test_agrees_with_brute_force_on_random_configurations(checker: ArmChecker,
                                                          q_grasp: list[float]) -> None:
    rng = np.random.default_rng(7)
    configurations = sample(checker, rng, 100) + sample(checker, rng, 100, near=q_grasp)
    verdicts = [checker.valid(q) for q in configurations]
    assert verdicts == [brute_force_valid(checker, q) for q in configurations]
    assert 20 < sum(verdicts) < 180  # both kinds are exercised


def test_agrees_with_brute_force_while_holding_a_ring(checker: ArmChecker,
                                                      q_grasp: list[float]) -> None:
    rng = np.random.default_rng(8)
    checker.set_gripper_gap(ring_grasp.closed_gap(OUTER, HOLE))
    checker.attach("disk1", q_grasp)
    try:
        configurations = sample(checker, rng, 100, near=q_grasp)
        verdicts = [checker.valid(q) for q in configurations]
        assert verdicts == [brute_force_valid(checker, q) for q in configurations]
        assert 10 < sum(verdicts) < 90
    finally:
        checker.detach()
        checker.set_gripper_gap(ring_grasp.open_gap(OUTER, HOLE, 0.09))


def test_hand_inside_the_table_is_invalid(checker: ArmChecker) -> None:
    ik = ArmIK(checker.robot, "right_arm", seed=5)
    inside = (0.60, -0.15, LAYOUT.table_top - 0.02)  # the table top is 4 cm thick
    q = ik.solve(inside, topdown_quat(0.0))
    assert q is not None
    assert not checker.valid(q)
    pairs = checker.colliding_pairs(q)
    assert any("table" in (a, b) for a, b, _ in pairs), pairs
    assert all(d < -checker.tolerance for _, _, d in pairs)
    above = ik.solve((0.60, -0.15, LAYOUT.table_top + 0.15), topdown_quat(0.0),
                     check=checker.valid)
    assert above is not None and checker.colliding_pairs(above) == []


def test_an_attached_ring_moves_with_the_tool(checker: ArmChecker,
                                              q_grasp: list[float]) -> None:
    ring_before = checker.object_pose("disk1")
    ik = ArmIK(checker.robot, "right_arm", seed=6)
    lift = LAYOUT.clear_z - TOP[2]
    q_lift = ik.solve(ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA, dz=lift)[0],
                      ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA)[1], seeds=[q_grasp])
    assert q_lift is not None
    checker.set_gripper_gap(ring_grasp.closed_gap(OUTER, HOLE))
    tool_T_ring = checker.attach("disk1", q_grasp)
    assert (checker.held, checker.other_held) == ("disk1", None)
    try:
        assert checker.valid(q_grasp) and checker.valid(q_lift)
        ring = checker.object_pose("disk1")  # where the last check put it
        expected = grasp.compose(checker.tool_pose(q_lift), tool_T_ring)
        assert math.dist(ring[0], expected[0]) < 1e-6
        assert quat_angle(ring[1], expected[1]) < 1e-3
        assert ring[0][2] == pytest.approx(ring_before[0][2] + lift, abs=0.01)
        assert math.dist(ring[0][:2], ring_before[0][:2]) < 0.01
        # lowered 4 cm the held ring sinks into the ring below it
        q_low = ik.solve(ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA, dz=-0.04)[0],
                         ring_grasp.rim_grasp(TOP, OUTER, HOLE, THETA)[1], seeds=[q_grasp])
        assert q_low is not None and not checker.valid(q_low)
        assert any("disk2" in pair[:2] for pair in checker.colliding_pairs(q_low))
    finally:
        checker.detach()
        checker.set_gripper_gap(ring_grasp.open_gap(OUTER, HOLE, 0.09))
    assert checker.held is None
    after = checker.object_pose("disk1")
    assert after[0] == pytest.approx(ring_before[0]) and after[1] == pytest.approx(ring_before[1])


def test_obstacles_and_the_other_arm_are_mirrored(checker: ArmChecker,
                                                  q_grasp: list[float]) -> None:
    assert checker.valid(q_grasp)
    tool = checker.tool_pose(q_grasp)
    saved = checker.object_pose("rodB")
    through_the_palm = (tool[0][0], tool[0][1], tool[0][2] + 0.10)  # tool x points down
    checker.set_object_pose("rodB", (through_the_palm, (0.0, 0.0, 0.0, 1.0)))
    assert not checker.valid(q_grasp)
    assert any("rodB" in pair[:2] for pair in checker.colliding_pairs(q_grasp))
    checker.set_object_pose("rodB", saved)
    assert checker.valid(q_grasp)
    checks = checker.checks
    left = checker.robot.arm_joint_names("left_arm")
    checker.set_joints(dict(zip(left, (-0.6, 0.3, 0.0, -1.0, 0.0, -0.6, 0.0), strict=True)))
    try:
        # the left arm now reaches across the body: the right arm at HOME stays clear
        assert checker.valid(list(HOME["right_arm"]))
        assert checker.checks == checks + 1
    finally:
        checker.set_joints(dict(zip(left, HOME["left_arm"], strict=True)))
    with pytest.raises(ValueError, match="no joints"):
        checker.set_joints({"no_such_joint": 0.0})
    with pytest.raises(KeyError, match="no object"):
        checker.set_object_pose("disk9", saved)


def test_handover_contacts_with_the_other_gripper_are_not_collisions() -> None:
    """Both hands pinch the same ring in front of the torso, squeezing its wall by 2 mm a
    side: that is a collision unless the checker knows the other arm holds the ring."""
    center = PR2_MODEL.handover
    assert center is not None
    squeeze = ring_grasp.closed_gap(OUTER, HOLE) - 0.004
    with ArmChecker(PR2_MODEL, "right_arm", hanoi_objects(LAYOUT)) as ck:
        ck.set_object_pose("disk1", (center, (0.0, 0.0, 0.0, 1.0)))
        left_ik = ArmIK(ck.robot, "left_arm", seed=9)
        right_ik = ArmIK(ck.robot, "right_arm", seed=10)
        q_left = left_ik.solve(*ring_grasp.rim_grasp(center, OUTER, HOLE,
                                                HANDOVER_THETA["left_arm"]), best_of=3)
        assert q_left is not None
        ck.set_joints(dict(zip(ck.robot.arm_joint_names("left_arm"), q_left, strict=True)))
        ck.set_gripper_gap(squeeze, "left_arm")
        ck.set_gripper_gap(squeeze)
        q_right = right_ik.solve(*ring_grasp.rim_grasp(center, OUTER, HOLE,
                                                  HANDOVER_THETA["right_arm"]),
                                 best_of=3)
        assert q_right is not None
        ck.attach("disk1", q_right)
        assert not ck.valid(q_right)
        pairs = ck.colliding_pairs(q_right)
        assert pairs and all(a == "disk1" and b.startswith("l_gripper") for a, b, _ in pairs)
        ck.set_other_held("disk1")
        assert ck.valid(q_right) and brute_force_valid(ck, q_right)
        ck.detach()  # the right hand lets go; the left still holds it, right fingers squeeze
        assert not ck.valid(q_right) and not brute_force_valid(ck, q_right)
        ck.set_gripper_gap(ring_grasp.open_gap(OUTER, HOLE, 0.09))
        assert ck.valid(q_right) and brute_force_valid(ck, q_right)
        ck.set_other_held(None)
        assert ck.other_held is None


def test_the_arm_is_checked_where_the_base_stands() -> None:
    """The base's virtual joints move the whole robot in the checker's world."""
    with ArmChecker(PR2_MODEL, "right_arm", []) as probe:
        hand = probe.tool_pose(list(HOME["right_arm"]))[0]
    # Where the right hand is at HOME when the base stands at (1, 1) facing +y.
    x, y, z = 1.0 - hand[1], 1.0 + hand[0], hand[2]
    post = ObjectState("post", "obstacle", Pose(Vec3(x, y, z)), Vec3(0.04, 0.04, 0.04),
                       shape=BoxShape(Vec3(0.02, 0.02, 0.02)))
    with ArmChecker(PR2_MODEL, "right_arm", [post]) as checker:
        assert checker.valid(list(HOME["right_arm"]))
        checker.set_joints({"base_x": 1.0, "base_y": 1.0, "base_yaw": math.pi / 2})
        assert not checker.valid(list(HOME["right_arm"]))
        assert any("post" in pair for pair in checker.colliding_pairs(list(HOME["right_arm"])))
        assert checker.joint_positions(["base_yaw"]) == {"base_yaw": math.pi / 2}
