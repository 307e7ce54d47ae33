"""The operator console: its model of a mission (samples in any order), its web server's
guards, and the page in a real headless Chromium on a real zenoh router with the stack's
access control, where the test plays the Task Planner."""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from eaog.protocol import codec, keys
from eaog.protocol import messages as m
from eaog.protocol.keys import CallPolicy
from eaog.services.console import node as console_node
from eaog.services.console.state import ConsoleState
from eaog.services.console.web import CSRF_HEADER, ConsoleServer
from eaog.services.transport import DeadlineExceeded, Node, TransportConfig
from eaog.services.transport.access import AccessFolder
from tests.browser import Browser, chromium
from tests.support import RouterProcess, start_router

MISSION = "hanoi3-s0-test"
GRAPH = Path(__file__).resolve().parents[3] / "graphs" / "hanoi.toml"


def _now() -> m.Stamp:
    return m.Stamp.from_ns(time.time_ns())


def _pending(n: int = 1, proposal: str = "handover_right_to_left") -> m.PendingDecision:
    return m.PendingDecision(_now(), MISSION, f"{MISSION}-d{n}", m.DecisionKind.ALTERNATIVE, 0,
                             proposal, "place_right: no_ik (out of reach)", [], 60.0,
                             m.TimeoutPolicy.STOP)


def _request(rid: str, arc: str) -> m.ActionRequest:
    return m.ActionRequest(rid, 0, arc, [m.Action(m.ActionKind.PICK, "right_arm",
                                                  {"object": "disk1", "at": "rodA"})])


def _mission_request() -> m.MissionRequest:
    return m.MissionRequest("run-1/mission", "hanoi", {"disks": 3}, mission=MISSION,
                            budgets=m.Budgets(expansions=2, wall_s=600.0),
                            operator=m.OperatorMode(kinds=[m.DecisionKind.ALTERNATIVE]))


# --- the model (no network) ------------------------------------------------------------------


def test_a_taken_decision_is_never_pending_again_whatever_the_order() -> None:
    state = ConsoleState()
    state.add(_mission_request())
    pending = _pending()
    taken = m.DecisionTaken(_now(), MISSION, pending.decision_id, pending.kind,
                            pending.proposal, m.Verdict.VETO, "operator ada")
    state.add(pending)
    assert [p["decision_id"] for p in state.view()["mission"]["pending"]] == [
        pending.decision_id]
    state.add(taken)
    state.add(pending)  # a re-publication, or a recovered copy, after the verdict
    view = state.view()["mission"]
    assert view["pending"] == []
    assert [t["verdict"] for t in view["taken"]] == ["veto"]
    # The struck-out alternative is listed with who struck it, under its graph.
    assert view["alternatives"] == [{
        "hyperarc": "handover_right_to_left", "outcome": "vetoed", "reason": "vetoed",
        "detail": "operator ada", "graph": 0, "actions": []}]
    assert view["graphs"][0]["vetoed"][0]["hyperarc"] == "handover_right_to_left"


def test_hyper_arcs_are_matched_to_their_mission_and_result_in_any_order() -> None:
    state = ConsoleState(clock=lambda: 1000.0)
    state.add(_mission_request(), 990 * 10**9)
    state.add(m.ActionResult(f"{MISSION}-2", m.Outcome.INFEASIBLE, m.FailureReason.NO_IK,
                             detail="out of reach", motion_planning_s=0.5))
    state.add(_request(f"{MISSION}-1", "pick_right"))
    state.add(_request(f"{MISSION}-2", "place_right"))
    state.add(_request("another-mission-1", "pick_left"))  # not this mission's
    state.add(_request(f"{MISSION}-3", "handover_right_to_left"))
    # A request that comes before its mission's first sample waits for it.
    state.add(_request("late-1", "pick_left"))
    state.add(m.ActionResult("late-1", m.Outcome.SUCCEEDED))
    state.add(m.MissionRequest("run-2/mission", "hanoi", mission="late"))
    assert state.view("late")["mission"]["graphs"][0]["hyperarcs"][0]["outcome"] == "succeeded"
    view = state.view()["mission"]
    arcs = view["graphs"][0]["hyperarcs"]
    assert [(a["hyperarc"], a["outcome"]) for a in arcs] == [
        ("pick_right", "trying"), ("place_right", "infeasible"),
        ("handover_right_to_left", "trying")]
    assert view["trying"]["hyperarc"] == "handover_right_to_left"
    assert [a["reason"] for a in view["alternatives"]] == ["no_ik"]
    budgets = {b["name"]: b for b in view["budgets"]}
    assert budgets["expansions"]["limit"] == 2
    assert budgets["attempts"]["used"] == 3
    assert budgets["motion_planning_s"]["used"] == 0.5
    assert budgets["wall_s"] == {"name": "wall_s", "limit": 600.0, "used": 10.0}


def test_the_limits_are_the_request_s_over_the_graph_s() -> None:
    state = ConsoleState()
    state.add(_mission_request())  # expansions=2, wall_s=600
    # The graph's own [task.budgets]: the request overrides expansions, keeps attempts.
    text = GRAPH.read_text().replace("[parameters.disks]", "[task.budgets]\nexpansions = 5\n"
                                     "attempts = 40\n\n[parameters.disks]", 1)
    state.add(m.MissionGraph(_now(), MISSION, "hanoi", "graphs/hanoi.toml", "0" * 64, text,
                             "approved", True))
    budgets = {b["name"]: b["limit"] for b in state.view()["mission"]["budgets"]}
    assert budgets["expansions"] == 2 and budgets["attempts"] == 40
    assert budgets["wall_s"] == 600.0 and budgets["actions"] is None


def test_the_result_ends_the_mission_and_its_pending_decisions() -> None:
    state = ConsoleState()
    state.add(_mission_request())
    state.add(_pending())
    report = m.MissionReport(task="hanoi", parameters={"disks": 3}, success=False, depth=1,
                             actions_executed=1, attempts=2, task_planning_s=0.0,
                             expansion_s=0.0, search_s=0.0, wall_s=3.0,
                             stopped=m.SafeStop("operator", "operator ada said stop"),
                             message="stopped safely: operator ada said stop")
    state.add(m.MissionResult("run-1/mission", m.Outcome.FAILED, report))
    view = state.view()["mission"]
    assert view["state"] == "stopped" and view["pending"] == []
    assert view["result"]["stopped"]["cause"] == "operator"


# --- the web server's guards -----------------------------------------------------------------


@pytest.fixture
def server() -> Iterator[tuple[ConsoleServer, list[tuple[str, str, m.Verdict, str]]]]:
    sent: list[tuple[str, str, m.Verdict, str]] = []

    def decide(mission: str, decision: str, verdict: m.Verdict, note: str) -> m.DecisionAck:
        sent.append((mission, decision, verdict, note))
        return m.DecisionAck("x", True, "taken")

    console = ConsoleServer(0, lambda mission: {"mission": None}, decide, lambda _: None)
    console.start()
    try:
        yield console, sent
    finally:
        console.close()


def _login_key(login_file: Path) -> str:
    found = re.search(r'name="key" value="([^"]+)"', login_file.read_text(encoding="utf-8"))
    assert found is not None
    return found.group(1)


def _sign_in(port: int, login_file: Path, key: str | None = None
             ) -> tuple[int, str | None]:
    """What the login page's form does: post the key; the status and the session cookie."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    connection.request("POST", "/login", f"key={key or _login_key(login_file)}",
                       {"Host": f"127.0.0.1:{port}", "Origin": "null",
                        "Content-Type": "application/x-www-form-urlencoded"})
    answer = connection.getresponse()
    answer.read()
    cookie = answer.getheader("Set-Cookie")
    connection.close()
    return answer.status, None if cookie is None else cookie.split(";", 1)[0]


def _http(console: ConsoleServer, method: str, path: str, body: Any = None,
          headers: dict[str, str] | None = None, signed_in: bool = True) -> tuple[int, bytes]:
    cookie = None
    if signed_in:
        assert console.login_file is not None
        cookie = _sign_in(console.port, console.login_file)[1]
    connection = http.client.HTTPConnection("127.0.0.1", console.port, timeout=10)
    data = None if body is None else json.dumps(body).encode()
    wanted = {"Host": f"127.0.0.1:{console.port}", "Content-Type": "application/json",
              CSRF_HEADER: "1", "Cookie": cookie or "", **(headers or {})}
    connection.request(method, path, data, {k: v for k, v in wanted.items() if v})
    answer = connection.getresponse()
    status, payload = answer.status, answer.read()
    connection.close()
    return status, payload


def test_the_console_binds_loopback_and_answers_its_own_name_only(
        server: tuple[ConsoleServer, list[Any]]) -> None:
    console, _ = server
    assert console._http.server_address[0] == "127.0.0.1"
    status, page = _http(console, "GET", "/")
    assert status == 200 and b"eaog operator console" in page
    # A page of another site whose name was rebound to 127.0.0.1 names its own host.
    assert _http(console, "GET", "/api/state", headers={"Host": "evil.example:80"})[0] == 421
    assert _http(console, "GET", "/", headers={"Host": f"10.0.0.1:{console.port}"})[0] == 421


def test_only_the_key_in_the_users_own_login_page_signs_in(
        server: tuple[ConsoleServer, list[Any]]) -> None:
    """The key is in a 0600 file of a 0700 folder and nowhere else: not in the page, not in
    the URL; without the session it gives, no state, no graph, no page, no verdict."""
    console, sent = server
    login = console.login_file
    assert login is not None and login.stat().st_mode & 0o777 == 0o600
    assert login.parent.stat().st_mode & 0o777 == 0o700
    key = _login_key(login)
    for path in ("/", "/api/state", "/api/graph.svg"):
        status, body = _http(console, "GET", path, signed_in=False)
        assert status == 401 and key.encode() not in body, path
    assert _http(console, "POST", "/api/decide", {"mission": MISSION, "decision_id": "d1",
                                                   "verdict": "stop"}, signed_in=False)[0] == 401
    assert _sign_in(console.port, login, "guess") == (403, None)
    status, cookie = _sign_in(console.port, login)
    assert status == 303 and cookie is not None and key not in cookie
    page = _http(console, "GET", "/")[1]
    assert key.encode() not in page and sent == []


def test_a_verdict_needs_the_session_json_the_header_and_no_foreign_origin(
        server: tuple[ConsoleServer, list[Any]]) -> None:
    console, sent = server
    verdict = {"mission": MISSION, "decision_id": "d1", "verdict": "veto"}
    assert _http(console, "POST", "/api/decide", verdict, signed_in=False)[0] == 401
    assert _http(console, "POST", "/api/decide", verdict, {CSRF_HEADER: ""})[0] == 403
    assert _http(console, "POST", "/api/decide", verdict,
                 {"Origin": "http://evil.example"})[0] == 403
    assert _http(console, "POST", "/api/decide", verdict,
                 {"Content-Type": "text/plain"})[0] == 415
    assert _http(console, "POST", "/api/decide", {**verdict, "verdict": "maybe"})[0] == 400
    assert sent == []
    status, body = _http(console, "POST", "/api/decide", verdict,
                         {"Origin": f"http://127.0.0.1:{console.port}"})
    assert status == 200 and json.loads(body) == {"accepted": True, "detail": "taken"}
    assert sent == [(MISSION, "d1", m.Verdict.VETO, "")]


# --- on a real router, with the stack's access control ---------------------------------------


IDENTITIES = (keys.CONSOLE, "task_planner", "tmp_interface", keys.OPERATOR)


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[RouterProcess,
                                                                       AccessFolder]]:
    folder = AccessFolder.create(tmp_path_factory.mktemp("stack") / "access", IDENTITIES)
    router = start_router("--users", str(folder.users), "--acl", str(folder.acl))
    try:
        yield router, folder
    finally:
        router.stop()


def _as(secured: tuple[RouterProcess, AccessFolder], identity: str) -> TransportConfig:
    router, folder = secured
    return TransportConfig(connect=(router.endpoint,), connect_timeout_ms=5000,
                           credentials=str(folder.credentials(identity)))


class FakePlanner:
    """The test's Task Planner: serves DECIDE as the contract says and publishes what the
    real one publishes, with the task planner's credentials."""

    def __init__(self, config: TransportConfig, tmpi: TransportConfig) -> None:
        self.node = Node(config, name="fake-task-planner")
        self.tmpi = Node(tmpi, name="fake-tmp-interface")
        self.operator_node: Node | None = None
        self.decisions: list[m.OperatorDecision] = []
        self.pending: dict[str, m.PendingDecision] = {}
        self.node.serve(keys.DECIDE, self._decide)

    def _decide(self, decision: m.OperatorDecision) -> m.DecisionAck:
        pending = self.pending.pop(decision.decision_id, None)
        if pending is None:
            return m.DecisionAck(decision.request_id, False,
                                 f"no pending decision {decision.decision_id}")
        self.decisions.append(decision)
        self.node.publish(keys.DECISION_TAKEN, m.DecisionTaken(
            _now(), decision.mission, decision.decision_id, pending.kind, pending.proposal,
            decision.verdict, f"operator {decision.by}"))
        return m.DecisionAck(decision.request_id, True)

    def start_mission(self) -> None:
        self.node.publish(keys.MISSION_GRAPH, m.MissionGraph(
            _now(), MISSION, "hanoi", "graphs/hanoi.toml", "0" * 64, GRAPH.read_text(),
            "approved by Ada Lovelace", True))
        for rid, arc, outcome in ((f"{MISSION}-1", "pick_right", m.Outcome.SUCCEEDED),
                                  (f"{MISSION}-2", "place_right", m.Outcome.INFEASIBLE)):
            self.node.publish_raw(keys.ACTION.requests.key(), codec.encode(_request(rid, arc)),
                                  rid.encode())
            reason = m.FailureReason.NO_IK if outcome is m.Outcome.INFEASIBLE \
                else m.FailureReason.NONE
            self.tmpi.publish_raw(keys.ACTION.replies.key(), codec.encode(m.ActionResult(
                rid, outcome, reason, detail="out of reach" if reason.value != "none" else "",
                motion_planning_s=0.3)), rid.encode())
            self.node.publish(keys.PLANNER_STATUS, m.PlannerStatus(
                _now(), MISSION, 1, 0, arc, outcome, actions_executed=1, reason=reason))

    def ask(self, decision: m.PendingDecision) -> None:
        self.pending[decision.decision_id] = decision
        self.node.publish(keys.PENDING_DECISION, decision)

    def close(self) -> None:
        self.tmpi.close()
        self.node.close()


@pytest.fixture
def stack(secured: tuple[RouterProcess, AccessFolder]) -> Iterator[tuple[Any, FakePlanner,
                                                                        Node]]:
    """The console service as the stack runs it (its program, its own identity), the test's
    planner, and an operator node that sends the mission request."""
    started: list[_Url] = []
    stop = threading.Event()
    _, body = console_node.PROGRAM.prepare(["--operator", "ada"],
                                                _as(secured, keys.CONSOLE), announce=False)
    thread = threading.Thread(target=body, args=(stop,), daemon=True)
    planner = FakePlanner(_as(secured, "task_planner"), _as(secured, "tmp_interface"))
    operator = Node(_as(secured, keys.OPERATOR), name="eaog-run")
    try:
        # The console's ready callback is the server; the program hands it to no one here,
        # so wait for its token and read its URL from its stats.
        thread.start()
        operator.wait_for([keys.CONSOLE], 30.0)
        stats = operator.call(keys.STATS, m.StatsRequest("t/stats"), service=keys.CONSOLE)
        started.append(_Url(stats.detail))
        yield started[0], planner, operator
    finally:
        stop.set()
        thread.join(timeout=15)
        operator.close()
        planner.close()


class _Url:
    """What the tests need of a console they did not construct, from what it announces:
    its URL, port, login page, and a session."""

    def __init__(self, detail: str) -> None:
        found = re.fullmatch(r"(http://127\.0\.0\.1:(\d+)/) \(sign in: open (\S+), which "
                             r"only this user can read\)", detail)
        assert found is not None, detail
        self.url, self.port, self.login_file = found[1], int(found[2]), Path(found[3])
        self.cookie = _sign_in(self.port, self.login_file)[1]


def _state(console: Any) -> dict[str, Any]:
    connection = http.client.HTTPConnection("127.0.0.1", console.port, timeout=10)
    connection.request("GET", "/api/state", headers={"Host": f"127.0.0.1:{console.port}",
                                                     "Cookie": console.cookie})
    data: dict[str, Any] = json.loads(connection.getresponse().read())
    connection.close()
    return data


def _until(check: Callable[[], Any], timeout_s: float = 20.0) -> Any:
    end = time.monotonic() + timeout_s
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > end:
            raise TimeoutError("never")
        time.sleep(0.1)


def test_the_console_may_decide_but_not_start_a_mission(
        secured: tuple[RouterProcess, AccessFolder]) -> None:
    heard: list[str] = []
    with Node(_as(secured, "task_planner"), name="fake-task-planner") as planner, \
            Node(_as(secured, keys.CONSOLE), name="console-probe") as console:
        def mission(request: m.MissionRequest) -> m.MissionResult:
            heard.append(request.request_id)
            return m.MissionResult(request.request_id, m.Outcome.SUCCEEDED)

        planner.serve(keys.MISSION, mission)
        planner.serve(keys.DECIDE, lambda d: m.DecisionAck(d.request_id, False, "none"))
        planner.declare_alive("task_planner")
        console.wait_for(["task_planner"], 10.0)
        short = CallPolicy(deadline_s=1.5, retries=0)
        with pytest.raises(DeadlineExceeded):
            console.call(keys.MISSION, m.MissionRequest("c/1", "hanoi"), policy=short)
        ack = console.call(keys.DECIDE, m.OperatorDecision("c/2", MISSION, "d9",
                                                           m.Verdict.APPROVE, "ada"))
    assert heard == [] and ack.detail == "none"


def test_the_console_shows_a_pending_decision_and_sends_the_verdict(
        stack: tuple[Any, FakePlanner, Node]) -> None:
    console, planner, operator = stack
    operator.publish_raw(keys.MISSION.requests.key(), codec.encode(_mission_request()),
                         b"run-1/mission")
    planner.start_mission()
    planner.ask(_pending())
    # The replies come from another node than the requests: a request may be shown, still
    # "trying", before its reply arrives; wait for both outcomes.
    view = _until(lambda: (v := _state(console)["mission"]) and v["pending"] and v["graph"]
                  and [a["outcome"] for a in v["graphs"][0]["hyperarcs"]] == [
                      "succeeded", "infeasible"] and v)
    assert view["name"] == MISSION and view["operator"]["kinds"] == ["alternative"]
    assert view["pending"][0]["proposal"] == "handover_right_to_left"


@pytest.mark.skipif(chromium() is None, reason="no chromium (deploy/setup.sh installs it)")
def test_a_veto_clicked_in_a_real_browser_reaches_the_planner_and_the_page_shows_it(
        stack: tuple[Any, FakePlanner, Node], tmp_path: Path) -> None:
    console, planner, operator = stack
    operator.publish_raw(keys.MISSION.requests.key(), codec.encode(_mission_request()),
                         b"run-1/mission")
    planner.start_mission()
    with Browser() as browser:
        browser.sign_in(console.login_file)
        planner.ask(_pending())
        veto = f'button[data-verdict="veto"][data-decision="{MISSION}-d1"]'
        browser.wait_for(f"document.querySelector('{veto}') !== null")
        assert "handover_right_to_left" in browser.evaluate(
            "document.querySelector('#pending').innerText")
        # The countdown runs.
        first = browser.evaluate("document.querySelector('#pending .countdown').textContent")
        browser.wait_for(f"document.querySelector('#pending .countdown').textContent"
                         f" !== {json.dumps(first)}")
        browser.evaluate("document.querySelector('#pending input.note').value = "
                         "'not the handover'")
        browser.click(veto)
        _until(lambda: planner.decisions)
        assert [(d.decision_id, d.verdict, d.by, d.note) for d in planner.decisions] == [
            (f"{MISSION}-d1", m.Verdict.VETO, "ada", "not the handover")]
        browser.wait_for("document.querySelector('#last-ack').dataset.accepted === 'yes'")
        browser.wait_for("document.querySelector('#taken').innerText.includes('veto')")
        browser.wait_for("document.querySelector('#pending-list').innerText === 'none'")
        assert "vetoed" in browser.evaluate("document.querySelector('#network').innerText")
        # A second click of a decision already taken is refused by the planner, and the
        # page says so.
        planner.ask(_pending(2, "place_left"))
        stop = f'button[data-verdict="stop"][data-decision="{MISSION}-d2"]'
        browser.wait_for(f"document.querySelector('{stop}') !== null")
        planner.pending.clear()  # the planner moved on meanwhile (timed out, say)
        browser.click(stop)
        browser.wait_for("document.querySelector('#last-ack').dataset.accepted === 'no'")
        assert "no pending decision" in browser.evaluate(
            "document.querySelector('#last-ack').textContent")
        shot = browser.screenshot(tmp_path / "console.png")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_console_started_late_shows_the_mission_from_its_start(
        secured: tuple[RouterProcess, AccessFolder]) -> None:
    """What the planner published before the console came up (the graph, the hyper-arcs,
    the decision it waits for) comes from the publishers' histories."""
    planner = FakePlanner(_as(secured, "task_planner"), _as(secured, "tmp_interface"))
    stop = threading.Event()
    thread: threading.Thread | None = None
    try:
        planner.start_mission()
        planner.ask(_pending())  # published before any console subscribed: in histories only
        _, body = console_node.PROGRAM.prepare([], _as(secured, keys.CONSOLE), announce=False)
        thread = threading.Thread(target=body, args=(stop,), daemon=True)
        thread.start()
        with Node(_as(secured, keys.OPERATOR), name="eaog-run") as operator:
            operator.wait_for([keys.CONSOLE], 30.0)
            url = operator.call(keys.STATS, m.StatsRequest("t/late"),
                                service=keys.CONSOLE).detail
        view = _until(lambda: (v := _state(_Url(url))["mission"]) and v["graph"]
                      and v["pending"] and len(v["graphs"][0]["hyperarcs"]) == 2 and v)
        assert view["name"] == MISSION
        assert view["pending"][0]["decision_id"] == f"{MISSION}-d1"
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=15)
        planner.close()


@pytest.mark.skipif(chromium() is None, reason="no chromium (deploy/setup.sh installs it)")
def test_the_page_follows_the_newest_mission_unless_one_is_chosen(
        stack: tuple[Any, FakePlanner, Node]) -> None:
    console, planner, _ = stack
    planner.start_mission()  # the same publisher, so the later mission arrives later
    planner.node.publish(keys.MISSION_GRAPH, m.MissionGraph(
        _now(), "later-mission", "hanoi", "graphs/hanoi.toml", "1" * 64, GRAPH.read_text(),
        "approved", True))
    with Browser() as browser:
        browser.sign_in(console.login_file)
        browser.wait_for("document.querySelector('#mission').textContent === 'later-mission'")
        browser.wait_for("document.querySelectorAll('#missions option').length === 3")
        browser.evaluate(f"(() => {{ const s = document.querySelector('#missions');"
                         f" s.value = {json.dumps(MISSION)};"
                         " s.dispatchEvent(new Event('change')); })()")
        browser.wait_for(f"document.querySelector('#mission').textContent === '{MISSION}'")
        assert "place_right" in browser.evaluate(
            "document.querySelector('#network').innerText")


_SECOND_USER = r'''
import http.client, json, os, pathlib, sys
port, login, key = int(sys.argv[1]), pathlib.Path(sys.argv[2]), sys.stdin.read().strip()
out = {}
for method, path, body in (("GET", "/", None), ("GET", "/api/state", None),
                           ("GET", "/api/graph.svg", None),
                           ("POST", "/api/decide", '{"mission":"m","decision_id":"d1",'
                                                   '"verdict":"stop"}')):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.request(method, path, body, {"Host": f"127.0.0.1:{port}", "X-Console": "1",
                                   "Content-Type": "application/json"})
    r = c.getresponse()
    out[f"{method} {path}"] = [r.status, key in r.read().decode("utf-8", "replace")]
try:
    login.read_text()
    out["login file"] = "read"
except PermissionError:
    out["login file"] = "refused"
seen = []
for cmdline in pathlib.Path("/proc").glob("[0-9]*/cmdline"):
    try:
        if key.encode() in cmdline.read_bytes():
            seen.append(str(cmdline))
    except OSError:
        pass
out["key on a command line"] = seen
out["uid"] = os.geteuid()
print(json.dumps(out))
'''


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None,
                    reason="needs root to become a second Unix user (setpriv)")
def test_a_second_unix_user_gets_no_state_and_no_decision(
        server: tuple[ConsoleServer, list[Any]]) -> None:
    """Another user of the machine (``nobody``) reaches 127.0.0.1 like anyone: it gets 401
    for the page, the state, the graph and a verdict, cannot read the login page, and finds
    the key on no process's command line."""
    console, sent = server
    assert console.login_file is not None
    key = _login_key(console.login_file)
    probe = subprocess.run(
        ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
         "/usr/bin/python3" if Path("/usr/bin/python3").exists() else sys.executable,
         "-I", "-c", _SECOND_USER, str(console.port), str(console.login_file)],
        input=key, capture_output=True, text=True, timeout=60, cwd="/")
    assert probe.returncode == 0, probe.stderr
    seen = json.loads(probe.stdout)
    assert seen == {"GET /": [401, False], "GET /api/state": [401, False],
                    "GET /api/graph.svg": [401, False], "POST /api/decide": [401, False],
                    "login file": "refused", "key on a command line": [], "uid": 65534}, seen
    assert sent == []
