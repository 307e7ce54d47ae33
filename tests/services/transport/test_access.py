"""Authentication and access control: a real router with an access folder, real sessions.

Each attack of the issue is tried as an attacker would try it: without credentials, with a
wrong password, and with a service's own credentials on a key it does not own."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from eaog.protocol import codec, keys
from eaog.protocol import messages as m
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig
from eaog.services.transport.access import (
    AccessError,
    AccessFolder,
    access_control,
    grants,
    joining,
    link_grants,
    read_credentials,
)
from eaog.services.transport.config import to_zenoh
from eaog.services.transport.node import CallPolicy
from tests.support import RouterProcess, start_router

IDENTITIES = ("robot_pr2", "perception", "tmp_interface", "task_planner", "recorder",
              keys.OPERATOR, "motion_planner_pr2_right_arm", "viewer", "world")
SHORT = CallPolicy(deadline_s=1.5, retries=0)


# --- grants from the key table (no network) --------------------------------------------------


def test_the_robot_is_moved_by_the_tmp_interface_only() -> None:
    execute = "eaog/robot/*/*/execute/req"
    movers = [i for i in (*IDENTITIES, "knowledge_base", "device_heater", keys.SUPERVISOR)
              if execute in grants(i).publish]
    assert movers == ["tmp_interface"]


def test_a_driver_moves_and_sees_its_own_robot_in_the_world_only() -> None:
    """The world obeys each robot's driver on that robot's keys alone: robot_pr2 may ask
    the world to move the pr2, never the tiago, and no other service may ask it at all."""
    for key in ("eaog/world/pr2/right_arm/execute/req", "eaog/world/pr2/camera/req",
                "eaog/world/pr2/state/req"):
        askers = [i for i in (*IDENTITIES, "robot_tiago", "knowledge_base")
                  if any(keys.includes(expr, key) for expr in grants(i).publish)]
        assert askers == ["robot_pr2"], (key, askers)
    assert not any(keys.includes(expr, "eaog/world/tiago/arm/execute/req")
                   for expr in grants("robot_pr2").publish)


def test_each_reply_and_topic_has_one_publisher() -> None:
    everyone = (*IDENTITIES, "knowledge_base", "device_heater", "motion_planner_pr2_left_arm")
    for channel in keys.CHANNELS:
        if channel.pattern is keys.Pattern.REQUEST or "{service}" in channel.owner:
            continue
        agent = "heater" if channel.owner.startswith("device") else "right_arm"
        fields = {f: {"agent": agent, "robot": "pr2"}.get(f, "x") for f in channel.fields}
        key = channel.key(**fields)
        publishers = [i for i in everyone
                      if any(keys.includes(expr, key) for expr in grants(i).publish)]
        assert publishers == [channel.owner_of(**fields)], (key, publishers)


def test_an_agent_s_planner_reads_its_own_requests_only() -> None:
    mine = grants("motion_planner_pr2_right_arm")
    assert "eaog/mp/pr2/right_arm/plan/req" in mine.read
    assert not any(keys.includes(expr, "eaog/mp/pr2/left_arm/plan/req") for expr in mine.read)
    assert mine.tokens == ("eaog/alive/motion_planner_pr2_right_arm",)


#: A robot's own host (deploy/profiles/robot.toml): its driver and planners behind its router,
#: which joins the stack's as this link.
LINK = "link_pr2"
BEHIND = ("robot_pr2", "motion_planner_pr2_right_arm")


def test_a_robot_s_link_may_do_what_its_services_may_together_and_no_more() -> None:
    link = link_grants(LINK, BEHIND)
    each = [grants(i) for i in BEHIND]
    assert set(link.publish) == {k for g in each for k in g.publish}
    assert set(link.read) == {k for g in each for k in g.read}
    assert link.tokens == ("eaog/alive/robot_pr2", "eaog/alive/motion_planner_pr2_right_arm")
    # Not the TMP Interface's answers, nor another robot's or planner's requests.
    for key in ("eaog/tmpi/action/rep", "eaog/robot/pr2/right_arm/execute/req",
                "eaog/mp/pr2/left_arm/plan/req"):
        assert not any(keys.includes(expr, key) for expr in link.publish), key
    acl = access_control([*IDENTITIES, LINK], {LINK: BEHIND})
    policy = next(p for p in acl["policies"] if p["id"] == LINK)
    token_rule = next(r for r in acl["rules"] if r["id"] == f"{LINK}:token")
    assert token_rule["key_exprs"] == list(link.tokens) and f"{LINK}:token" in policy["rules"]


def test_the_acl_denies_by_default_and_names_each_identity() -> None:
    acl = access_control(IDENTITIES)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert [s["usernames"] for s in acl["subjects"]] == [[i] for i in IDENTITIES]
    rule_ids = {r["id"] for r in acl["rules"]}
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= rule_ids
    assert all(r["permission"] == "allow" for r in acl["rules"])
    with pytest.raises(AccessError, match="plain name"):
        access_control(["bad name"])


def test_an_access_folder_is_private(tmp_path: Path) -> None:
    folder = AccessFolder.create(tmp_path / "access", IDENTITIES)
    assert stat.S_IMODE(folder.path.stat().st_mode) == 0o700
    files = [folder.users, folder.acl, *(folder.credentials(i) for i in IDENTITIES)]
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in files)
    robot = read_credentials(folder.credentials("robot_pr2"))
    assert robot.user == "robot_pr2" and len(robot.password) >= 24
    assert robot.password not in repr(robot)
    users = folder.users.read_text().splitlines()
    assert f"robot_pr2:{robot.password}" in users and len(users) == len(IDENTITIES)
    again = AccessFolder.create(tmp_path / "access", IDENTITIES)  # new passwords each start
    assert read_credentials(again.credentials("robot_pr2")).password != robot.password


def test_unsafe_or_malformed_credentials_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "cred"
    path.write_text("robot:secret\n")
    path.chmod(0o644)
    with pytest.raises(AccessError, match="readable by others"):
        read_credentials(path)
    path.chmod(0o600)
    assert read_credentials(path).user == "robot"
    path.write_text("no-colon\n")
    with pytest.raises(AccessError, match="USER:PASSWORD"):
        read_credentials(path)
    with pytest.raises(AccessError, match="no such file"):
        read_credentials(tmp_path / "missing")
    with pytest.raises(ValueError, match="router's settings"):
        TransportConfig(users=str(path))
    with pytest.raises(AccessError, match="no such file"):
        to_zenoh(TransportConfig(credentials=str(tmp_path / "missing")))


# --- a real router ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[RouterProcess,
                                                                       AccessFolder]]:
    folder = AccessFolder.create(tmp_path_factory.mktemp("stack") / "access", IDENTITIES,
                                 links={LINK: BEHIND})
    router = start_router("--users", str(folder.users), "--acl", str(folder.acl))
    try:
        yield router, folder
    finally:
        router.stop()


def _as(secured: tuple[RouterProcess, AccessFolder], identity: str | None) -> TransportConfig:
    router, folder = secured
    return TransportConfig(connect=(router.endpoint,), connect_timeout_ms=3000,
                           credentials=None if identity is None
                           else str(folder.credentials(identity)))


def test_a_session_without_credentials_cannot_connect(secured: tuple[RouterProcess,
                                                                     AccessFolder]) -> None:
    with pytest.raises(ConnectionError, match="no credentials"):
        Node(_as(secured, None), name="intruder")


def test_a_wrong_password_cannot_connect(secured: tuple[RouterProcess, AccessFolder],
                                         tmp_path: Path) -> None:
    forged = tmp_path / "robot_pr2"
    forged.write_text("robot:guessed-password\n")
    forged.chmod(0o600)
    config = msgspec.structs.replace(_as(secured, None), credentials=str(forged))
    with pytest.raises(ConnectionError, match="cannot open"):
        Node(config, name="intruder")


def test_only_the_tmp_interface_moves_the_robot(secured: tuple[RouterProcess,
                                                              AccessFolder]) -> None:
    """Perception's own credentials publishing an execute request: denied by the router,
    the robot never hears it; the TMP Interface's request with the same body is run."""
    executed: list[str] = []

    def execute(request: m.ExecuteRequest) -> m.ExecuteAck:
        executed.append(request.request_id)
        return m.ExecuteAck(request.request_id, m.Outcome.SUCCEEDED)

    body = m.ExecuteRequest(request_id="forged-1", agent="right_arm",
                            trajectory=m.Trajectory(["r_shoulder_pan_joint"], [[-1.45]]))
    with Node(_as(secured, "robot_pr2"), name="robot_pr2") as robot, \
            Node(_as(secured, "perception"), name="intruder") as rogue, \
            Node(_as(secured, "tmp_interface"), name="tmp_interface") as tmpi:
        robot.serve(keys.EXECUTE, execute, robot="pr2", agent="right_arm")
        robot.declare_alive("robot_pr2")
        tmpi.wait_for(["robot_pr2"], 10.0)
        with pytest.raises(DeadlineExceeded):
            rogue.call(keys.EXECUTE, body, robot="pr2", agent="right_arm", policy=SHORT)
        rogue.publish_raw("eaog/robot/pr2/right_arm/execute/req", codec.encode(body), b"forged-1")
        # Key order is kept per publisher, not across two: the TMP Interface's own call
        # succeeding shows the router had delivered what it would deliver by then.
        ack = tmpi.call(keys.EXECUTE, msgspec.structs.replace(body, request_id="tmpi-1"),
                        robot="pr2", agent="right_arm",
                        policy=CallPolicy(deadline_s=10.0, retries=2))
        time.sleep(0.5)
    assert ack.outcome is m.Outcome.SUCCEEDED
    assert executed == ["tmpi-1"]


def test_forged_replies_never_reach_the_caller(secured: tuple[RouterProcess,
                                                              AccessFolder]) -> None:
    """A process that answers action and ground-truth requests before their owners do (the
    issue's forged SUCCESS) is denied both: it cannot read the requests, and its replies are
    not delivered; the callers get the owners' answers."""
    forged: list[str] = []
    with Node(_as(secured, "tmp_interface"), name="tmp_interface") as tmpi, \
            Node(_as(secured, "world"), name="world") as world, \
            Node(_as(secured, "perception"), name="intruder") as rogue, \
            Node(_as(secured, "task_planner"), name="task_planner") as planner, \
            Node(_as(secured, keys.OPERATOR), name="operator") as operator:
        rogue.subscribe(keys.ACTION.requests, lambda r: forged.append(r.request_id))
        rogue.subscribe(keys.TRUTH.requests, lambda r: forged.append(r.request_id),
                        robot="pr2")
        tmpi.serve(keys.ACTION, lambda r: m.ActionResult(r.request_id, m.Outcome.FAILED,
                                                         m.FailureReason.NO_IK))
        world.serve(keys.TRUTH, lambda r: m.GroundTruth(r.request_id, stamp=m.Stamp(0)),
                    robot="pr2")
        tmpi.declare_alive("tmp_interface")
        world.declare_alive("world")
        operator.wait_for(["tmp_interface", "world"], 10.0)
        got: list[m.ActionResult] = []
        caller = threading.Thread(target=lambda: got.append(planner.call(
            keys.ACTION, m.ActionRequest("a-1", 0, "arc", []),
            policy=CallPolicy(deadline_s=10.0, retries=2))))
        caller.start()
        for _ in range(20):  # forge a success while the call waits
            rogue.publish_raw("eaog/tmpi/action/rep",
                              codec.encode(m.ActionResult("a-1", m.Outcome.SUCCEEDED)),
                              b"a-1")
            rogue.publish_raw("eaog/sim/pr2/truth/rep",
                              codec.encode(m.GroundTruth("t-1", stamp=m.Stamp(9))), b"t-1")
            time.sleep(0.01)
        truth = operator.call(keys.TRUTH, m.TruthRequest("t-1"), robot="pr2",
                              policy=CallPolicy(deadline_s=10.0, retries=2))
        caller.join(15.0)
    assert got and got[0].outcome is m.Outcome.FAILED
    assert truth.stamp == m.Stamp(0)
    assert forged == []


def test_a_service_declares_its_own_token_only(secured: tuple[RouterProcess,
                                                             AccessFolder]) -> None:
    with Node(_as(secured, "perception"), name="intruder") as rogue, \
            Node(_as(secured, keys.OPERATOR), name="operator") as operator:
        rogue.declare_alive("robot_pr2")  # pretend the robot is up
        rogue.declare_alive("perception")
        operator.wait_for(["perception"], 10.0)
        with pytest.raises(Exception, match="robot_pr2"):
            operator.wait_for(["robot_pr2"], 1.0)


def test_the_router_refuses_to_start_on_an_unusable_acl(tmp_path: Path) -> None:
    (tmp_path / "users.txt").write_text("a:b\n")
    (tmp_path / "acl.json").write_text("{not json")
    done = subprocess.run([sys.executable, "-m", "eaog.services.transport.router",
                           "--listen", "tcp/127.0.0.1:0", "--users", str(tmp_path / "users.txt"),
                           "--acl", str(tmp_path / "acl.json")],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "RUST_LOG": "off"})
    assert done.returncode == 1
    assert "cannot start" in done.stderr and "acl.json" in done.stderr


# --- TLS between hosts (loopback here) -------------------------------------------------------


def test_a_tls_folder_holds_the_stack_s_ca_and_the_router_s_certificate(tmp_path: Path) -> None:
    folder = AccessFolder.create(tmp_path / "access", IDENTITIES, tls_hosts=["127.0.0.1"])
    made = {folder.ca, folder.router_certificate, folder.router_key}
    assert all(stat.S_IMODE(f.stat().st_mode) == 0o600 for f in made)
    assert not list(folder.path.rglob("ca.key"))  # nothing left to sign another certificate
    shown = subprocess.run(["openssl", "x509", "-in", str(folder.router_certificate), "-noout",
                            "-ext", "subjectAltName"], capture_output=True, text=True,
                           check=True, timeout=30).stdout
    assert "IP Address:127.0.0.1" in shown
    plain = AccessFolder.create(tmp_path / "access", IDENTITIES)  # TLS off: no stale certs
    assert not plain.ca.exists() and not plain.router_key.exists()


def test_over_tls_only_the_stack_s_ca_and_credentials_get_in(tmp_path: Path) -> None:
    folder = AccessFolder.create(tmp_path / "access", IDENTITIES, tls_hosts=["127.0.0.1"])
    other = AccessFolder.create(tmp_path / "other", IDENTITIES, tls_hosts=["127.0.0.1"])
    router = start_tls_router(folder)
    try:
        endpoint = router.endpoint.replace("tcp/", "tls/")
        base = TransportConfig(connect=(endpoint,), connect_timeout_ms=3000)
        with Node(joining(base, folder, "robot_pr2"), name="robot_pr2") as robot, \
                Node(joining(base, folder, keys.OPERATOR), name="operator") as operator:
            robot.declare_alive("robot_pr2")
            operator.wait_for(["robot_pr2"], 10.0)
        with pytest.raises(ConnectionError, match="tls_root_ca"):
            Node(msgspec.structs.replace(base, credentials=str(folder.credentials("robot_pr2"))),
                 name="no-ca")
        wrong_ca = msgspec.structs.replace(joining(base, folder, "robot_pr2"),
                                           tls_root_ca=str(other.ca))
        with pytest.raises(ConnectionError, match="cannot open"):
            Node(wrong_ca, name="wrong-ca")
        plain_tcp = TransportConfig(connect=(router.endpoint,), connect_timeout_ms=2000,
                                    credentials=str(folder.credentials("robot_pr2")))
        with pytest.raises(ConnectionError, match="cannot open"):
            Node(plain_tcp, name="plain-tcp")
    finally:
        router.stop()


def start_tls_router(folder: AccessFolder) -> RouterProcess:
    """A router listening on ``tls/127.0.0.1:PORT`` with the folder's certificate (the
    ``endpoint`` property says ``tcp/``: the same port)."""
    return start_router("--users", str(folder.users), "--acl", str(folder.acl),
                        "--tls-certificate", str(folder.router_certificate),
                        "--tls-key", str(folder.router_key), scheme="tls")


def test_a_robot_s_link_cannot_forge_what_its_services_may_not(
        secured: tuple[RouterProcess, AccessFolder]) -> None:
    """The router of a robot's own host, joined as ``link_pr2``: its robot's token and
    replies get through, the TMP Interface's token and a forged action result do not."""
    with Node(_as(secured, LINK), name="intruder") as link, \
            Node(_as(secured, "task_planner"), name="task_planner") as planner, \
            Node(_as(secured, keys.OPERATOR), name="operator") as operator:
        link.declare_alive("robot_pr2")
        link.declare_alive("tmp_interface")  # pretend the TMP Interface is up
        operator.wait_for(["robot_pr2"], 10.0)
        with pytest.raises(Exception, match="tmp_interface"):
            operator.wait_for(["tmp_interface"], 1.0)
        got: list[object] = []

        def call() -> None:
            try:
                got.append(planner.call(keys.ACTION, m.ActionRequest("l-1", 0, "arc", []),
                                        policy=SHORT))
            except DeadlineExceeded as exc:
                got.append(exc)

        caller = threading.Thread(target=call)
        caller.start()
        for _ in range(20):
            link.publish_raw("eaog/tmpi/action/rep",
                             codec.encode(m.ActionResult("l-1", m.Outcome.SUCCEEDED)), b"l-1")
            time.sleep(0.01)
        caller.join(5.0)
    # No answer at all: the forged one was dropped by the router.
    assert len(got) == 1 and isinstance(got[0], DeadlineExceeded), got
