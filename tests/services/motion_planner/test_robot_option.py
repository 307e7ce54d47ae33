"""The motion planner plans for the robot it is told, in its task's world: ``--robot ID`` is
the scene's robot (its model, its keys' and identity's id), ``--agent`` one of that robot's
agents; the scene's other robots are obstacles. The profiles pass each agent's robot."""

from __future__ import annotations

from pathlib import Path

import pytest

from eaog.deploy.profile import DEFAULT_PROFILE, expanded, load_profile
from eaog.services.motion_planner.node import MotionPlannerNodeConfig
from eaog.services.program import UsageError, program
from tests.conftest import GRAPHS
from tests.graphs.test_robot_file import write_stick


def _stick_task(folder: Path) -> Path:
    """The one-arm Hanoi in ``folder`` on the ``stick`` robot (its file beside the scene)."""
    write_stick(folder)
    (folder / "hanoi_one_arm.toml").write_text((GRAPHS / "hanoi_one_arm.toml").read_text())
    scene = (GRAPHS / "hanoi_one_arm.scene.toml").read_text()
    (folder / "hanoi_one_arm.scene.toml").write_text(
        scene.replace('id = "panda"\nmodel = "panda"', 'id = "stick-1"\nmodel = "stick.toml"'))
    return folder / "hanoi_one_arm.toml"


def test_robot_and_agent_are_the_scenes(tmp_path: Path) -> None:
    mp = program("motion_planner")
    mp.check(["--robot", "pr2", "--agent", "left_arm"])
    task = str(_stick_task(tmp_path))
    mp.check(["--task", task, "--robot", "stick-1", "--agent", "arm"])
    config = MotionPlannerNodeConfig(task=task, robot="stick-1", agent="arm")
    assert config.robot_model().agents == ("arm",) and config.others() == {}
    assert config.service == "motion_planner_stick-1_arm"
    with pytest.raises(UsageError, match="the stick's agents are arm"):
        mp.check(["--task", task, "--robot", "stick-1", "--agent", "base"])
    with pytest.raises(UsageError, match="the pr2's agents are right_arm, left_arm, base"):
        mp.check(["--robot", "pr2", "--agent", "arm"])
    with pytest.raises(UsageError, match=r"robot 'r2'.*places no such"):
        mp.check(["--robot", "r2", "--agent", "arm"])
    with pytest.raises(UsageError, match="not a robot id"):
        mp.check(["--robot", "pr2_b", "--agent", "left_arm"])
    (tmp_path / "broken").mkdir()
    broken = str(_stick_task(tmp_path / "broken"))
    stick = tmp_path / "broken" / "stick.toml"
    stick.write_text(stick.read_text().replace('tip = "tool"', 'tip = "toool"'))
    with pytest.raises(UsageError, match="no link 'toool'"):
        mp.check(["--task", broken, "--robot", "stick-1", "--agent", "arm"])


def test_the_profile_passes_each_agents_robot() -> None:
    profile = expanded(load_profile(DEFAULT_PROFILE), {"task": "habitat",
                                                       "params": "samples=1"})
    planners = {s.name: s.command for s in profile.services
                if s.name.startswith("motion_planner_")}
    assert set(planners) == {"motion_planner_pr2_right_arm", "motion_planner_pr2_left_arm",
                             "motion_planner_pr2_base"}
    for name, command in planners.items():
        assert command[command.index("--robot") + 1] == "pr2"
        assert command[command.index("--task") + 1] == "{task}"  # filled at start
        assert command[command.index("--agent") + 1] == name.removeprefix("motion_planner_pr2_")
    drivers = [s for s in profile.services if s.name.startswith("robot_")]
    assert [(s.name, s.command[s.command.index("--robot") + 1]) for s in drivers] == [
        ("robot_pr2", "pr2")]


def test_the_base_drives_within_the_scenes_room() -> None:
    """The world refuses a drive point outside the scene's room: the base's planner samples
    inside it, not inside its wider default bounds (a drive past the side table of the
    two-robot lab left the 5 m room at y = 2.52 and was refused)."""
    config = MotionPlannerNodeConfig(
        task="habitat2", scene=str(GRAPHS / "habitat2.two.scene.toml"), robot="pr2-b",
        agent="base")
    assert config.base_config().bounds == (-2.5, 2.5, -2.5, 2.5)
    assert config.base.bounds == (-3.0, 3.0, -3.0, 3.0)  # the default, wider
