"""Scenes place robots (``[[robot]]``), and a task's arm and base agents are its scene
robot's: every problem at the line it comes from."""

from __future__ import annotations

from pathlib import Path

import pytest

from eaog.graphs.check import check_file
from eaog.graphs.robot import shipped_robot
from eaog.graphs.scene import scene_of
from eaog.graphs.task import load_task
from tests.conftest import GRAPHS
from tests.graphs.test_robot_file import write_stick

_ROBOT = '[[robot]]\nid = "pr2"\nmodel = "pr2"\npose = [0.0, 0.0, 0.0]\n'


def _task(tmp_path: Path, robot: str, graph: str = "hanoi") -> Path:
    """The shipped ``graph`` and its scene in ``tmp_path``, the scene's robot table
    replaced by ``robot``; the scene's path."""
    text = (GRAPHS / f"{graph}.scene.toml").read_text(encoding="utf-8")
    assert _ROBOT in text
    (tmp_path / f"{graph}.toml").write_text((GRAPHS / f"{graph}.toml").read_text())
    path = tmp_path / f"{graph}.scene.toml"
    path.write_text(text.replace(_ROBOT, robot), encoding="utf-8")
    return path


def _line(path: Path, needle: str, nth: int = 0) -> int:
    return [i for i, line in enumerate(path.read_text().splitlines(), 1) if needle in line][nth]


def test_the_shipped_scenes_place_the_pr2_at_the_origin() -> None:
    for task in ("hanoi", "habitat", "tidy"):
        loaded = load_task(task)
        assert loaded.robot.id == "pr2" and loaded.robot.pose == (0.0, 0.0, 0.0)
        assert loaded.robot.model == shipped_robot("pr2") and loaded.model.name == "pr2"


def test_a_scene_without_a_robot_says_what_to_write(tmp_path: Path) -> None:
    path = _task(tmp_path, "")
    problems = [str(d) for d in check_file(path)]
    assert any(p.startswith(f"{path}:{_line(path, '[scene]')}: ") and
               '[[robot]] id = "pr2" model = "pr2"' in p for p in problems), problems
    with pytest.raises(ValueError, match="the scene places no robot"):
        load_task(str(tmp_path / "hanoi.toml"))


@pytest.mark.parametrize(("robot", "needle", "message"), [
    ('[[robot]]\nid = "pr2"\nmodel = "pr3"\n', 'model = "pr3"',
     "robot 'pr2': no robot named 'pr3' (did you mean 'pr2'?)"),
    ('[[robot]]\nid = "arm"\nmodel = "robots/arm.toml"\n', 'model = "robots/arm.toml"',
     "robot 'arm': no robot file 'robots/arm.toml'"),
    (_ROBOT + '\n[[robot]]\nid = "pr2"\nmodel = "pr2"\n', ('id = "pr2"', 1),
     "robot 'pr2': another robot has this id"),
    ('[[robot]]\nid = "pr2"\nmodel = "pr2"\npose = [0, 0]\n', "pose = [0, 0]",
     "a robot's pose is [x, y, yaw], not 2 numbers"),
    ('[[robot]]\nid = "pr2_a"\nmodel = "pr2"\n', 'id = "pr2_a"',
     "robot id 'pr2_a': letters, digits and '-' only"),
])
def test_a_bad_robot_table_is_an_error_at_its_line(tmp_path: Path, robot: str,
                                                    needle: str | tuple[str, int],
                                                    message: str) -> None:
    path = _task(tmp_path, robot)
    problems = [str(d) for d in check_file(path)]
    line = _line(path, *needle) if isinstance(needle, tuple) else _line(path, needle)
    assert any(p.startswith(f"{path}:{line}: ") and message in p for p in problems), problems


def test_a_robot_files_own_problems_are_named_by_the_robot(tmp_path: Path) -> None:
    stick = write_stick(tmp_path)
    stick.write_text(stick.read_text().replace('tip = "tool"', 'tip = "toool"'))
    path = _task(tmp_path, '[[robot]]\nid = "stick"\nmodel = "stick.toml"\n')
    problems = [str(d) for d in check_file(path)]
    line = _line(path, 'model = "stick.toml"')
    assert any(p.startswith(f"{path}:{line}: robot 'stick' (model stick.toml): {stick}:")
               and "no link 'toool'" in p for p in problems), problems


def test_a_graph_agent_the_scene_robot_lacks_is_an_error_at_the_graphs_line(
        tmp_path: Path) -> None:
    write_stick(tmp_path)
    path = _task(tmp_path, '[[robot]]\nid = "stick"\nmodel = "stick.toml"\npose = [0.1, 0, 0]\n')
    scene = scene_of(path, {"disks": 3})
    assert [(r.id, r.model.name, r.pose) for r in scene.robots] == [
        ("stick", "stick", (0.1, 0.0, 0.0))]
    graph = tmp_path / "hanoi.toml"
    problems = [str(d) for d in check_file(path)]
    for agent in ("right_arm", "left_arm"):
        line = _line(graph, f"[agents.{agent}]")
        said = (f"{graph}:{line}: agent {agent!r} (arm): the scene's robot 'stick' (model "
                f"stick) has no arm {agent}; its agents: arm; or bind the graph's agents in the "
                f"scene: [[robot]] agents = {{ {agent} = \"AGENT\" }}")
        assert said in problems, problems
    with pytest.raises(ValueError, match=r"hanoi.toml:\d+: agent 'right_arm'"):
        load_task(str(graph))


def test_a_fixed_robot_has_no_base_agent_for_the_graph(tmp_path: Path) -> None:
    write_stick(tmp_path)
    path = _task(tmp_path, '[[robot]]\nid = "stick"\nmodel = "stick.toml"\n', graph="habitat")
    problems = [str(d) for d in check_file(path)]
    line = _line(tmp_path / "habitat.toml", "[agents.base]")
    assert any(f"habitat.toml:{line}: agent 'base' (base): the scene's robot 'stick'" in p
               for p in problems), problems


def test_a_second_robot_plays_what_the_scene_binds_it_to(tmp_path: Path) -> None:
    """By name, a graph agent is the first robot's that has it: a second PR2 beside the
    first plays nothing (it stands there, an obstacle); bound, it plays its arm's part."""
    path = _task(tmp_path, _ROBOT + '\n[[robot]]\nid = "helper"\nmodel = "pr2"\n'
                 'pose = [0.0, 1.0, 0.0]\n')
    assert [r.id for r in scene_of(path, {"disks": 3}).robots] == ["pr2", "helper"]
    task = load_task(str(tmp_path / "hanoi.toml"))
    assert [r.id for r in task.robots_acting()] == ["pr2"]
    assert check_file(path) == []
    bound = _task(tmp_path, '[[robot]]\nid = "pr2"\nmodel = "pr2"\npose = [0.0, 0.0, 0.0]\n'
                  'agents = { right_arm = "right_arm" }\n\n[[robot]]\nid = "helper"\n'
                  'model = "pr2"\npose = [0.0, 1.0, 0.0]\nagents = { left_arm = "left_arm" }\n')
    task = load_task(str(tmp_path / "hanoi.toml"))
    assert [r.id for r in task.robots_acting()] == ["pr2", "helper"]
    assert task.robot_of("left_arm").id == "helper" and task.robot_agent("left_arm") == "left_arm"
    # Each robot's idle arm is named by its robot: the graph's agent of its name is the
    # other robot's.
    assert [a.agent for a in task.model_of("helper").arms] == ["helper:right_arm", "left_arm"]
    assert [a.agent for a in task.model_of("pr2").arms] == ["right_arm", "pr2:left_arm"]
    # ...but a hand-over is one hyper-arc of both arms: with the arms on two robots, no
    # robot can run it. Said before anything starts, at the second robot's binding.
    line = _line(bound, 'agents = { left_arm = "left_arm" }')
    problems = {str(d) for d in check_file(bound)}
    assert problems and all(p.startswith(
        f"{bound}:{line}: robot helper plays agents of hyper-arcs that other robots' agents "
        "act in too (") and "handover" in p and "bind each hyper-arc's arm and base agents "
        "to one robot" in p for p in problems), problems
    tidy = _task(tmp_path, '[[robot]]\nid = "pr2"\nmodel = "pr2"\npose = [0.0, 0.0, 0.0]\n'
                 'agents = { right_arm = "right_arm" }\n\n[[robot]]\nid = "helper"\n'
                 'model = "pr2"\npose = [1.3, 0.0, 3.1416]\n'
                 'agents = { left_arm = "left_arm" }\n', graph="tidy")
    assert check_file(tidy) == []  # each of tidy's hyper-arcs is one arm's


def test_a_robot_inside_furniture_on_the_floor_is_an_error_at_its_pose(tmp_path: Path) -> None:
    """tidy's table stands on the floor from x 0.45 to 0.95: a PR2 (0.668 m square) at x 0.3
    reaches 0.18 m into it, one at the origin stands clear. The Hanoi table is a top above
    the floor: a base may stand under its edge."""
    path = _task(tmp_path, '[[robot]]\nid = "pr2"\nmodel = "pr2"\npose = [0.3, 0.0, 0.0]\n',
                 graph="tidy")
    line = _line(path, "pose = [0.3, 0.0, 0.0]")
    problems = [str(d) for d in check_file(path)]
    assert f"{path}:{line}: robot pr2 stands inside table: its footprint reaches 184 mm " \
           "into it at the start" in problems, problems
    assert check_file(GRAPHS / "tidy.scene.toml") == []
    hanoi = _task(tmp_path, '[[robot]]\nid = "pr2"\nmodel = "pr2"\npose = [0.2, 0.0, 0.0]\n')
    assert not any("stands inside" in str(d) for d in check_file(hanoi))


def test_two_robots_on_one_spot_are_an_error_at_the_second_ones_pose(tmp_path: Path) -> None:
    """The PR2's footprint is 0.668 m square: a second one 0.5 m beside it, turned, stands
    on it; 0.7 m away it does not."""
    path = _task(tmp_path, _ROBOT + '\n[[robot]]\nid = "helper"\nmodel = "pr2"\n'
                 'pose = [0.5, 0.0, 0.785]\n')
    line = _line(path, "pose = [0.5, 0.0, 0.785]")
    problems = [str(d) for d in check_file(path)]
    assert any(p.startswith(f"{path}:{line}: robot helper stands on robot pr2: their "
                            "footprints overlap by") for p in problems), problems
    apart = _task(tmp_path, _ROBOT + '\n[[robot]]\nid = "helper"\nmodel = "pr2"\n'
                  'pose = [0.0, 0.7, 0.0]\n')
    assert not any("stands on" in str(d) for d in check_file(apart))


# --- the scene's binding of graph agents to the robot's ---------------------------------------


def test_a_one_armed_robot_plays_a_graphs_right_arm_and_its_left_arm_hyper_arcs_go() -> None:
    """The tidy graph (either arm puts each box in the bin) on a robot whose only arm is
    bound to its ``right_arm``: the ``left_arm`` alternatives are left out, and the TMP
    Interface sees the arm under the graph's name."""
    from eaog.graphs.instance import Instantiator
    from eaog.graphs.spec import load
    from eaog.protocol.messages import AgentKind

    task = load_task("tidy", {"boxes": 2}, GRAPHS / "tidy.tiago.scene.toml")
    assert task.binding.bodies == {"right_arm": ("tiago", "arm")}
    assert task.binding.absent == {"left_arm"}
    assert task.agents_of(AgentKind.ARM) == ["right_arm"]
    assert task.robot_agent("right_arm") == "arm" and task.robot_of("right_arm").id == "tiago"
    assert task.model.arm_agents == ("right_arm",)  # the graph's name ...
    assert task.model.arm("right_arm").joints == task.robot.model.arm("arm").joints  # ... its arm
    arcs = Instantiator(load(task.graph), task.binding.absent).instantiate(task.params).arcs
    agents = {a.agent for arc in arcs for a in arc.actions}
    assert agents == {"right_arm"} and len(arcs) == 3  # two boxes by the right arm, the AND
    every = Instantiator(load(task.graph)).instantiate(task.params).arcs
    assert len(every) == 5


@pytest.mark.parametrize(("agents", "message"), [
    ('{ middle_arm = "arm" }', "robot 'tiago': 'middle_arm' is no arm or base agent of the "
     "graph (its: right_arm, left_arm)"),
    ('{ right_arm = "left_arm" }', "robot 'tiago': right_arm = 'left_arm': no arm 'left_arm' "
     "(the tiago's agents: arm, base)"),
    ('{ right_arm = "arm", left_arm = "arm" }', "robot 'tiago': left_arm = 'arm': arm is "
     "right_arm already"),
    ("{}", "the scene's binding gives none of the graph's agents (right_arm, left_arm) a body"),
])
def test_a_bad_binding_is_an_error_at_its_line(tmp_path: Path, agents: str, message: str) -> None:
    text = (GRAPHS / "tidy.tiago.scene.toml").read_text(encoding="utf-8")
    bound = 'agents = { right_arm = "arm" }'
    assert bound in text
    (tmp_path / "tidy.toml").write_text((GRAPHS / "tidy.toml").read_text())
    path = tmp_path / "tidy.scene.toml"
    path.write_text(text.replace(bound, f"agents = {agents}"), encoding="utf-8")
    problems = [str(d) for d in check_file(path)]
    assert any(message in p and (p.startswith(f"{path}:{_line(path, 'agents = ')}: ")
                                 or p.startswith(f"{path}:{_line(path, '[[robot]]')}: "))
               for p in problems), problems
    with pytest.raises(ValueError, match=r"robot|binding"):
        load_task(str(tmp_path / "tidy.toml"))


def test_a_binding_that_leaves_the_goal_out_of_reach_is_refused(tmp_path: Path) -> None:
    """A graph whose boxes only the left arm bins, on a robot that plays its right arm:
    without the left arm's hyper-arcs its root cannot be reached."""
    graph = (GRAPHS / "tidy.toml").read_text().replace(
        'arm = ["right_arm", "left_arm"] }', 'arm = ["left_arm"] }')
    assert 'arm = ["left_arm"] }' in graph
    (tmp_path / "tidy.toml").write_text(graph)
    path = tmp_path / "tidy.scene.toml"
    path.write_text((GRAPHS / "tidy.tiago.scene.toml").read_text())
    problems = [str(d) for d in check_file(path)]
    assert any("without left_arm (the scene's binding gives it no body): " in p
               for p in problems), problems
