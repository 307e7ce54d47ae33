"""The look at the goal (graphs/habitat.scene.toml with three containers, real PR2, real
planners, perception's real service through the simulator's camera): every goal object is
judged on a look that saw it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from eaog.protocol.messages import KbUpdate, VerifyRequest
from tests.support import RobotLink, TaskWorld, task_world


@pytest.fixture(scope="module")
def lab() -> Iterator[TaskWorld]:
    with task_world("habitat", {"samples": 3, "glassware": 1}, seed=1, eyes=True) as world:
        yield world


def test_a_goal_object_the_first_look_missed_is_looked_at_from_in_front_of_it(
        lab: TaskWorld) -> None:
    """Where a recovery left the base, in front of container3 at the workbench, the camera
    sees container2 and container3 only: container1 was "not seen by the looks at the
    goal" and the mission stopped unverified (Habitat (3,2), a 5 cm push, seeds 2 and 6)."""
    lab.sim.robot.set_base((1.05, 0.35, 0.0))  # it holds nothing: no load to carry
    lab.kb.update(KbUpdate("moved", "robot", robots=RobotLink(lab.sim).measured_states()))
    lab.tmpi.look()
    assert lab.tmpi.last_look is not None
    assert "container1" not in lab.tmpi.last_look.seen  # what makes this case

    verdict = lab.tmpi.verify(VerifyRequest("goal"))
    assert verdict.looked_from.count("workbench") == 2, verdict.looked_from
    container1 = [c for c in verdict.checks if c.object == "container1"]
    assert container1 and all(c.ok for c in container1), container1
