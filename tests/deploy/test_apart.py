"""Robots apart on one machine (``deploy/apart.py``): the stack's host and one per robot,
each a network namespace made for the test, the robots' routers joined to the stack's as
their links. Skipped where network namespaces cannot be made (root is needed)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from eaog.deploy import apart, twohost
from tests.conftest import REPO

TWO = REPO / "graphs" / "habitat2.two.scene.toml"


def _no_namespaces_left() -> bool:
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True,
                            check=True).stdout
    return not any(re.match(r"eaog-(s|r\d+)-", line) for line in listed.splitlines())


@pytest.mark.parametrize(("args", "says"), [
    (["--delay", "pr2-c=0.5"], "the scene has no robot pr2-c (its robots: pr2, pr2-b)"),
    (["--delay", "pr2=9"], "--delay pr2: must be between 0 and"),
    (["--delay", "pr2"], "expected ROBOT=SECONDS"),
    (["--param", "samples=9"], "samples=9 is outside 1..6"),
])
def test_a_bad_delay_or_task_is_refused_before_any_namespace(args: list[str], says: str
                                                             ) -> None:
    done = subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "apart", "habitat2",
                           "--scene", str(TWO), *args], capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 2 and says in done.stderr, done.stderr


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.skipif(twohost.unavailable() is not None, reason=f"{twohost.unavailable()}")
def test_two_robots_each_on_its_own_host_one_behind_a_half_second_link(tmp_path: Path
                                                                        ) -> None:
    """habitat2 with two PR2s, each robot's driver and planners behind a router of its own,
    pr2's link 0.5 s slow each way: the mission succeeds on ground truth, the stack's
    recorder holds every message, and both robots moved."""
    run = apart.mission("habitat2", TWO, {"samples": 1, "glassware": 1}, {"pr2": 0.5},
                        ["pr2", "pr2-b"], tmp_path / "out", log=None)
    assert run.detail == ""
    assert run.success and run.final_state_ok
    assert run.sent == run.recorded > 500
    split = run.report["time"]
    assert isinstance(split, dict)
    assert all(split["by_robot"][r]["executing_s"] > 0 for r in ("pr2", "pr2-b"))
    assert (tmp_path / "out" / "apart.json").exists()
    assert _no_namespaces_left()
