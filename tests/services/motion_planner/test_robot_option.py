"""The motion planner plans for the robot it is told: ``--model ROBOT|FILE`` is its model,
``--agent`` one of that model's agents, ``--robot ID`` the scene's id its keys and identity
carry; the profiles pass each agent's robot."""

from __future__ import annotations

from pathlib import Path

import pytest

from eaog.deploy.profile import DEFAULT_PROFILE, expanded, load_profile
from eaog.services.motion_planner.node import MotionPlannerNodeConfig
from eaog.services.program import UsageError, program
from tests.graphs.test_robot_file import write_stick


def test_robot_and_agent_are_the_robot_files(tmp_path: Path) -> None:
    mp = program("motion_planner")
    mp.check(["--robot", "pr2", "--model", "pr2", "--agent", "left_arm"])
    stick = write_stick(tmp_path)
    mp.check(["--robot", "stick-1", "--model", str(stick), "--agent", "arm"])
    config = MotionPlannerNodeConfig(robot="stick-1", model=str(stick), agent="arm")
    assert config.robot_model().agents == ("arm",)
    assert config.service == "motion_planner_stick-1_arm"
    with pytest.raises(UsageError, match="the stick's agents are arm"):
        mp.check(["--robot", "s", "--model", str(stick), "--agent", "base"])
    with pytest.raises(UsageError, match="the pr2's agents are right_arm, left_arm, base"):
        mp.check(["--robot", "pr2", "--model", "pr2", "--agent", "arm"])
    with pytest.raises(UsageError, match="--model r2d2: no robot named 'r2d2'"):
        mp.check(["--robot", "r2", "--model", "r2d2", "--agent", "arm"])
    with pytest.raises(UsageError, match="not a robot id"):
        mp.check(["--robot", "pr2_b", "--model", "pr2", "--agent", "left_arm"])
    stick.write_text(stick.read_text().replace('tip = "tool"', 'tip = "toool"'))
    with pytest.raises(UsageError, match="no link 'toool'"):
        mp.check(["--robot", "s", "--model", str(stick), "--agent", "arm"])


def test_the_profile_passes_each_agents_robot() -> None:
    profile = expanded(load_profile(DEFAULT_PROFILE), {"task": "habitat",
                                                       "params": "samples=1"})
    planners = {s.name: s.command for s in profile.services
                if s.name.startswith("motion_planner_")}
    assert set(planners) == {"motion_planner_pr2_right_arm", "motion_planner_pr2_left_arm",
                             "motion_planner_pr2_base"}
    for name, command in planners.items():
        assert command[command.index("--robot") + 1] == "pr2"
        assert command[command.index("--model") + 1] == "pr2"
        assert command[command.index("--agent") + 1] == name.removeprefix("motion_planner_pr2_")
    drivers = [s for s in profile.services if s.name.startswith("robot_")]
    assert [(s.name, s.command[s.command.index("--robot") + 1]) for s in drivers] == [
        ("robot_pr2", "pr2")]
