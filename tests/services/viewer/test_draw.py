"""What the viewer draws, checked against Foxglove's own JSON schemas (strict: no field
they do not name) and against the geometry it stands for."""

from __future__ import annotations

import io
import json
import math
import struct

import msgspec
import pytest
from PIL import Image as PILImage

from eaog.graphs.robot import shipped_robot
from eaog.graphs.task import load_task
from eaog.protocol import codec
from eaog.protocol.messages import (
    CompressedImage,
    FailureReason,
    JointGoal,
    ObjectState,
    Outcome,
    PlannerStatus,
    PlanRequest,
    PlanResult,
    Pose,
    RingShape,
    SceneEntity,
    SceneUpdate,
    Stamp,
    Trajectory,
    Vec3,
)
from eaog.services.pr2.model import RobotBody, connect
from eaog.services.viewer.draw import (
    Kinematics,
    NetworkView,
    motion_entity,
    network_image,
    objects_update,
    ring_stl,
    robot_model,
    robot_visuals,
    undrawable,
)
from tests.foxglove import problems

PR2_MODEL = shipped_robot("pr2")
STAMP = Stamp(1797350000, 5)


def _valid(message: msgspec.Struct) -> dict[str, object]:
    data = json.loads(codec.encode(message))
    found = problems(codec.schema_name(type(message)), data)
    assert not found, found[:5]
    return data


@pytest.fixture(scope="module")
def kinematics() -> Kinematics:
    return Kinematics(PR2_MODEL)


def test_the_robot_is_every_visual_of_the_urdf_in_its_link_frame() -> None:
    model = _valid(robot_model(STAMP, PR2_MODEL))
    entities = model["entities"]
    meshes = [v for v in robot_visuals(PR2_MODEL) if v.mesh is not None]
    assert len(meshes) > 30 and all(v.mesh.is_file() for v in meshes)
    assert {e["frame_id"] for e in entities} == {v.link for v in robot_visuals(PR2_MODEL)}
    models = [m for e in entities for m in e["models"]]
    assert len(models) == len(meshes)
    assert all(m["media_type"] == "model/stl" and m["data"] for m in models)


def test_link_frames_follow_the_joints_as_pybullet_has_them(kinematics: Kinematics) -> None:
    reference = RobotBody(connect(), PR2_MODEL, self_collision=False)
    q = [0.3, 0.2, -0.5, -1.2, 0.4, -0.6, 1.0]
    reference.set_arm("right_arm", q)
    reference.set_base((0.4, -0.2, 0.5))
    names = [*reference.arm_joint_names("right_arm"), "base_x", "base_y", "base_yaw"]
    kinematics.set(names, [*q, 0.4, -0.2, 0.5])
    data = _valid(kinematics.transforms(STAMP))
    frames = {t["child_frame_id"]: t for t in data["transforms"]}
    assert set(kinematics.links) <= set(frames)
    tool = frames["r_gripper_palm_link"]["translation"]
    expected, _ = reference.link_pose(reference.link["r_gripper_palm_link"])
    assert math.dist((tool["x"], tool["y"], tool["z"]), expected) < 1e-9
    kinematics.set(names, [*PR2_MODEL.arm("right_arm").home, 0.0, 0.0, 0.0])


def test_objects_are_solids_where_believed_and_wireframes_where_they_are() -> None:
    task = load_task("hanoi", {"disks": 3})
    objects = list(task.scene.objects)
    belief = _valid(objects_update(STAMP, objects, truth=False))
    truth = _valid(objects_update(STAMP, objects, truth=True))
    assert belief["deletions"][0]["type"] == 1  # the topic's entities are replaced
    assert len(belief["entities"]) == len(truth["entities"]) == len(objects)
    rings = [e for e in belief["entities"] if e["models"]]
    assert len(rings) == 3 and all(e["texts"] for e in belief["entities"])
    assert all(e["lines"] and not e["models"] and not e["cubes"]
               for e in truth["entities"])


def test_a_ring_mesh_is_a_closed_tube_between_its_radii() -> None:
    inner, outer, thickness, n = 0.075, 0.105, 0.03, 48
    data = ring_stl(inner, outer, thickness, n)
    (count,) = struct.unpack_from("<I", data, 80)
    assert count == 8 * n and len(data) == 84 + 50 * count
    edges: dict[tuple[tuple[float, ...], tuple[float, ...]], int] = {}
    for k in range(count):
        values = struct.unpack_from("<12f", data, 84 + 50 * k)
        vertices = [tuple(round(v, 5) for v in values[3 + 3 * i: 6 + 3 * i]) for i in range(3)]
        for x, y, z in vertices:
            assert inner - 1e-5 <= math.hypot(x, y) <= outer + 1e-5
            assert abs(z) <= thickness / 2 + 1e-6
        for a, b in ((0, 1), (1, 2), (2, 0)):
            edge = tuple(sorted((vertices[a], vertices[b])))
            edges[edge] = edges.get(edge, 0) + 1  # type: ignore[index]
    assert set(edges.values()) == {2}  # every edge shared by two triangles: closed


def test_a_planned_motion_is_the_grippers_path_and_a_failure_a_red_reason(
        kinematics: Kinematics) -> None:
    start, goal = list(PR2_MODEL.arm("right_arm").home), [0.2, 0.1, -0.4, -1.0, 0.2, -0.5, 0.3]
    request = PlanRequest("h-1/a0/c0/m0#00ff", "right_arm", start, JointGoal(goal))
    names = RobotBody(connect(), PR2_MODEL, self_collision=False).arm_joint_names("right_arm")
    ok = PlanResult(request.request_id, "right_arm", Outcome.SUCCEEDED,
                    trajectory=Trajectory(names, [start, goal]))
    entity = _valid(_update(motion_entity(STAMP, request, ok, kinematics)))["entities"][0]
    assert entity["id"] == "motion/right_arm/h-1/a0/c0/m0" and len(entity["lines"]) == 1
    assert len(entity["lines"][0]["points"]) == 2 and not entity["texts"]
    failed = PlanResult(request.request_id, "right_arm", Outcome.INFEASIBLE,
                        FailureReason.NO_PATH, detail="no path within 5 s")
    entity = msgspec.json.decode(codec.encode(motion_entity(STAMP, request, failed,
                                                            kinematics)))
    assert not entity["lines"] and entity["spheres"][0]["color"]["r"] > 0.9
    assert entity["texts"][0]["text"] == "right_arm: no_path (no path within 5 s)"
    assert kinematics.arm("right_arm") == pytest.approx(start)  # left as it was


def test_a_forged_plan_request_is_not_drawn() -> None:
    """What only a forged request holds (well-formed: the wire lets it through) is refused
    before it reaches pybullet: an agent the robot has not, configurations of the wrong
    length (the hostile tester's made 17 pybullet errors in the viewer)."""
    start, goal = list(PR2_MODEL.arm("right_arm").home), [0.2, 0.1, -0.4, -1.0, 0.2, -0.5, 0.3]
    ok = PlanResult("r", "right_arm", Outcome.SUCCEEDED)
    assert undrawable(PlanRequest("r", "right_arm", start, JointGoal(goal)), ok, PR2_MODEL) is None
    forged = [PlanRequest("r", "tentacle", start, JointGoal(goal)),
              PlanRequest("r", "right_arm", start[:3], JointGoal(goal)),
              PlanRequest("r", "right_arm", start, JointGoal([])),
              PlanRequest("r", "base", [0.0, 0.0], JointGoal([1.0, 0.0, 0.0]))]
    for request in forged:
        assert undrawable(request, ok, PR2_MODEL) is not None, request
    long = PlanResult("r", "right_arm", Outcome.SUCCEEDED,
                      trajectory=Trajectory(["a"], [start, [0.0] * 200]))
    assert undrawable(PlanRequest("r", "right_arm", start, JointGoal(goal)), long, PR2_MODEL)


def _update(entity: SceneEntity) -> SceneUpdate:
    return SceneUpdate(deletions=[], entities=[entity])


def test_the_network_image_is_a_png_of_every_graph_tried() -> None:
    view = NetworkView()
    for graph, arc, outcome in [(0, "pick_right", Outcome.SUCCEEDED),
                                (0, "place_right", Outcome.INFEASIBLE),
                                (1, "handover_right_to_left", Outcome.SUCCEEDED)]:
        view.add(PlannerStatus(stamp=STAMP, mission="m", depth=graph + 1, graph_index=graph,
                               hyperarc=arc, outcome=outcome))
    assert view.graphs == {0: [("pick_right", "succeeded", False),
                               ("place_right", "infeasible", False)],
                           1: [("handover_right_to_left", "succeeded", False)]}
    image = _valid(network_image(STAMP, view))
    assert image["format"] == "png"
    png = msgspec.json.decode(codec.encode(network_image(STAMP, view)), type=dict)
    assert png["frame_id"] == "network"
    assert (90, 190, 230) not in _colours(network_image(STAMP, view))


def _colours(image: CompressedImage) -> set[tuple[int, int, int]]:
    with PILImage.open(io.BytesIO(image.data)) as png:
        rgb = png.convert("RGB")
        return {rgb.getpixel((x, y)) for x in range(rgb.width)
                for y in range(rgb.height)}


def test_the_network_image_marks_hyper_arcs_that_ran_at_the_same_time() -> None:
    view = NetworkView()
    for arc, beside in [("sort/a1/right_arm", ["sort/b1/left_arm"]),
                        ("sort/b1/left_arm", ["sort/a1/right_arm"]), ("done", [])]:
        view.add(PlannerStatus(stamp=STAMP, mission="m", depth=1, graph_index=0, hyperarc=arc,
                               outcome=Outcome.SUCCEEDED, alongside=beside))
    assert [t for *_, t in view.graphs[0]] == [True, True, False]
    assert (90, 190, 230) in _colours(network_image(STAMP, view))


def test_an_object_without_a_shape_is_its_box() -> None:
    obj = ObjectState("crate", "box", Pose(Vec3(1, 2, 0.5)), Vec3(0.2, 0.3, 0.4))
    entity = _valid(objects_update(STAMP, [obj], truth=False))["entities"][0]
    assert entity["cubes"][0]["size"] == {"x": 0.2, "y": 0.3, "z": 0.4}
    ring = ObjectState("d1", "disk", Pose(Vec3(0, 0, 0)), Vec3(0.2, 0.2, 0.03),
                       shape=RingShape(0.075, 0.1, 0.03))
    assert _valid(objects_update(STAMP, [ring], truth=True))["entities"][0]["lines"]
