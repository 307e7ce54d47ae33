"""The two-host case on one machine (``deploy/twohost.py``): the robot's stack and a ground
station, each in a network namespace made for the test, joined by a veth pair through the
delay proxy. Skipped where network namespaces cannot be made (root is needed)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from eaog.deploy import twohost

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(twohost.unavailable() is not None,
                                 reason=f"{twohost.unavailable()}")]


def _no_namespaces_left() -> bool:
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True,
                            check=True).stdout
    return not any(line.startswith(("eaog-r-", "eaog-g-")) for line in listed.splitlines())


def test_a_mission_from_the_ground_across_a_1_s_link(tmp_path: Path) -> None:
    """Only the ground<->robot link is slow: the mission succeeds, the robot's recording
    holds every message sent, and the ground's holds every message of the robot's."""
    run = twohost.mission(1, 0, 1.0, tmp_path / "out", log=None)
    assert run.detail == ""
    assert run.success and run.final_state_ok
    assert run.sent == run.recorded > 100
    assert run.robot_recorded >= run.recorded and run.ground_missing == 0
    assert (tmp_path / "out" / "twohost.json").exists()
    assert _no_namespaces_left()


@pytest.mark.slow
def test_a_30_s_blackout_of_the_link_does_not_stop_the_mission(tmp_path: Path) -> None:
    """The link is down for 30 s (longer than the 20 s lease: the routers drop their
    session) once the first decision is made. The robot's side goes on alone; the ground
    reconnects, the operator's request is answered, and the ground's recorder fetches from
    the robot's publishers what it missed."""
    run = twohost.mission(2, 0, 1.0, tmp_path / "out", blackout_s=30.0, blackout_after=1,
                          log=None)
    assert run.detail == ""
    assert run.success and run.final_state_ok
    assert run.wall_s > 30.0  # the operator waited the blackout out
    assert run.sent == run.recorded
    assert run.ground_missing == 0 and run.ground_recorded >= run.robot_recorded
    assert _no_namespaces_left()
