"""The stack's process list follows the task: one driver per robot of the scene
(``for_robots``), one motion planner per arm and base agent named after its robot
(``for_agents``), and the identities and access control that come with them."""

from __future__ import annotations

import pytest

from eaog.deploy.profile import (
    DEFAULT_PROFILE,
    ProfileError,
    ServiceSpec,
    expanded,
    load_profile,
)
from eaog.protocol import keys
from eaog.services.transport.access import grants
from tests.conftest import REPO


def _services(task: str, params: str) -> dict[str, tuple[str, ...]]:
    profile = expanded(load_profile(DEFAULT_PROFILE), {"task": task, "params": params})
    return {s.name: s.command for s in profile.services}


def test_the_services_of_a_run_come_from_the_scenes_robots_and_the_graphs_agents() -> None:
    pr2 = _services("hanoi", "disks=3")
    assert {"robot_pr2", "motion_planner_pr2_right_arm", "motion_planner_pr2_left_arm"} \
        <= set(pr2)
    panda = _services("hanoi_one_arm", "disks=3")
    assert {n for n in panda if n.startswith(("robot_", "motion_planner_"))} == {
        "robot_panda", "motion_planner_panda_arm"}
    command = panda["motion_planner_panda_arm"]
    assert [command[command.index(o) + 1] for o in ("--robot", "--agent")] == ["panda", "arm"]
    habitat = _services("habitat", "samples=1")
    assert {"robot_pr2", "motion_planner_pr2_base", "device_steriliser"} <= set(habitat)


TWO = {"task": "habitat2", "scene": str(REPO / "graphs" / "habitat2.two.scene.toml"),
       "params": "samples=1,glassware=1"}


def test_a_robot_s_services_may_be_left_to_its_own_host() -> None:
    """``robots``: the stack's host runs no robot's services, admits each robot's router as
    ``link_ROBOT`` for them; a robot's host (deploy/profiles/robot.toml) runs its own only."""
    core = expanded(load_profile(DEFAULT_PROFILE), {**TWO, "robots": "none"})
    names = {s.name for s in core.services}
    assert not {n for n in names if n.startswith(("robot_", "motion_planner_"))}
    assert {"tmp_interface", "knowledge_base", "world", "device_steriliser"} <= names
    assert core.router.links == {
        f"link_{r}": (f"robot_{r}", *(f"motion_planner_{r}_{a}"
                                      for a in ("right_arm", "left_arm", "base")))
        for r in ("pr2", "pr2-b")}
    side = expanded(load_profile(DEFAULT_PROFILE.parent / "robot.toml"), {**TWO, "robots": "pr2-b"})
    assert {s.name for s in side.services} == {
        "robot_pr2-b", "motion_planner_pr2-b_right_arm", "motion_planner_pr2-b_left_arm",
        "motion_planner_pr2-b_base"}
    assert side.router.links == {}  # it filters nothing: the stack's router checks the link
    with pytest.raises(ProfileError, match=r"no robot pr2-c .*pr2, pr2-b"):
        expanded(load_profile(DEFAULT_PROFILE), {**TWO, "robots": "pr2,pr2-c"})


def test_each_robot_s_driver_owns_its_own_keys_only() -> None:
    panda = grants("robot_panda")
    mine = keys.EXECUTE.replies.key(robot="panda", agent="arm")
    theirs = keys.EXECUTE.replies.key(robot="pr2", agent="right_arm")
    assert any(keys.includes(e, mine) for e in panda.publish)
    assert not any(keys.includes(e, theirs) for e in panda.publish)
    assert any(keys.includes(e, keys.EXECUTE.requests.key(robot="panda", agent="arm"))
               for e in panda.read)
    assert not any(keys.includes(e, keys.CAMERA.requests.key(robot="pr2")) for e in panda.read)
    planner = grants("motion_planner_panda_arm")
    assert any(keys.includes(e, keys.PLAN.replies.key(robot="panda", agent="arm"))
               for e in planner.publish)
    assert not any(keys.includes(e, keys.PLAN.replies.key(robot="pr2", agent="arm"))
                   for e in planner.publish)


def test_a_template_service_must_name_what_it_is_made_per() -> None:
    with pytest.raises(ValueError, match=r"needs \{robot\} in its name"):
        ServiceSpec(name="driver", command=("x",), for_robots=True)
    with pytest.raises(ValueError, match=r"needs \{agent\} in its name"):
        ServiceSpec(name="planner_{robot}", command=("x",), for_agents=("arm",))
    with pytest.raises(ValueError, match="for_agents or for_robots, not both"):
        ServiceSpec(name="p_{robot}_{agent}", command=("x",), for_agents=("arm",),
                    for_robots=True)
