"""Scene Perception against the ground truth of the simulated robot's head camera.

Bounds come from measurement (320x240 tiny renderer, head tilt 0.95, 3- and 5-disk towers on
rod A and disks spread over all rods): disk centres came out within 0.13 mm (z exact), rod
axes within 1.3 mm. The rod error is the simulator's: pybullet draws a cylinder ~0.75 mm
fatter and ~0.9 mm taller than its collision shape, which a camera cannot know. The bounds
leave about 4x (disks) and 1.5x (rods) margin, still far under one pixel's footprint at the
table (about 5 mm).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import msgspec
import numpy as np
import pytest

from eaog.graphs.robot import shipped_robot
from eaog.graphs.scene_model import STANDARD_FIXTURES
from eaog.protocol.messages import Detection, ObjectState, Pose, Stamp, Vec3
from eaog.services.perception.detector import Perception, deproject
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects
from eaog.services.world.sim import RobotSim

PR2_MODEL = shipped_robot("pr2")

DISK_BOUND_M = 0.0005
ROD_BOUND_M = 0.002
STAMP = Stamp(sec=1, nsec=0)


def errors(sim: RobotSim, found: Sequence[Detection]) -> dict[str, float]:
    truth = {o.object_id: o.pose.position for o in sim.ground_truth()}
    out = {}
    for d in found:
        t, e = truth[d.object_id], d.pose.position
        out[d.object_id] = float(np.linalg.norm([e.x - t.x, e.y - t.y, e.z - t.z]))
    return out


@pytest.mark.parametrize(("disks", "stacks"), [
    (3, None),
    (5, None),
    (5, {"A": [5, 4, 3], "B": [1], "C": [2]}),
])
def test_every_disk_and_rod_is_found_within_the_measured_error(
        disks: int, stacks: Mapping[str, Sequence[int]] | None) -> None:
    layout = HanoiLayout(disks)
    with RobotSim(layout, hanoi_objects(layout, stacks), model=PR2_MODEL) as sim:
        frame = sim.camera_frame()
        found = Perception(hanoi_objects(layout), STANDARD_FIXTURES).detect(frame, STAMP).detections
        err = errors(sim, found)
    assert sorted(err) == sorted([f"disk{i}" for i in range(1, disks + 1)] +
                                 ["rodA", "rodB", "rodC"])
    body_of = {oid: b for b, oid in frame.labels.items()}
    for d in found:
        bound = DISK_BOUND_M if d.category == "disk" else ROD_BOUND_M
        assert err[d.object_id] < bound, (d.object_id, err[d.object_id])
        # The stated uncertainty covers the error actually made.
        assert err[d.object_id] < 3 * d.position_sigma_m, (d.object_id, d.position_sigma_m)
        assert 0 < d.points <= int((frame.segmentation == body_of[d.object_id]).sum())
        assert 0.0 < d.confidence <= 1.0
    assert len({round(d.position_sigma_m, 6) for d in found}) > 1  # measured, not a constant


def test_poses_in_the_catalogue_are_not_used() -> None:
    """Rods moved in the world, catalogue of the default layout with every pose at the
    origin: the detections follow the world."""
    moved = HanoiLayout(3, rods={"A": (0.50, -0.40), "B": (0.72, 0.08), "C": (0.48, 0.42)})
    nowhere = Pose(Vec3(0.0, 0.0, 0.0))
    catalogue = [msgspec.structs.replace(o, pose=nowhere) for o in hanoi_objects(HanoiLayout(3))]
    with RobotSim(moved, hanoi_objects(moved, {"A": [3], "B": [2], "C": [1]}),
                  model=PR2_MODEL) as sim:
        seen = Perception(catalogue, STANDARD_FIXTURES)
        found = seen.detect(sim.camera_frame(), STAMP).detections
        err = errors(sim, found)
    assert len(found) == 6
    for d in found:
        assert err[d.object_id] < (DISK_BOUND_M if d.category == "disk" else ROD_BOUND_M)


def test_objects_not_in_view_are_omitted() -> None:
    catalogue: list[ObjectState] = hanoi_objects(HanoiLayout(5))  # disks 4, 5 do not exist
    with RobotSim(HanoiLayout(3), hanoi_objects(HanoiLayout(3)), model=PR2_MODEL) as sim:
        detections = Perception(catalogue, STANDARD_FIXTURES).detect(sim.camera_frame(), STAMP)
    assert detections.stamp == STAMP
    assert detections.camera == "wide_stereo_optical_frame"
    assert sorted(d.object_id for d in detections.detections) == [
        "disk1", "disk2", "disk3", "rodA", "rodB", "rodC"]


def test_depth_deprojects_onto_the_table_top() -> None:
    layout = HanoiLayout(3)
    with RobotSim(layout, hanoi_objects(layout), model=PR2_MODEL) as sim:
        frame = sim.camera_frame()
    table = next(b for b, oid in frame.labels.items() if oid == "table")
    points = deproject(frame, frame.segmentation == table)
    assert len(points) > 10_000
    on_top = np.abs(points[:, 2] - layout.table_top) < 1e-4
    assert on_top.mean() > 0.95  # the rest is the table's front face, seen from above
    # Its left and right edges where they are: no half-pixel shift sideways.
    y = points[on_top, 1]
    half = layout.table_half[1]
    assert float(y.min()) == pytest.approx(-half, abs=1e-3)
    assert float(y.max()) == pytest.approx(half, abs=1e-3)


# --- boxes and glassware (the Habitat lab) ---------------------------------------------------

#: Measured at the workbench and the side table (320x240, head tilt 0.95): box centres within
#: 3.1 mm, headings exact; the glass (a cylinder) within 1.0 mm. A bound of about a pixel's
#: footprint there (5 mm) leaves room without hiding a wrong fit (a box is 50-70 mm wide).
BOX_BOUND_M = 0.005


def _habitat_view(base: list[float]) -> tuple[RobotSim, Perception]:
    from eaog.graphs.scene import scene_of
    from eaog.protocol.messages import ExecuteRequest, Trajectory
    from tests.pr2 import BASE_JOINTS

    scene = scene_of("habitat", {"samples": 2, "glassware": 1})
    sim = RobotSim(None, scene.objects, model=PR2_MODEL)
    drive = sim.execute(ExecuteRequest("there", "base", Trajectory(
        list(BASE_JOINTS), [[0.0, 0.0, base[2]], base])))
    assert drive.outcome == "succeeded", drive.detail
    return sim, Perception(scene.objects, scene.fixtures)


def test_boxes_are_found_by_their_top_face_with_their_heading() -> None:
    sim, perception = _habitat_view([0.9, -0.1, 0.0])  # at the workbench, facing it
    try:
        found = perception.detect(sim.camera_frame(), STAMP).detections
        err = errors(sim, found)
        # The containers stand in front: both seen, each within the bound, heading 0.
        assert {"container1", "container2"} <= set(err)
        assert max(err[c] for c in ("container1", "container2")) < BOX_BOUND_M, err
        for d in found:
            q = d.pose.orientation
            assert abs(2 * np.arctan2(q.z, q.w)) < np.radians(2), d
            assert d.position_sigma_m < 0.005 and 0.25 <= d.confidence <= 1.0
        # The samples behind them show too little of their tops to be placed: not reported.
        for d in found:
            if d.object_id.startswith("sample"):
                assert err[d.object_id] < BOX_BOUND_M
    finally:
        sim.close()


def test_glassware_is_fitted_like_any_cylinder() -> None:
    sim, perception = _habitat_view([0.0, 0.9, np.pi / 2])  # at the side table
    try:
        err = errors(sim, perception.detect(sim.camera_frame(), STAMP).detections)
        assert set(err) == {"glass1"} and err["glass1"] < BOX_BOUND_M
    finally:
        sim.close()


def test_a_fit_that_places_a_ring_nowhere_is_no_detection_and_the_others_still_go() -> None:
    """A degenerate circle fit (a sliver of wall: its free radius runs off) has an uncertainty
    beyond what a Detection may carry; sent, the KB's decoder refused the whole message and
    every good detection with it. It is left out instead; a sound fit still goes."""
    from eaog.services.perception.detector import CircleFit, decodable

    ring = hanoi_objects(HanoiLayout(3))[-1]
    wild = CircleFit(center=np.zeros(2), covariance=np.eye(2) * 1e6, points=12, coverage=0.1,
                     cost=1.0, free_radius=5e3)
    assert not decodable(Perception._detection(ring, wild, 0.05, 0.6, 0.0))
    sound = CircleFit(center=np.array([0.5, 0.1]), covariance=np.eye(2) * 1e-6, points=400,
                      coverage=0.6, cost=1e-4, free_radius=0.051)
    found = Perception._detection(ring, sound, 0.05, 0.6, 0.0)
    assert decodable(found) and found.position_sigma_m == pytest.approx(0.0017, abs=1e-4)
    far = msgspec.structs.replace(found, pose=Pose(Vec3(5e3, 0.0, 0.6)))
    assert not decodable(far)  # a centre far outside any room: refused by the wire type too


def test_the_scenes_fixtures_are_not_looked_for_but_its_posts_are_measured() -> None:
    """A category the scene declares fixed (a shelf, here) is the map, not an object to
    find; the same box of a movable category is looked for, and a fixed post (a rod) is
    measured for the figures."""
    from eaog.protocol.messages import BoxShape, CylinderShape

    box = BoxShape(Vec3(0.1, 0.1, 0.1))
    catalogue = [ObjectState("shelf1", "shelf", Pose(Vec3(1, 0, 0.1)), Vec3(0.2, 0.2, 0.2),
                             shape=box),
                 ObjectState("crate1", "crate", Pose(Vec3(1, 1, 0.1)), Vec3(0.2, 0.2, 0.2),
                             shape=box),
                 ObjectState("post1", "post", Pose(Vec3(0, 1, 0.3)), Vec3(0.02, 0.02, 0.6),
                             shape=CylinderShape(0.01, 0.6))]
    assert Perception(catalogue, frozenset()).catalogued == 3
    assert Perception(catalogue, frozenset({"shelf", "post"})).catalogued == 2
    assert Perception(catalogue, frozenset({"shelf", "crate", "post"})).catalogued == 1
