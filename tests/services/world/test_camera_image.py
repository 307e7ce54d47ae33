"""A camera frame on the wire: three PNGs that give back the frame the robot took (colour and
segmentation exactly, depth to a twentieth of a millimetre), a tenth of the raw size, and a
clear error for anything that is not such a frame."""

from __future__ import annotations

import io
from collections.abc import Iterator

import msgspec
import numpy as np
import pytest
from PIL import Image

from eaog.graphs.robot import shipped_robot
from eaog.protocol import codec
from eaog.protocol.messages import CameraImage, Stamp
from eaog.services.pr2.camera import DEPTH_UNIT_M, CameraFrame, frame_to_image, image_to_frame
from eaog.services.pr2.scene import HanoiLayout, hanoi_objects
from eaog.services.world.sim import RobotSim

PR2_MODEL = shipped_robot("pr2")


@pytest.fixture(scope="module")
def frame() -> Iterator[CameraFrame]:
    layout = HanoiLayout(3)
    with RobotSim(layout, hanoi_objects(layout), model=PR2_MODEL) as sim:
        yield sim.camera_frame()


def test_a_frame_comes_back_as_it_was_taken(frame: CameraFrame) -> None:
    image = frame_to_image(frame, "c1", Stamp(1, 2))
    back = image_to_frame(codec.decode(codec.encode(image), CameraImage))
    assert np.array_equal(back.rgb, frame.rgb)
    assert np.array_equal(back.segmentation, frame.segmentation)
    assert np.max(np.abs(back.depth - frame.depth)) <= DEPTH_UNIT_M / 2 + 1e-6
    assert back.labels == frame.labels and np.array_equal(back.view, frame.view)
    raw = frame.rgb.nbytes + 4 * frame.depth.size + 4 * frame.segmentation.size
    assert len(codec.encode(image)) < raw / 4  # base64 JSON of the raw arrays was 4/3 raw


def png(pixels: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="PNG")
    return out.getvalue()


@pytest.mark.parametrize(("change", "message"), [
    ({"depth": b"not a png"}, "depth is not a PNG"),
    ({"rgb": png(np.zeros((10, 10), np.uint16))}, "rgb: is I;16 10x10"),
    ({"segmentation": png(np.zeros((240, 320, 3), np.uint8))},
     "segmentation: is RGB 320x240"),
    ({"width": 100_000}, "100000x240 pixels is not a frame"),
    ({"view": [0.0] * 3}, "view and projection need 16"),
])
def test_a_frame_that_is_not_one_is_refused(frame: CameraFrame, change: dict[str, object],
                                            message: str) -> None:
    image = msgspec.structs.replace(frame_to_image(frame, "c2", Stamp(1)), **change)
    with pytest.raises(ValueError, match=message):
        image_to_frame(image)
