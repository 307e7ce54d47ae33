"""``eaog run ... --snapshots FILE.png``: a contact sheet of what the head camera saw after
each executed hyper-arc, like the paper's Figure 3 panels (a)-(l).

The robot publishes every frame it takes on ``eaog/robot/pr2/camera/image``: perception asks for
one after each executed hyper-arc, before the TMP Interface answers the Task Planner. So the
run's client labels each frame with the hyper-arc in flight when it came (failed: the look
after an execution that stopped short), and lays them out in rows of four with a caption.
"""

from __future__ import annotations

import io
import threading
from pathlib import Path

import PIL.Image

from eaog.protocol.messages import ActionRequest, ActionResult, CompressedImage, Outcome

COLUMNS = 4
CAPTION_PX = 18


class Snapshots:
    """Frames and the executed hyper-arcs they follow, collected from subscriber threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._in_flight: dict[str, str] = {}  # action request id -> hyper-arc
        self._current = "start"
        self.frames: list[tuple[str, CompressedImage]] = []

    def add_request(self, request: ActionRequest) -> None:
        with self._lock:
            self._in_flight[request.request_id] = self._current = request.hyperarc

    def add_result(self, result: ActionResult) -> None:
        with self._lock:
            hyperarc = self._in_flight.pop(result.request_id, None)
            if hyperarc is not None and result.outcome is not Outcome.SUCCEEDED:
                self.frames = [(f"{label} (failed)" if label == hyperarc else label, image)
                               for label, image in self.frames]

    def add_image(self, image: CompressedImage) -> None:
        with self._lock:
            self.frames.append((self._current, image))

    def write(self, path: Path) -> int:
        """The sheet as PNG: the last frame after each executed hyper-arc (and the first at
        the start), in order; returns how many panels."""
        from PIL import Image, ImageDraw

        with self._lock:
            panels: list[tuple[str, CompressedImage]] = []
            for label, image in self.frames:
                if panels and panels[-1][0] == label:
                    panels[-1] = (label, image)  # the latest look after the same hyper-arc
                else:
                    panels.append((label, image))
        if not panels:
            raise ValueError("no camera frames were seen during the run")
        frames = [(label, _decoded(image)) for label, image in panels]
        w, h = frames[0][1].size
        rows = (len(panels) + COLUMNS - 1) // COLUMNS
        sheet = Image.new("RGB", (COLUMNS * w, rows * (h + CAPTION_PX)), "white")
        draw = ImageDraw.Draw(sheet)
        for k, (label, frame) in enumerate(frames):
            x, y = (k % COLUMNS) * w, (k // COLUMNS) * (h + CAPTION_PX)
            sheet.paste(frame.resize((w, h)), (x, y + CAPTION_PX))
            draw.text((x + 4, y + 3), f"({chr(ord('a') + k) if k < 26 else k}) {label}",
                      fill="black")
        path.parent.mkdir(parents=True, exist_ok=True)
        sheet.save(path)
        return len(panels)


def _decoded(image: CompressedImage) -> PIL.Image.Image:
    """The frame's picture (a PNG the robot made); ValueError for anything else."""
    from PIL import Image

    if image.format != "png":
        raise ValueError(f"camera image at {image.timestamp}: format {image.format!r}, "
                         "not png")
    with Image.open(io.BytesIO(image.data), formats=["PNG"]) as png:
        return png.convert("RGB")
