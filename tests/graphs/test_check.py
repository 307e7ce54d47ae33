"""`eaog graph check`: the shipped graphs pass, and each kind of breakage is reported as
FILE:LINE: at the line where it is."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from eaog.graphs.check import check_file
from tests.conftest import GRAPHS

SHIPPED = sorted(GRAPHS.glob("*.toml"))


def test_there_are_shipped_graphs_for_both_benchmarks() -> None:
    assert {p.stem for p in SHIPPED} >= {"hanoi", "habitat"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_graphs_are_valid(path: Path) -> None:
    assert check_file(path) == []


@dataclass(frozen=True)
class Breakage:
    name: str
    file: str
    old: str  # text replaced (must occur in the file)
    new: str  # its replacement; `mark` locates the expected line in the broken file
    mark: str
    message: str  # a fragment the diagnostic must contain
    also: str | None = None  # another acceptable line marker (cycles have two ends)


#: Where a recovery's actions start: problems in them are reported there, as for hyper-arcs.
RECOVERY_ACTIONS = 'actions = [\n    { do = "pick", agent = "{arm}", object = "{object}"'

BREAKAGES = [
    Breakage("toml syntax", "hanoi", "cost = 2\ndoc = \"The right arm presents",
             "cost = = 2\ndoc = \"The right arm presents", "cost = = 2", "TOML syntax"),
    Breakage("unknown field", "hanoi", 'doc = "The right arm lifts disk',
             'colour = "red"\ndoc = "The right arm lifts disk', 'colour = "red"',
             "unknown field `colour`"),
    Breakage("unknown node", "hanoi", 'parent = "moved"\nchildren = ["held_right"]',
             'parent = "moved"\nchildren = ["held_rigth"]', 'children = ["held_rigth"]',
             "unknown node 'held_rigth'"),
    Breakage("unknown agent", "hanoi", '{ do = "pick", agent = "right_arm"',
             '{ do = "pick", agent = "third_arm"', "third_arm", "unknown agent 'third_arm'"),
    Breakage("unknown action", "hanoi", '{ do = "pick", agent = "left_arm"',
             '{ do = "grab", agent = "left_arm"', '"grab"', "unknown action 'grab'"),
    Breakage("wrong action parameters", "hanoi",
             'object = "disk{disk}", at = "rod{dst}" }]\ncost = 1\ndoc = "The right arm lowers',
             'object = "disk{disk}", onto = "rod{dst}" }]\ncost = 1\ndoc = "The right arm lowers',
             "onto =", "place takes object, at"),
    Breakage("agent cannot do the action", "habitat",
             '{ do = "sterilise", agent = "steriliser", object = "sample{s}" }',
             '{ do = "sterilise", agent = "base", object = "sample{s}" }',
             'agent = "base", object = "sample{s}" }', "unknown action 'sterilise' (the TMP"),
    Breakage("a device doing another device's verb", "habitat",
             '{ do = "sterilise", agent = "steriliser", object = "sample{s}" }',
             '{ do = "sterilise", agent = "heater", object = "sample{s}" }',
             'agent = "heater", object = "sample{s}" }',
             "unknown action 'sterilise': device 'heater' does 'incubate'"),
    Breakage("a device without its verb", "habitat",
             'kind = "device"\ndoes = "sterilise"\n', 'kind = "device"\n',
             '[agents.steriliser]', "device 'steriliser' needs `does`"),
    Breakage("a device whose verb is a skill", "habitat", 'does = "incubate"',
             'does = "pick"', 'does = "pick"', "'pick' is not a device's verb"),
    Breakage("a verb on an arm", "habitat",
             'kind = "arm"\n', 'kind = "arm"\ndoes = "sterilise"\n', 'does = "sterilise"',
             "only a device has a verb"),
    Breakage("root unreachable from the leaves", "hanoi", 'id = "free"\nleaf = true',
             'id = "free"', 'id = "free"', "cannot be reached from the leaves"),
    Breakage("dangling node", "hanoi", '[[node]]\nid = "held_right"',
             '[[node]]\nid = "orphan"\nleaf = true\ndoc = "Nothing needs this."\n\n'
             '[[node]]\nid = "held_right"', 'id = "orphan"', "dangling"),
    Breakage("cycle", "hanoi",
             'parent = "held_left"\nchildren = ["free"]\nconsumes = ["free"]',
             'parent = "held_left"\nchildren = ["passed_to_right"]', 'id = "pick_left"',
             "cycle", also='id = "handover_left_to_right"'),
    Breakage("duplicate node id", "hanoi", 'id = "held_left"', 'id = "held_right"',
             'id = "held_right"\ndoc = "The left', "duplicate node id 'held_right'"),
    Breakage("missing comment on a node", "hanoi",
             'id = "passed_to_left"\ndoc = "The left gripper holds disk {disk}, handed over by '
             'the right arm."', 'id = "passed_to_left"', 'id = "passed_to_left"',
             "missing required field `doc`"),
    Breakage("unknown placeholder", "hanoi", 'doc = "Disk {disk} rests on rod {dst}',
             'doc = "Disk {disc} rests on rod {dst}', "{disc}", "unknown placeholder {disc}"),
    Breakage("two roots", "hanoi", 'id = "held_left"\n', 'id = "held_left"\nroot = true\n',
             'id = "held_left"', "exactly one root, found 2", also='id = "moved"'),
    Breakage("wrong value type", "hanoi", 'cost = 2\ndoc = "The left arm presents',
             'cost = "cheap"\ndoc = "The left arm presents', 'cost = "cheap"',
             "Expected `float`"),
    Breakage("parameter default out of range", "hanoi", "default = 3\nmin = 1\nmax = 12",
             "default = 20\nmin = 1\nmax = 12", "default = 20", "outside 1..12"),
    Breakage("consumes a node it does not need", "hanoi",
             'children = ["held_left"]\nconsumes = ["held_left"]\nactions = [{ do = "place"',
             'children = ["held_left"]\nconsumes = ["free"]\nactions = [{ do = "place"',
             'consumes = ["free"]\nactions = [{ do = "place"', "not one of its children"),
    Breakage("unknown agent kind", "habitat", 'kind = "base"', 'kind = "wheels"',
             'kind = "wheels"', "Invalid enum value 'wheels'"),
    Breakage("cost not a number", "tidy", "cost = 2\n", "cost = nan\n", "cost = nan",
             "cost nan is not a finite number"),
    Breakage("empty doc", "tidy", 'doc = "Box {b} is in the bin."', 'doc = ""', 'doc = ""',
             "the doc is empty"),
    Breakage("one hand asked for two things at once", "tidy",
             '    { do = "pick", agent = "{arm}", object = "box{b}", at = "table_spot{b}" },\n',
             '    { do = "pick", agent = "{arm}", object = "box{b}", at = "table_spot{b}" },\n'
             '    { do = "pick", agent = "{arm}", object = "bin", at = "bin" },\n',
             'actions = [\n    { do = "pick", agent = "{arm}", object = "box{b}"',
             "action 2 has right_arm pick bin while it holds box1 (taken earlier in the "
             "hyper-arc): a hand holds one thing at a time"),
    Breakage("a hand setting down what another took", "hanoi",
             '{ do = "take", agent = "left_arm", object = "disk{disk}", from = "right_arm" },',
             '{ do = "take", agent = "left_arm", object = "disk{disk}", from = "right_arm" },\n'
             '    { do = "place", agent = "left_arm", object = "disk9", at = "rod1" },',
             'actions = [\n    { do = "give", agent = "right_arm"',
             "action 3 has left_arm place disk9, but it holds disk"),
    Breakage("recovery with an unknown placeholder", "hanoi",
             'at = "{place}" },\n]\ncost = 2', 'at = "{rod}" },\n]\ncost = 2', RECOVERY_ACTIONS,
             "unknown placeholder {rod}"),
    Breakage("recovery by an unknown agent", "hanoi",
             'foreach = { arm = ["right_arm", "left_arm"] }\ncategory',
             'foreach = { arm = ["right_arm", "tail"] }\ncategory', RECOVERY_ACTIONS,
             "unknown agent 'tail'"),
    Breakage("recovery of no category", "hanoi", 'category = ["disk"]', "category = []",
             "category = []", "names no category"),
    Breakage("recovery that does not touch the object", "hanoi",
             'object = "{object}", at = "{place}" },\n    { do = "place", agent = "{arm}", '
             'object = "{object}"',
             'object = "disk1", at = "{place}" },\n    { do = "place", agent = "{arm}", '
             'object = "disk1"', 'actions = [\n    { do = "pick", agent = "{arm}", '
             'object = "disk1"', "no action names"),
]


def _line_of(text: str, mark: str) -> int:
    index = text.index(mark)
    return text.count("\n", 0, index) + 1


@pytest.mark.parametrize("case", BREAKAGES, ids=lambda c: c.name)
def test_breakage_is_reported_at_its_line(case: Breakage, tmp_path: Path) -> None:
    original = (GRAPHS / f"{case.file}.toml").read_text()
    assert original.count(case.old) >= 1, f"{case.name}: snippet not in {case.file}.toml"
    broken = original.replace(case.old, case.new, 1)
    path = tmp_path / f"{case.file}.toml"
    path.write_text(broken)
    problems = check_file(path)
    assert problems, f"{case.name}: no problem reported"
    first = problems[0]
    lines = {_line_of(broken, case.mark)} | ({_line_of(broken, case.also)} if case.also else set())
    assert case.message in first.message, str(first)
    assert first.line in lines, f"{first} (expected line {sorted(lines)})"
    assert str(first).startswith(f"{path}:{first.line}: ")


def test_at_least_ten_distinct_kinds_of_breakage_are_covered() -> None:
    assert len({c.message for c in BREAKAGES}) >= 10


def test_an_unreadable_file_is_reported(tmp_path: Path) -> None:
    problems = check_file(tmp_path / "missing.toml")
    assert problems and "cannot read" in problems[0].message


def test_a_file_nested_too_deeply_is_reported_not_a_traceback(tmp_path: Path) -> None:
    path = tmp_path / "deep.toml"
    path.write_text("[task]\nname = 'x'\nvalue = " + "[" * 1000 + "]" * 1000 + "\n")
    problems = [str(p) for p in check_file(path)]
    assert problems == [f"{path}:3: TOML nested too deeply"]


def test_a_recovery_of_a_category_the_scene_has_not_is_reported(tmp_path: Path) -> None:
    """A misspelt category would never apply: a push would end the mission instead."""
    graph = (GRAPHS / "tidy.toml").read_text().replace('category = ["box"]',
                                                        'category = ["boxes"]')
    (tmp_path / "tidy.toml").write_text(graph)
    (tmp_path / "tidy.scene.toml").write_text((GRAPHS / "tidy.scene.toml").read_text())
    assert check_file(tmp_path / "tidy.toml") == []  # the graph alone is fine
    problems = [p.message for p in check_file(tmp_path / "tidy.scene.toml")]
    assert problems == ["the graph's recoveries mend categories no object of the scene has: "
                        "boxes (the scene's: box, furniture, table)"]
