"""The ground-truth robot on the real PR2 in pybullet DIRECT: trajectories run kinematically
with collision monitoring, at most once per request id; grasps carry rings (also from one
hand to the other); the camera gives metric depth."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path

import msgspec
import numpy as np
import pybullet as p
import pytest

from eaog.graphs.robot import shipped_robot
from eaog.protocol.messages import (
    ExecuteAck,
    ExecuteRequest,
    FailureReason,
    GripperCommand,
    ObjectState,
    Outcome,
    Trajectory,
)
from eaog.services.pr2.model import connect
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects
from eaog.services.world.sim import RobotSim, load_state, save_state
from tests.pr2 import BASE_JOINTS, HOME, Pr2

PR2_MODEL = shipped_robot("pr2")

LAYOUT = HanoiLayout(3)
#: Polar angle on the ring's rim where the right hand pinches the wall (towards the robot).
THETA_A = 5 * math.pi / 6
#: Tool frame this far above the ring's mid-plane: the fingertips reach 18 mm below it.
GRASP_DZ = 0.005

Vec = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def topdown(yaw: float) -> Quat:
    """Tool x axis (approach) pointing down, turned by ``yaw`` about the world z axis."""
    down = p.getQuaternionFromEuler((0.0, math.pi / 2, 0.0))
    turn = p.getQuaternionFromEuler((0.0, 0.0, yaw))
    return tuple(p.multiplyTransforms((0, 0, 0), turn, (0, 0, 0), down)[1])


def rim(center: Sequence[float], disk: int, theta: float, dz: float = 0.0) -> tuple[Vec, Quat]:
    """Top-down tool pose pinching ``disk``'s wall at polar angle ``theta`` (fingers radial)."""
    mid = 0.5 * (LAYOUT.hole_radius + LAYOUT.outer_radius(disk))
    x, y, z = center
    return ((x + mid * math.cos(theta), y + mid * math.sin(theta), z + GRASP_DZ + dz),
            topdown(theta - math.pi / 2))


class ArmIK:
    """pybullet IK for one arm in a client of its own (the ground truth is not touched):
    damping 1e6 freezes every other joint; seeded random restarts; checked by FK."""

    def __init__(self, agent: str, seed: int) -> None:
        self.client = connect()
        self.robot = Pr2(self.client, self_collision=False)
        self.agent = agent
        arm = self.robot.arm_joints(agent)
        self.index = [self.robot.movable.index(j) for j in arm]
        self.damping = [0.1 if j in arm else 1e6 for j in self.robot.movable]
        self.continuous = [self.robot.is_continuous(j) for j in arm]
        low, high = self.robot.limits(agent)
        # Answers are wrapped to +-pi below, and restarts drawn there too (the planner's
        # range for continuous joints is wider, two turns).
        self.low = np.where(self.continuous, -math.pi, low)
        self.high = np.where(self.continuous, math.pi, high)
        self.rng = np.random.default_rng(seed)

    def solve(self, pose: tuple[Vec, Quat], seed: Sequence[float] | None = None,
              restarts: int = 30) -> list[float]:
        pos, quat = pose
        rest = [s[0] for s in p.getJointStates(self.robot.body, self.robot.movable,
                                               physicsClientId=self.client)]
        starts = [list(seed)] if seed is not None else []
        starts += [list(self.rng.uniform(self.low, self.high)) for _ in range(restarts)]
        for start in starts:
            current = list(rest)
            for i, v in zip(self.index, start, strict=True):
                current[i] = v
            sol = p.calculateInverseKinematics(
                self.robot.body, self.robot.tool_link(self.agent), pos, quat,
                jointDamping=self.damping, currentPositions=current, maxNumIterations=200,
                residualThreshold=1e-8, physicsClientId=self.client)
            q = np.array([sol[i] for i in self.index])
            q = np.where(self.continuous, (q + math.pi) % (2 * math.pi) - math.pi, q)
            if np.any(q < self.low) or np.any(q > self.high):
                continue
            self.robot.set_arm(self.agent, q)
            got_pos, got_quat = self.robot.tool_pose(self.agent)
            if (math.dist(got_pos, pos) < 5e-4
                    and abs(float(np.dot(got_quat, quat))) > math.cos(0.01 / 2)):
                return [float(v) for v in q]
        raise AssertionError(f"no IK for {self.agent} at {pos}")

    def line(self, q0: Sequence[float], poses: Sequence[tuple[Vec, Quat]]) -> list[list[float]]:
        """Waypoints along closely spaced poses, each seeded by the last: a straight tool path."""
        out, q = [], list(q0)
        for pose in poses:
            q = self.solve(pose, seed=q, restarts=0)
            out.append(q)
        return out

    def close(self) -> None:
        p.disconnect(physicsClientId=self.client)


@pytest.fixture(scope="module")
def ik_right() -> Iterator[ArmIK]:
    ik = ArmIK("right_arm", seed=0)
    yield ik
    ik.close()


@pytest.fixture(scope="module")
def ik_left() -> Iterator[ArmIK]:
    ik = ArmIK("left_arm", seed=1)
    yield ik
    ik.close()


@pytest.fixture
def sim() -> Iterator[RobotSim]:
    with RobotSim(LAYOUT, hanoi_objects(LAYOUT), model=PR2_MODEL) as world:
        yield world


def run(sim: RobotSim, request_id: str, agent: str, points: Sequence[Sequence[float]],
        gripper: GripperCommand = GripperCommand.NONE, obj: str | None = None) -> ExecuteAck:
    names = sim.robot.arm_joint_names(agent)
    return sim.execute(ExecuteRequest(request_id, agent,
                                      Trajectory(names, [list(q) for q in points]), gripper, obj))


def assert_ok(ack: ExecuteAck) -> None:
    assert (ack.outcome, ack.reason) == (Outcome.SUCCEEDED, FailureReason.NONE), ack.detail


def test_short_trajectory_ends_at_its_last_point(sim: RobotSim) -> None:
    home = list(HOME["right_arm"])
    mid = [home[0] + 0.2, home[1] - 0.2, *home[2:]]
    end = [home[0] + 0.4, home[1] - 0.3, home[2], home[3] + 0.3, *home[4:]]
    left_before = sim.arm_positions("left_arm")
    assert_ok(run(sim, "r1", "right_arm", [mid, end]))
    assert sim.arm_positions("right_arm") == pytest.approx(end, abs=1e-9)
    assert sim.arm_positions("left_arm") == left_before
    states = sim.joint_states()
    # Every movable joint, and the base's pose as its three virtual joints.
    assert len(states.names) == len(sim.robot.movable) + 3 == len(states.positions)
    by_name = dict(zip(states.names, states.positions, strict=True))
    assert [by_name[n] for n in sim.robot.arm_joint_names("right_arm")] == pytest.approx(end)


def test_hand_driven_into_the_table_stops_there(sim: RobotSim, ik_right: ArmIK) -> None:
    above = ik_right.solve(((0.5, -0.25, 0.70), topdown(0.0)))
    below = ik_right.solve(((0.5, -0.25, 0.50), topdown(0.0)), seed=above)
    assert_ok(run(sim, "above", "right_arm", [above]))
    ack = run(sim, "into", "right_arm", [below])
    assert (ack.outcome, ack.reason) == (Outcome.FAILED, FailureReason.EXECUTION_COLLISION)
    assert "table" in ack.detail and "r_gripper" in ack.detail, ack.detail
    # What it hit, named apart from the text (the TMP Interface reads whether the hand hit
    # the object it was closing around from it).
    assert "table" in ack.hit and any(n.startswith("r_gripper") for n in ack.hit), ack.hit
    # Stopped at the last step that was clear: the fingertips (18 mm below the tool frame)
    # at most touch the table top.
    tool_z = sim.robot.tool_pose("right_arm")[0][2]
    assert LAYOUT.table_top + 0.015 < tool_z < 0.70
    assert sim.arm_positions("right_arm") != pytest.approx(below, abs=1e-3)


def test_a_hand_that_starts_a_hair_in_the_table_leaves_along_it_but_not_into_it(
        sim: RobotSim, ik_right: ArmIK) -> None:
    """A contact a motion starts in (a sample pushed against a wall, then grasped) is a hit
    only if the motion goes deeper into it than it was, by more than touching: a real hand
    slides the sample up along the wall; the simulator stopped every lift at its first step."""
    low, high = LAYOUT.table_top, LAYOUT.table_top + 0.05
    for _ in range(30):  # the tool height at which the fingertips are 1.5 mm in the table
        z = 0.5 * (low + high)
        sim.robot.set_arm("right_arm", ik_right.solve(((0.5, -0.25, z), topdown(0.0))))
        deepest = sim.contacts.deepest("right_arm", set())
        depth = max((d for pair, d in deepest.items() if "table" in pair), default=0.0)
        low, high = (z, high) if depth > 0.0015 else (low, z)
    start = sim.arm_positions("right_arm")
    assert 0.001 < depth < 0.002, depth  # beyond touching: any step from here was a hit
    up = ik_right.solve(((0.5, -0.25, z + 0.05), topdown(0.0)), seed=start)
    assert_ok(run(sim, "up", "right_arm", [up]))
    sim.robot.set_arm("right_arm", start)
    down = ik_right.solve(((0.5, -0.25, z - 0.01), topdown(0.0)), seed=start)
    ack = run(sim, "down", "right_arm", [down])
    assert (ack.outcome, ack.reason) == (Outcome.FAILED, FailureReason.EXECUTION_COLLISION)
    assert "table" in ack.hit, ack.detail


def test_a_repeated_request_id_is_not_executed_again(sim: RobotSim) -> None:
    home = list(HOME["right_arm"])
    moved = [home[0] + 0.3, *home[1:]]
    first = run(sim, "once", "right_arm", [moved])
    assert_ok(first)
    assert_ok(run(sim, "back", "right_arm", [home]))
    again = run(sim, "once", "right_arm", [moved])
    assert again == first
    assert sim.arm_positions("right_arm") == pytest.approx(home, abs=1e-9)
    reused = run(sim, "once", "right_arm", [[home[0] - 0.2, *home[1:]]])
    assert (reused.outcome, reused.reason) == (Outcome.REJECTED, FailureReason.DUPLICATE)
    assert sim.arm_positions("right_arm") == pytest.approx(home, abs=1e-9)


def test_malformed_requests_are_rejected_without_moving(sim: RobotSim) -> None:
    home = list(HOME["right_arm"])
    right = sim.robot.arm_joint_names("right_arm")
    left = sim.robot.arm_joint_names("left_arm")
    bad = [
        ExecuteRequest("wrong-arm", "right_arm", Trajectory(left, [home])),
        ExecuteRequest("short", "right_arm", Trajectory(right, [home[:6]])),
        ExecuteRequest("nan", "right_arm", Trajectory(right, [[math.nan, *home[1:]]])),
        ExecuteRequest("limit", "right_arm", Trajectory(right, [[home[0] + 5, *home[1:]]])),
        ExecuteRequest("agent", "base", Trajectory(right, [home])),
        ExecuteRequest("no-object", "right_arm", Trajectory(right, [home]), GripperCommand.GRASP),
        ExecuteRequest("fixture", "right_arm", Trajectory(right, []), GripperCommand.GRASP,
                       "rodA"),
        ExecuteRequest("gap", "right_arm", Trajectory(right, []), GripperCommand.RELEASE,
                       gripper_gap_m=0.2),
    ]
    for request in bad:
        ack = sim.execute(request)
        assert (ack.outcome, ack.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST), \
            request.request_id
    unknown = sim.execute(ExecuteRequest("unknown", "right_arm", Trajectory(right, []),
                                         GripperCommand.GRASP, "disk9"))
    assert (unknown.outcome, unknown.reason) == (Outcome.REJECTED, FailureReason.UNKNOWN_OBJECT)
    assert sim.arm_positions("right_arm") == pytest.approx(home, abs=1e-9)


def test_grasp_out_of_reach_is_not_held(sim: RobotSim) -> None:
    ack = run(sim, "air", "right_arm", [], GripperCommand.GRASP, "disk1")
    assert (ack.outcome, ack.reason) == (Outcome.FAILED, FailureReason.NOT_HELD)
    assert sim.holding("right_arm") is None


def grasp_top_ring(sim: RobotSim, ik: ArmIK) -> tuple[tuple[float, float, float], list[float]]:
    """Approach disk 1 on top of rod A from 10 cm above and grasp it; returns its centre and
    the grasp configuration."""
    ring = LAYOUT.disk_center_on_rod("A", 2)
    pre = ik.solve(rim(ring, 1, THETA_A, dz=0.10))
    grasp = ik.solve(rim(ring, 1, THETA_A), seed=pre)
    assert_ok(run(sim, "pre", "right_arm", [pre]))
    assert_ok(run(sim, "grasp", "right_arm", [grasp], GripperCommand.GRASP, "disk1"))
    assert sim.holding("right_arm") == "disk1"
    return ring, grasp


def test_grasp_move_release_carries_a_ring_to_another_rod(sim: RobotSim, ik_right: ArmIK
                                                          ) -> None:
    ring, grasp = grasp_top_ring(sim, ik_right)
    lift = ik_right.solve(rim(ring, 1, THETA_A, dz=LAYOUT.clear_z - ring[2]), seed=grasp)
    over_b = (*LAYOUT.rods["B"], LAYOUT.clear_z)
    above_b = ik_right.solve(rim(over_b, 1, THETA_A), seed=lift)
    on_b = LAYOUT.disk_center_on_rod("B", 0)
    place = ik_right.solve(rim(on_b, 1, THETA_A, dz=0.002), seed=above_b)
    assert_ok(run(sim, "lift", "right_arm", [lift]))
    held = {o.object_id: o for o in sim.ground_truth()}["disk1"]
    assert held.attached_to == "right_arm"
    assert held.pose.position.z == pytest.approx(LAYOUT.clear_z, abs=1e-3)
    assert sim.stacks() == {"A": [3, 2], "B": [], "C": []}
    assert_ok(run(sim, "place", "right_arm", [above_b, place], GripperCommand.RELEASE, "disk1"))
    assert sim.holding("right_arm") is None
    assert sim.stacks() == {"A": [3, 2], "B": [1], "C": []}
    placed = {o.object_id: o for o in sim.ground_truth()}["disk1"]
    assert placed.attached_to is None
    assert (placed.pose.position.x, placed.pose.position.y, placed.pose.position.z) == \
        pytest.approx(on_b, abs=3e-3)
    # The released ring stays put while the hand leaves.
    assert_ok(run(sim, "leave", "right_arm", [above_b, lift, list(HOME["right_arm"])]))
    assert {o.object_id: o for o in sim.ground_truth()}["disk1"] == placed


def test_a_held_ring_hits_its_rod_when_dragged_sideways(sim: RobotSim, ik_right: ArmIK) -> None:
    ring, grasp = grasp_top_ring(sim, ik_right)
    aside = (ring[0], ring[1] + 0.10, ring[2] + 0.01)
    ack = run(sim, "drag", "right_arm", [ik_right.solve(rim(aside, 1, THETA_A), seed=grasp)])
    assert (ack.outcome, ack.reason) == (Outcome.FAILED, FailureReason.EXECUTION_COLLISION)
    assert "disk1" in ack.detail and "rodA" in ack.detail, ack.detail
    assert sorted(ack.hit) == ["disk1", "rodA"]


def test_handover_from_the_right_hand_to_the_left(sim: RobotSim, ik_right: ArmIK,
                                                  ik_left: ArmIK) -> None:
    ring, grasp = grasp_top_ring(sim, ik_right)
    top = LAYOUT.clear_z + 0.10
    up = ik_right.line(grasp, [rim((*ring[:2], z), 1, THETA_A)
                               for z in np.linspace(ring[2], top, 11)[1:]])
    meet = (0.5, 0.0, 0.9)
    right_at = ik_right.solve(rim(meet, 1, -math.pi / 2), seed=up[-1])
    right_away = ik_right.solve(rim(meet, 1, -math.pi / 2, dz=0.10), seed=right_at)
    left_pre = ik_left.solve(rim(meet, 1, math.pi / 2, dz=0.10))
    left_at = ik_left.solve(rim(meet, 1, math.pi / 2), seed=left_pre)
    assert_ok(run(sim, "carry", "right_arm", [*up, right_at]))
    assert_ok(run(sim, "take", "left_arm", [left_pre, left_at], GripperCommand.GRASP, "disk1"))
    assert (sim.holding("right_arm"), sim.holding("left_arm")) == ("disk1", "disk1")
    both = run(sim, "tug", "right_arm", [right_away])
    assert (both.outcome, both.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
    names = sim.robot.arm_joint_names("right_arm")
    assert_ok(sim.execute(ExecuteRequest("give", "right_arm", Trajectory(names, []),
                                         GripperCommand.RELEASE, "disk1", gripper_gap_m=0.05)))
    assert (sim.holding("right_arm"), sim.holding("left_arm")) == (None, "disk1")
    fingers = sim.joint_states()
    opened = dict(zip(fingers.names, fingers.positions, strict=True))["r_gripper_l_finger_joint"]
    assert opened == pytest.approx(PR2_MODEL.arms[0].gripper.command_for_gap(0.05))
    assert_ok(run(sim, "away", "right_arm", [right_away]))
    assert_ok(run(sim, "raise", "left_arm", [left_pre]))
    held = {o.object_id: o for o in sim.ground_truth()}["disk1"]
    assert held.attached_to == "left_arm"
    assert (held.pose.position.x, held.pose.position.y, held.pose.position.z) == \
        pytest.approx((meet[0], meet[1], meet[2] + 0.10), abs=1e-3)


def drive(sim: RobotSim, request_id: str, points: Sequence[Sequence[float]]) -> ExecuteAck:
    return sim.execute(ExecuteRequest(request_id, "base",
                                      Trajectory(list(BASE_JOINTS), [list(q) for q in points])))


def test_the_base_drives_and_carries_what_the_hands_hold(sim: RobotSim, ik_right: ArmIK
                                                         ) -> None:
    ring, grasp = grasp_top_ring(sim, ik_right)
    lift = ik_right.solve(rim(ring, 1, THETA_A, dz=LAYOUT.clear_z - ring[2]), seed=grasp)
    assert_ok(run(sim, "lift", "right_arm", [lift]))
    before = sim.robot.tool_pose("right_arm")
    ring_before = {o.object_id: o for o in sim.ground_truth()}["disk1"].pose.position
    # Back away from the table, then turn a quarter left: the short way round from 0.
    assert_ok(drive(sim, "away", [[-0.6, 0.0, 0.0], [-0.6, 0.2, math.pi / 2]]))
    assert sim.base == pytest.approx((-0.6, 0.2, math.pi / 2))
    states = dict(zip(*(lambda s: (s.names, s.positions))(sim.joint_states()), strict=True))
    assert [states[n] for n in BASE_JOINTS] == pytest.approx([-0.6, 0.2, math.pi / 2])
    # The hand went with the base: the tool's place relative to the base is unchanged.
    x, y, z = before[0]
    expected = (-0.6 - y, 0.2 + x, z)  # (x, y) turned by 90 degrees, then moved
    tool = sim.robot.tool_pose("right_arm")[0]
    assert tool == pytest.approx(expected, abs=1e-6)
    held = {o.object_id: o for o in sim.ground_truth()}["disk1"]
    assert held.attached_to == "right_arm"
    center = (held.pose.position.x, held.pose.position.y, held.pose.position.z)
    assert center == pytest.approx((-0.6 - ring_before.y, 0.2 + ring_before.x, ring_before.z),
                                   abs=1e-6)  # in the hand, not left over the table


def test_a_drive_into_the_table_stops_short_of_it(sim: RobotSim) -> None:
    ack = drive(sim, "into", [[1.0, 0.0, 0.0]])
    assert (ack.outcome, ack.reason) == (Outcome.FAILED, FailureReason.EXECUTION_COLLISION)
    assert "table" in ack.detail and "table" in ack.hit, ack.detail
    x, y, yaw = sim.base
    assert 0.0 < x < 1.0 and (y, yaw) == (0.0, 0.0)
    # Stopped at the last clear step: one more step forward collides.
    assert drive(sim, "again", [[x + 0.01, 0.0, 0.0]]).reason is FailureReason.EXECUTION_COLLISION
    assert sim.base[0] == x


def test_malformed_drives_are_rejected_without_moving(sim: RobotSim) -> None:
    right = sim.robot.arm_joint_names("right_arm")
    bad = [
        ExecuteRequest("arm-joints", "base", Trajectory(right, [list(HOME["right_arm"])])),
        ExecuteRequest("two", "base", Trajectory(list(BASE_JOINTS), [[0.1, 0.0]])),
        ExecuteRequest("inf", "base", Trajectory(list(BASE_JOINTS), [[math.inf, 0.0, 0.0]])),
        ExecuteRequest("grip", "base", Trajectory(list(BASE_JOINTS), [[-0.1, 0.0, 0.0]]),
                       GripperCommand.GRASP, "disk1"),
    ]
    for request in bad:
        ack = sim.execute(request)
        assert (ack.outcome, ack.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST), \
            request.request_id
    assert sim.base == (0.0, 0.0, 0.0)


def test_a_drive_out_of_the_room_or_far_beyond_it_is_refused_before_a_step(
        sim: RobotSim) -> None:
    """What a forged base goal asks, within the wire's bounds: a point past the room's
    floor, refused by the robot that knows its room; without one, a drive of 900 m, refused
    before its 90 000 steps are made (one base point of 1e4 m took 1.0 s and 250 MB)."""
    ack = drive(sim, "far", [[900.0, 0.0, 0.0]])
    assert (ack.outcome, ack.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
    assert "a drive of more than 50000 steps" in ack.detail, ack.detail
    with RobotSim(LAYOUT, hanoi_objects(LAYOUT), room=(-1.0, 1.5, -1.5, 1.5),
                  model=PR2_MODEL) as roomed:
        ack = drive(roomed, "out", [[-0.5, 0.0, 0.0], [-1.2, 0.0, 0.0]])
        assert (ack.outcome, ack.reason) == (Outcome.REJECTED, FailureReason.INVALID_REQUEST)
        assert "point 1 (-1.2, 0) is outside the room" in ack.detail, ack.detail
        assert roomed.base == (0.0, 0.0, 0.0)
    assert sim.base == (0.0, 0.0, 0.0)


def test_camera_frame_has_metric_depth(sim: RobotSim) -> None:
    frame = sim.camera_frame()
    h, w = frame.height, frame.width
    assert frame.rgb.shape == (h, w, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (h, w) and frame.depth.dtype == np.float32
    assert frame.segmentation.shape == (h, w) and frame.segmentation.dtype == np.int32
    assert frame.view.shape == frame.projection.shape == (4, 4)
    seen = {frame.labels[int(b)] for b in np.unique(frame.segmentation) if b >= 0}
    assert seen == {"pr2", "table", "rodA", "rodB", "rodC", "disk1", "disk2", "disk3"}
    # The optical axis meets the table top at a depth given by the camera pose alone; the
    # tiny renderer samples pixel corners, so pixel (h/2 - 1, w/2) lies on that axis.
    pos = frame.camera_pose.position
    q = frame.camera_pose.orientation
    forward = np.array(p.getMatrixFromQuaternion((q.x, q.y, q.z, q.w))).reshape(3, 3)[:, 2]
    along = (LAYOUT.table_top - pos.z) / forward[2]
    v, u = h // 2 - 1, w // 2
    assert frame.labels[int(frame.segmentation[v, u])] == "table"
    assert float(frame.depth[v, u]) == pytest.approx(along, abs=2e-4)
    background = frame.segmentation < 0
    assert background.any() and np.allclose(frame.depth[background], frame.far, rtol=1e-5)


def test_a_saved_world_resumes_holding_what_it_held_and_never_runs_an_id_twice(
        sim: RobotSim, ik_right: ArmIK, tmp_path: Path) -> None:
    """A robot killed with a ring in its hand and restarted from its saved state: the new
    simulator is where the old one was, carries the ring on, and answers a retried command
    with the first ack instead of moving again."""
    ring, grasp = grasp_top_ring(sim, ik_right)
    lift = ik_right.solve(rim(ring, 1, THETA_A, dz=LAYOUT.clear_z - ring[2]), seed=grasp)
    first = run(sim, "lift", "right_arm", [lift])
    assert_ok(first)
    save_state(tmp_path / "robot.json", sim.state())
    assert not list(tmp_path.glob("*.tmp"))  # written whole, then renamed
    with RobotSim(LAYOUT, hanoi_objects(LAYOUT), model=PR2_MODEL) as again:
        assert again.holding("right_arm") is None  # a fresh world starts from the scene
        again.restore(load_state(tmp_path / "robot.json"))
        assert again.holding("right_arm") == "disk1" and again.executed() == sim.executed()
        assert again.joint_states().positions == pytest.approx(sim.joint_states().positions)
        for was, now in zip(sim.ground_truth(), again.ground_truth(), strict=True):
            assert (now.object_id, now.attached_to) == (was.object_id, was.attached_to)
            assert _pose(now) == pytest.approx(_pose(was), abs=1e-6)
        assert again.stacks() == sim.stacks() == {"A": [3, 2], "B": [], "C": []}
        assert run(again, "lift", "right_arm", [lift]) == first  # the retry: its first ack
        assert again.arm_positions("right_arm") == pytest.approx(lift)
        reused = run(again, "lift", "right_arm", [grasp])  # the id for another motion
        assert reused.reason is FailureReason.DUPLICATE
        # It carries on: the ring moves with the hand, and is released where it is put.
        over_b = (*LAYOUT.rods["B"], LAYOUT.clear_z)
        above_b = ik_right.solve(rim(over_b, 1, THETA_A), seed=lift)
        on_b = LAYOUT.disk_center_on_rod("B", 0)
        place = ik_right.solve(rim(on_b, 1, THETA_A, dz=0.002), seed=above_b)
        assert_ok(run(again, "place", "right_arm", [above_b, place], GripperCommand.RELEASE,
                      "disk1"))
        assert again.stacks() == {"A": [3, 2], "B": [1], "C": []}


def _pose(state: ObjectState) -> list[float]:
    pose = state.pose
    return [pose.position.x, pose.position.y, pose.position.z, pose.orientation.x,
            pose.orientation.y, pose.orientation.z, pose.orientation.w]


def test_a_state_of_another_world_is_refused(sim: RobotSim, tmp_path: Path) -> None:
    state = sim.state()
    other = msgspec.structs.replace(state, objects={**state.objects, "stranger": (
        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))})
    with pytest.raises(ValueError, match="another world"):
        sim.restore(other)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match=r"bad\.json"):
        load_state(tmp_path / "bad.json")


def test_a_motion_is_timed_at_the_robots_speed_limits(sim: RobotSim) -> None:
    """The ack says how long the motion takes at the robot file's speed limits (the
    slowest joint's share of each step): what a driver told a time scale is busy for
    (tests/services/robot/test_driver.py)."""
    home = list(HOME["right_arm"])
    end = [home[0] + 0.5, home[1] - 0.2, *home[2:]]
    names = sim.robot.arm_joint_names("right_arm")
    ack = run(sim, "t1", "right_arm", [home, end])
    assert_ok(ack)
    expected = PR2_MODEL.motion_s("right_arm", names, [home, end])
    assert ack.motion_s == pytest.approx(expected) and expected == pytest.approx(0.5 / 2.088)
    back = run(sim, "t2", "right_arm", [end, home])
    assert_ok(back)
    assert back.motion_s == pytest.approx(expected)
