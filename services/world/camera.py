"""The simulated head camera: where the head looks, and the RGB-D frames it renders of the
ground-truth world. Apart from the simulator because a frame changes nothing in the world;
the frame's conventions (``CameraFrame``) are in ``services/pr2/camera.py``, shared with
perception, which reads what is rendered here.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pybullet as p

from eaog.graphs.robot import Camera
from eaog.services.pr2.camera import CameraFrame
from eaog.services.pr2.model import RobotBody
from eaog.services.pr2.scene import pose_from


def aim_head(robot: RobotBody) -> None:
    """Turn each camera where the robot file aims it (a head's pan and tilt), where it
    stays."""
    for camera in robot.model.cameras:
        robot.set_joints([robot.joint[name] for name, _ in camera.aim],
                         [value for _, value in camera.aim])


class HeadCamera:
    """The robot's (first) camera in one physics client; ``labels`` names each body id
    that may show in the segmentation (objects by id, robots by their model's name): the
    world's own mapping, so that a robot placed after this one is named too."""

    def __init__(self, client: int, robot: RobotBody, labels: Mapping[int, str],
                 camera: Camera) -> None:
        self.client = client
        self.robot = robot
        self.camera = camera
        self._labels = labels
        self._link = robot.link[camera.link]

    def frame(self) -> CameraFrame:
        """Render the head camera (optical frame: z forward, y down) with the tiny renderer,
        which needs no display and gives the same image in DIRECT and GUI clients."""
        pos, orn = self.robot.link_pose(self._link)
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        eye = np.array(pos)
        view = p.computeViewMatrix(eye.tolist(), (eye + rot[:, 2]).tolist(), (-rot[:, 1]).tolist(),
                                   physicsClientId=self.client)
        camera = self.camera
        proj = p.computeProjectionMatrixFOV(camera.fov_deg, camera.width / camera.height,
                                            camera.near, camera.far, physicsClientId=self.client)
        w, h, rgba, buffer, seg = p.getCameraImage(
            camera.width, camera.height, view, proj, renderer=p.ER_TINY_RENDERER,
            physicsClientId=self.client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        z = np.asarray(buffer, dtype=np.float64).reshape(h, w)
        near, far = camera.near, camera.far
        depth = (far * near / (far - (far - near) * z)).astype(np.float32)
        return CameraFrame(
            rgb=rgb, depth=depth,
            segmentation=np.asarray(seg, dtype=np.int32).reshape(h, w),
            labels=dict(self._labels),
            view=np.array(view, dtype=np.float64).reshape(4, 4, order="F"),
            projection=np.array(proj, dtype=np.float64).reshape(4, 4, order="F"),
            width=int(w), height=int(h), camera_pose=pose_from(pos, orn), camera=camera.link,
            near=near, far=far)
