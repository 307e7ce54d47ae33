"""The mission's graph as a picture the page can show and mark: the graph file's text as the
Task Planner published it (``MissionGraph``), drawn as ``eaog graph render`` draws it
(Graphviz), with the name of each hyper-arc's junction so the page can mark the one being
tried."""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Mapping
from typing import Final

from eaog.graphs.render import template_instance, to_dot
from eaog.graphs.spec import SpecError, loads

#: How long Graphviz may take for one graph (Habitat's draws in well under a second).
_DOT_TIMEOUT_S: Final = 20.0


class GraphPictures:
    """SVGs by graph SHA-256 and parameters, each drawn once."""

    def __init__(self) -> None:
        self._cache: dict[tuple[str, tuple[tuple[str, int], ...]], str | None] = {}

    def svg(self, sha256: str, text: str, params: Mapping[str, int]) -> str | None:
        """The picture, or None when it cannot be drawn (no Graphviz, a graph that does not
        load): the page then lists the hyper-arcs without it."""
        key = (sha256, tuple(sorted(params.items())))
        if key not in self._cache:
            self._cache[key] = _draw(text, params)
        return self._cache[key]


def _draw(text: str, params: Mapping[str, int]) -> str | None:
    dot = shutil.which("dot")
    if dot is None:
        return None
    try:
        loaded = loads(text, "mission graph")
        instance = template_instance(loaded, params)
    except (SpecError, ValueError, KeyError):
        return None
    source = to_dot(loaded, instance)
    # Name each hyper-arc's junction (h0, h1, ...) by the hyper-arc, as an SVG id the page
    # can find: ``arc:NAME``.
    for j, arc in enumerate(instance.arcs):
        source = re.sub(rf"^  h{j} \[", f'  h{j} [id="arc:{_id(arc.name)}", ', source,
                        count=1, flags=re.MULTILINE)
    try:
        done = subprocess.run([dot, "-Tsvg"], input=source, capture_output=True, text=True,
                              timeout=_DOT_TIMEOUT_S, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if done.returncode != 0:
        return None
    svg = done.stdout
    return svg[svg.find("<svg"):] if "<svg" in svg else None


def _id(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.:-]", "_", name)
