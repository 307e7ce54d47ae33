"""The shipped Foxglove layout names only channels the stack has, and every panel it places
is configured."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from eaog.protocol import keys

LAYOUT = Path(__file__).parents[2] / "deploy" / "foxglove" / "eaog-layout.json"


def _panels(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def test_the_layout_opens_3d_image_raw_messages_and_plot_on_the_stacks_topics() -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    panels = _panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    assert {p.split("!")[0] for p in panels} == {"3D", "Image", "RawMessages", "Plot"}
    text = json.dumps(layout["configById"])
    named = set(re.findall(r'"(eaog/[a-z0-9_/]+)', text))
    assert named and all(keys.channel_of(key) for key in named), named
    # The camera's panel shows the shipped tasks' robot (another robot: pick its topic).
    assert keys.CAMERA_IMAGE.key(robot="pr2") in named
    three_d = layout["configById"]["3D!eaog3d"]["topics"]
    assert set(three_d) == {keys.VIEW_ROBOT.template, keys.VIEW_TF.template,
                            keys.VIEW_BELIEF.template, keys.VIEW_TRUTH.template,
                            keys.VIEW_MOTIONS.template}
