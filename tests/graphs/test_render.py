"""`eaog graph render`: AND and OR drawn distinctly, every node and hyper-arc present."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from eaog.graphs.render import RenderError, render, template_instance, to_dot, to_mermaid
from eaog.graphs.spec import load
from tests.conftest import GRAPHS

HANOI = load(GRAPHS / "hanoi.toml")
HABITAT = load(GRAPHS / "habitat.toml")


def test_dot_has_a_junction_per_hyperarc_and_colours_or_alternatives_apart() -> None:
    instance = template_instance(HANOI)
    dot = to_dot(HANOI, instance)
    assert dot.count("shape=point") == len(instance.arcs) == 8
    # Four alternatives lead into `moved`: four different colours on the arrows into it.
    root_id = f"n{[n.name for n in instance.nodes].index('moved')}"
    colours = {line.split('color="')[1].split('"')[0]
               for line in dot.splitlines() if f"-> {root_id} " in line}
    assert len(colours) == 4
    assert "{disk}" in dot  # a staged template is drawn with its stage variables


def test_parameters_change_the_drawn_instance() -> None:
    small = template_instance(HABITAT, {"samples": 1})
    large = template_instance(HABITAT, {"samples": 3})
    assert len(large.nodes) > len(small.nodes)
    assert "sample_on_bench/3" in to_mermaid(HABITAT, large)


def test_mermaid_output_is_a_flowchart(tmp_path: Path) -> None:
    out = render(HABITAT, tmp_path / "habitat.mmd")
    text = out.read_text()
    assert "flowchart BT" in text and text.count("(( ))") == len(template_instance(HABITAT).arcs)


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz is installed by setup.sh")
def test_svg_is_written_by_graphviz(tmp_path: Path) -> None:
    out = render(HANOI, tmp_path / "hanoi.svg")
    svg = out.read_text()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg and "held_right" in svg


def test_unknown_format_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RenderError, match="unknown format 'jpg'"):
        render(HANOI, tmp_path / "x.jpg")
