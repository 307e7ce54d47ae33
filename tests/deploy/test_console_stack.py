"""The operator console on the real stack, in a real headless Chromium: ``eaog run hanoi
--operator alternative --console`` brings the stack up with the console; the page shows the
pending decision; a click on veto strikes the handover out, the move's graph reaches its
failure node and the network expands (the robot does something else), and the page shows
it; every later decision is approved on the page. The mission still ends right.

``EAOG_CONSOLE_SCREENSHOT=deploy/screenshots/console.png`` also keeps the page's picture there (the
README's)."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest

from tests.browser import Browser, chromium
from tests.deploy.test_stack import Mission, _nothing_lost, _popen, _profile

pytestmark = [pytest.mark.integration, pytest.mark.slow,
              pytest.mark.skipif(chromium() is None,
                                 reason="no chromium (deploy/setup.sh installs it)")]

#: Bound on the page showing what the stack did.
PAGE_S = 120.0


def _network(browser: Browser) -> list[dict[str, object]]:
    """The graph network as the page shows it: each row's graph, outcome and hyper-arcs."""
    rows = browser.evaluate("""[...document.querySelectorAll('#network .graphrow')].map(r => ({
        graph: r.dataset.graph, outcome: r.querySelector('.badge').textContent,
        arcs: [...r.querySelectorAll('.arc')].map(a => a.textContent)}))""")
    assert isinstance(rows, list)
    return rows


def test_a_veto_clicked_on_the_console_changes_what_the_robot_does(tmp_path: Path) -> None:
    profile, _ = _profile(tmp_path)
    record, report_path = tmp_path / "run.mcap", tmp_path / "report.json"
    mission = Mission(*_popen(tmp_path, [
        "--disks", "3", "--profile", str(profile), "--record", str(record), "--json",
        str(report_path), "--operator", "alternative", "--decision-timeout", "120",
        "--console"]))
    clicked: list[str] = []
    try:
        login = mission.wait_line(r"the operator console is at http://127\.0\.0\.1:\d+/ "
                                  r"\(sign in: open (\S+), which only this user can read\)")[1]
        with Browser(width=1280, height=1500, timeout_s=PAGE_S) as browser:
            browser.sign_in(Path(login))
            # The first decision: the right arm cannot place disk 1 on C, so search would
            # turn to the handover; the page shows it, with its countdown and buttons.
            veto = browser.wait_for("""(() => { const b = document.querySelector(
                '#pending button[data-verdict="veto"]'); return b && b.dataset.decision; })()""")
            pending = browser.evaluate("document.querySelector('#pending').innerText")
            assert "handover_right_to_left" in pending and "place_right" in pending, pending
            assert browser.evaluate("document.querySelector('#state').textContent") == \
                "waiting for the operator"
            browser.wait_for("document.querySelector('#graphpic svg') !== null")
            browser.screenshot(tmp_path / "console-first-decision.png")
            browser.click(f'#pending button[data-verdict="veto"][data-decision="{veto}"]')
            clicked.append(f"veto {veto}")
            browser.wait_for("document.querySelector('#last-ack').dataset.accepted === 'yes'")
            # The page shows the veto taken, the handover struck out, and the move's graph at
            # its failure node: the network expanded with a new graph for the move.
            browser.wait_for("document.querySelector('#taken').innerText.includes('veto')")
            browser.wait_for("[...document.querySelectorAll('#network .graphrow')].some("
                             "r => r.querySelector('.badge').textContent === 'failure' && "
                             "r.innerText.includes('vetoed'))")
            vetoed_graph = next(r for r in _network(browser) if r["outcome"] == "failure")
            assert any("handover_right_to_left" in str(a) and "vetoed" in str(a)
                       for a in vetoed_graph["arcs"]), vetoed_graph  # type: ignore[attr-defined]
            # Every later decision is approved on the page, until the mission ends; the
            # page at the next one (the veto, the failure, the new graph) is the README's.
            shot = None
            while mission.process.poll() is None:
                try:
                    decision = browser.evaluate("""(() => { const b = document.querySelector(
                        '#pending button[data-verdict="approve"]:not([disabled])');
                        return b && b.dataset.decision; })()""")
                except (ConnectionError, RuntimeError):
                    break  # the stack, console included, is going down
                if decision and shot is None:
                    shot = browser.screenshot(tmp_path / "console.png")
                    keep = os.environ.get("EAOG_CONSOLE_SCREENSHOT")
                    if keep:
                        shutil.copyfile(shot, keep)
                if decision:
                    browser.click(f'#pending button[data-verdict="approve"]'
                                  f'[data-decision="{decision}"]')
                    clicked.append(f"approve {decision}")
                    browser.wait_for(f"!document.querySelector('#pending "
                                     f"[data-decision=\"{decision}\"]')", PAGE_S)
                else:
                    if browser.evaluate("document.querySelector('#state').textContent") in (
                            "succeeded", "failed", "stopped"):
                        break
                    time.sleep(0.2)
        code = mission.finish()
    finally:
        mission.close()
    assert code == 0, "".join(mission.seen)[-3000:]
    report = json.loads(report_path.read_text())
    assert report["success"] and report["final_state_ok"]
    decisions = report["decisions"]
    assert decisions[0]["verdict"] == "veto" and decisions[0]["by"].startswith("operator ")
    assert [f"{d['verdict']} {d['decision_id']}" for d in decisions
            if not d["by"].startswith("timeout")] == clicked
    # Without an operator this mission has no expansion (README: d 7, 0 expansions).
    assert report["expansions"] and report["depth"] > report["optimal_depth"]
    assert any(a["reason"] == "vetoed" for a in report["alternatives"])
    # The console's messages (its verdicts, its stats) are in the stack's account.
    _nothing_lost(report)
    assert "console" in {s["name"] for s in report["services"]}


@pytest.mark.slow
def test_a_console_killed_mid_mission_never_stops_it(tmp_path: Path) -> None:
    """SIGKILL the console while the robot works: the supervisor restarts it, the mission
    goes on undisturbed to its goal, and every message is accounted for."""
    profile, _ = _profile(tmp_path)
    report_path = tmp_path / "report.json"
    mission = Mission(*_popen(tmp_path, [
        "--disks", "2", "--profile", str(profile), "--record", str(tmp_path / "run.mcap"),
        "--json", str(report_path), "--console"]))
    try:
        mission.wait_line(r"the operator console is at http://127\.0\.0\.1:\d+/")
        again = mission.kill_midway("console", r"\[graph +1\]")
        mission.wait_line(r"console ready again")
    except BaseException:
        mission.close()
        raise
    report = mission.succeeded(report_path)
    assert {s["name"]: s["pid"] for s in report["services"]}["console"] == again
    _nothing_lost(report)
