"""A user's own task, from a folder of theirs: it runs on the stack as the shipped ones do,
and every mistake in its files is refused at the door, by file and line, before anything
starts (docs/own-task.md walks through the same files)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from eaog.deploy.bench.multi import inter_robot_collisions, recorded_acks
from eaog.deploy.cli import parse
from tests.support import free_port

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "pantry"


def _own_task(folder: Path) -> Path:
    """The how-to's task copied into ``folder`` (outside the repository), approved."""
    for name in ("pantry.toml", "pantry.scene.toml"):
        shutil.copy(EXAMPLE / name, folder / name)
    approved = _eaog(folder, "graph", "approve", "pantry.toml", "--by", "a tester")
    assert approved.returncode == 0, approved.stderr
    return folder / "pantry.toml"


def _eaog(cwd: Path, *argv: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eaog.deploy.cli", *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, "EAOG_STATE_DIR": str(cwd / "state")})


def test_a_task_written_in_a_folder_of_its_own_runs_on_the_stack(tmp_path: Path) -> None:
    """Not one the repository ships: its graph and scene reach every service as files of
    that folder, the mission runs to its goal on ground truth, and its recording
    re-decides from the graph it holds (the folder need not be there any more)."""
    _own_task(tmp_path)
    run = _eaog(tmp_path, "run", "./pantry.toml", "--port", str(free_port()),
                "--json", "r.json", "--quiet")
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["task"] == "pantry" and report["params"] == {"cans": 3}
    assert report["success"] and report["final_state_ok"] and report["failure"] is None
    assert len(report["checks"]) == 3 and all(c["ok"] for c in report["checks"])
    assert report["approval"].startswith("approved by a tester")
    assert report["messages"]["sent"] == report["messages"]["recorded"]
    recording = tmp_path / report["recording"]
    moved = tmp_path.parent / f"{tmp_path.name}-elsewhere.mcap"
    shutil.move(recording, moved)
    shutil.rmtree(tmp_path)
    tmp_path.mkdir()
    again = _eaog(tmp_path, "replay", "--redecide", str(moved))
    assert again.returncode == 0, again.stderr
    assert "all match the recording" in again.stdout


#: Mistakes a user makes in the how-to's files: (file, text, replacement, the line reported
#: (the first line holding this text after the change), what the message says).
MUTATIONS = [
    pytest.param("pantry.scene.toml", 'id = "can{c}"', 'id = "tin{c}"', 'task = "pantry"',
                 "the graph's actions name objects the scene does not have: can1, can2, can3",
                 id="an object the graph names is not in the scene"),
    pytest.param("pantry.scene.toml", "tray_y = 0.20", "tray_y = -0.13", 'id = "tray_floor"',
                 "tray_floor overlaps can1 by", id="objects inside each other at the start"),
    pytest.param("pantry.scene.toml", 'box = [0.5, 1.2, "top"]', 'box = [50, 1.2, "top"]',
                 'id = "table"', "table is outside the room", id="a table 50 m wide"),
    pytest.param("pantry.scene.toml", 'id = "tray_floor"', 'id = "table"',
                 'id = "table"\ncategory = "furniture"',
                 "object 'table': another object has this id", id="two objects, one id"),
    pytest.param("pantry.scene.toml", "top = 0.55", "top = 550", 'id = "table"',
                 "table: 0.5 x 1.2 x 550 m is larger than any room holds (100 m across, 5 m "
                 "high)",
                 id="a table 550 m high"),
    pytest.param("pantry.scene.toml", 'task = "pantry"', 'task = "larder"', 'task = "larder"',
                 "the scene's task is 'larder' but its file is pantry.scene.toml",
                 id="a scene named for another task"),
    pytest.param("pantry.toml", 'name = "pantry"', 'name = "stocking"', 'name = "stocking"',
                 "the task is 'stocking' but its file is pantry.toml",
                 id="a graph named other than its file"),
    pytest.param("pantry.scene.toml", "top = 0.55", "top = 1.6", 'id = "can{c}"',
                 "can1: is grasped 1.67 m high where it stands: out of reach (the hand "
                 "reaches 0.35-1.25 m pointing down)", id="a table above the arms' reach"),
    pytest.param("pantry.scene.toml", "can_r = 0.025", "can_r = 0.045", 'id = "can{c}"',
                 "can1: it is 9.0 cm across where the fingers close: wider than the gripper "
                 "opens (9 cm", id="a can wider than the gripper opens"),
    pytest.param("pantry.scene.toml", "mass = 0.4", "mass = 4.0", 'id = "can{c}"',
                 "can1: the graph's actions pick it up, but it weighs 4 kg: more than an arm "
                 "lifts (1.8 kg)", id="a can heavier than the arm lifts"),
    pytest.param("pantry.scene.toml", "mass = 0.4", "mass = -1.0", "mass = -1.0",
                 "can1: a mass is positive (kg), got -1.0", id="a mass below zero"),
    pytest.param("pantry.scene.toml", 'category = "can"', 'category = "furniture"',
                 'id = "can{c}"', "a 'furniture' is fixed furniture",
                 id="furniture to pick up"),
    pytest.param("pantry.toml", 'do = "pick"', 'do = "grab"', "actions = [",
                 "unknown action 'grab' (the TMP Interface grounds the skills pick, place",
                 id="an action no skill grounds"),
]


def _line_of(path: Path, needle: str) -> int:
    text = path.read_text(encoding="utf-8")
    return text[:text.index(needle)].count("\n") + 1


@pytest.mark.parametrize(("file", "old", "new", "reported", "message"), MUTATIONS)
def test_a_mistake_in_the_files_is_refused_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        file: str, old: str, new: str, reported: str, message: str) -> None:
    """``eaog run`` checks the task as ``eaog graph check`` does, and what the robot cannot
    do there, with the run's parameters: exit 2, FILE:LINE, no traceback, nothing started
    (the refusal comes from parsing the command line, before a process or a socket)."""
    graph = _own_task(tmp_path)
    path = tmp_path / file
    text = path.read_text(encoding="utf-8")
    assert old in text
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exited:
        parse(["run", str(graph), "--unapproved"])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert f"{path}:{_line_of(path, reported)}: " in err and message in err, err
    assert "Traceback" not in err and "nothing was started" in err
    assert not (tmp_path / "recordings").exists()


def test_parameters_outside_their_range_and_unapproved_files_are_refused_at_the_door(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    graph = _own_task(tmp_path)
    with pytest.raises(SystemExit) as exited:
        parse(["run", str(graph), "--param", "cans=4"])
    assert exited.value.code == 2
    assert "cans" in capsys.readouterr().err
    graph.write_text(graph.read_text().replace("cost = 2", "cost = 1"))
    with pytest.raises(SystemExit) as exited:
        parse(["run", str(graph)])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert f"{graph} is not approved as it is" in err and "nothing was started" in err


def test_a_second_scene_of_the_task_runs_with_scene_once_approved_with_the_graph(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--scene FILE``: the same graph in another world. The pair is refused until approved
    together; a scene of another task is refused by line; once approved, the mission runs
    in that world (the tray moved left, so the left arm stocks it) and the report names the
    scene it ran by."""
    graph = _own_task(tmp_path)
    text = (tmp_path / "pantry.scene.toml").read_text(encoding="utf-8")
    assert "tray_x = 0.58" in text and "tray_y = 0.20" in text
    left = tmp_path / "left.scene.toml"
    left.write_text(text.replace("tray_x = 0.58", "tray_x = 0.62")
                    .replace("tray_y = 0.20", "tray_y = 0.24"), encoding="utf-8")
    with pytest.raises(SystemExit) as exited:
        parse(["run", str(graph), "--scene", str(left), "--in-process"])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert "its scene (pantry.scene.toml then, left.scene.toml now)" in err, err
    hanoi = Path(__file__).resolve().parents[2] / "graphs" / "hanoi.scene.toml"
    with pytest.raises(SystemExit) as exited:
        parse(["run", str(graph), "--scene", str(hanoi), "--unapproved"])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert f"{hanoi}:" in err and "the scene's task is 'hanoi', not pantry.toml's" in err, err
    approved = _eaog(tmp_path, "graph", "approve", "pantry.toml", "--scene", "left.scene.toml",
                     "--by", "a tester")
    assert approved.returncode == 0, approved.stderr
    run = _eaog(tmp_path, "run", "pantry.toml", "--scene", "left.scene.toml", "--in-process",
                "--json", "r.json", "--quiet")
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["success"] and report["final_state_ok"]
    assert report["scene"] == "left.scene.toml"
    assert report["scene_sha256"] != "" and report["approval"].startswith("approved by")
    by_arm = report["agents"]
    assert by_arm["left_arm"]["motions_executed"] > by_arm["right_arm"]["motions_executed"]


def test_a_pr2_and_a_tiago_share_the_lab_from_a_folder_of_their_own(tmp_path: Path) -> None:
    """A user's two robots of two kinds: the shipped two-robot lab (habitat2) copied into
    their folder, its second PR2 made a TIAGo (one arm; the graph's b_left_arm unbound, so
    its hyper-arcs drop). The mission succeeds on ground truth on the stack, with each
    robot's time under its own name and no execution stopped at the other robot. The look
    at the goal takes in an area through the camera of the robot standing in it: from
    beside the TIAGo, the PR2's camera did not see the samples the TIAGo had set down on
    the experiment bench, and the mission ended unverified."""
    graphs = Path(__file__).resolve().parents[2] / "graphs"
    shutil.copy(graphs / "habitat2.toml", tmp_path / "habitat2.toml")
    two = (graphs / "habitat2.two.scene.toml").read_text(encoding="utf-8")
    b = ('id = "pr2-b"\nmodel = "pr2"',
         'agents = { b_right_arm = "right_arm", b_left_arm = "left_arm", b_base = "base" }')
    assert all(text in two for text in b)
    (tmp_path / "habitat2.scene.toml").write_text(
        two.replace(b[0], 'id = "tiago"\nmodel = "tiago"')
        .replace(b[1], 'agents = { b_right_arm = "arm", b_base = "base" }'), encoding="utf-8")
    approved = _eaog(tmp_path, "graph", "approve", "habitat2.toml", "--by", "a tester")
    assert approved.returncode == 0, approved.stderr
    run = _eaog(tmp_path, "run", "./habitat2.toml", "--param", "samples=2", "--port",
                str(free_port()), "--record", "run.mcap", "--json", "r.json", "--quiet")
    assert run.returncode == 0, run.stderr[-3000:] + run.stdout[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["success"] and report["final_state_ok"], report["failure"]
    assert set(report["time"]["by_robot"]) == {"pr2", "tiago"}
    acks = recorded_acks(tmp_path / "run.mcap")
    assert len(acks) > 20 and inter_robot_collisions(acks, ["pr2", "tiago"]) == 0
