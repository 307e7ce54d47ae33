"""The whole stack over TLS (as between two hosts; loopback here): a real mission."""

from __future__ import annotations

import io
import shutil
import threading
import time
from pathlib import Path

import msgspec

from eaog.deploy.mission import run_hanoi
from eaog.deploy.profile import DEFAULT_PROFILE, load_profile
from eaog.deploy.supervisor import Supervisor
from eaog.protocol.keys import OPERATOR
from eaog.services.transport import TransportConfig
from eaog.services.transport.access import joining
from tests.support import free_port

PROFILES = DEFAULT_PROFILE.parent


def test_a_mission_runs_with_every_service_on_tls(tmp_path: Path) -> None:
    base = load_profile(DEFAULT_PROFILE)
    router = msgspec.structs.replace(base.router, listen=(f"tls/127.0.0.1:{free_port()}",),
                                     access=str(tmp_path / "access"))
    run = run_hanoi(1, 0, profile=msgspec.structs.replace(base, router=router),
                    record=tmp_path / "tls.mcap", progress=None)
    assert run.success and run.final_state_ok, run
    assert run.messages is not None and run.messages.sent == run.messages.recorded
    # Named in the profile, the folder is kept for the other hosts' copies, still private.
    assert sorted(p.name for p in (tmp_path / "access").iterdir()) == [
        "acl.json", "ca.pem", "identities", "router.key", "router.pem", "users.txt"]
    assert (tmp_path / "access").stat().st_mode & 0o077 == 0


def test_the_two_host_profiles_run_a_mission_with_a_copied_access_folder(
        tmp_path: Path) -> None:
    """multihost-planner.toml and multihost.toml as shipped, ROUTER_HOST made loopback: the
    planner side makes the folder, the robot side runs on its copy, the operator asks."""
    port = free_port()
    sides = {}
    for name, side in (("multihost-planner", "planner"), ("multihost", "robot")):
        text = (PROFILES / f"{name}.toml").read_text()
        assert 'access = "eaog-access"' in text and "ROUTER_HOST:7447" in text
        path = tmp_path / f"{side}.toml"
        path.write_text(text.replace("ROUTER_HOST:7447", f"127.0.0.1:{port}").replace(
            'access = "eaog-access"', f'access = "{tmp_path / side / "eaog-access"}"'))
        sides[side] = Supervisor(load_profile(path), output=io.StringIO(),
                                 variables={"disks": "1", "record": str(tmp_path / "run.mcap")})
    planner, robot = sides["planner"], sides["robot"]
    failed: list[BaseException] = []

    def start_planner_side() -> None:
        try:
            planner.start()
        except BaseException as exc:  # reported below
            failed.append(exc)

    starting = threading.Thread(target=start_planner_side)
    starting.start()
    try:
        deadline = time.monotonic() + 60
        while not planner.access.users.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        shutil.copytree(planner.access.path, robot.access.path)  # the operator's `scp -rp`
        robot.start()
        starting.join(120)
        assert not failed and not starting.is_alive(), failed
        operator = joining(TransportConfig(connect=(f"tls/127.0.0.1:{port}",)),
                           planner.access, OPERATOR)
        run = run_hanoi(1, 0, connect=f"tls/127.0.0.1:{port}", transport=operator,
                        progress=None)
    finally:
        robot.stop()
        starting.join(120)
        planner.stop()
    assert run.success and run.final_state_ok, run
    assert {s.name for s in run.services} >= {"robot_pr2", "perception", "tmp_interface"}
    assert run.messages is not None and run.messages.sent == run.messages.recorded
