"""Each bench draws its picture from its rows: a PNG that opens, of the size drawn, and
nothing at all (only the tables) when matplotlib is missing."""

from __future__ import annotations

from pathlib import Path

import pytest
from PIL import Image

from eaog.deploy.bench import faults

pytest.importorskip("matplotlib")


def _row(fault: str, target: str, mission_s: float, success: bool = True,
         delay_s: float = 0.0) -> faults.MissionFigures:
    return faults.MissionFigures(fault, target, success, success, wall_s=mission_s + 3,
                                 mission_s=mission_s, restarts=int(fault != "none"),
                                 differing_answers=0, resent_requests=0, sent=10,
                                 recorded=10, delay_s=delay_s)


def _opens(path: Path) -> tuple[int, int]:
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        return image.size


def test_faults_draws_one_bar_per_mission(tmp_path: Path) -> None:
    rows = [_row("none", "", 9.0), _row("kill", "robot", 11.0),
            _row("stop", "motion_planner_pr2_right_arm", 30.0, success=False)]
    faults._plot_faults(tmp_path / "faults.png", rows, "hanoi disks=3", seed=0)
    assert _opens(tmp_path / "faults.png") == (935, 462)


def test_delay_draws_mission_time_against_the_delay(tmp_path: Path) -> None:
    points = [(0.0, 9.0, True), (0.5, 100.0, True), (1.0, 190.0, False)]
    faults._plot_delays(tmp_path / "delay.png", points, "robot behind the proxy")
    assert _opens(tmp_path / "delay.png") == (825, 462)


def test_without_matplotlib_no_picture_is_drawn(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(faults.pictures, "pyplot", lambda: None)
    faults._plot_delays(tmp_path / "delay.png", [(0.0, 9.0, True)], "t")
    assert not (tmp_path / "delay.png").exists()


def test_rpc_draws_a_bar_per_link(tmp_path: Path) -> None:
    from eaog.deploy.bench import rpc

    rows = [{"link": "direct, open router", "median_ms": 0.2, "min_ms": 0.1, "max_ms": 3.0},
            {"link": "proxy 1 s one-way", "median_ms": 2004.0, "min_ms": 2003.0,
             "max_ms": 2006.0}]
    rpc._plot_rpc(tmp_path / "rpc.png", rows, "eaog bench rpc")
    assert _opens(tmp_path / "rpc.png") == (935, 462)


def test_habitat_draws_each_part_beside_the_paper(tmp_path: Path) -> None:
    from eaog.deploy.bench import missions
    from eaog.deploy.report import PAPER_TABLE_2

    agents = ("right_arm", "left_arm", "base")
    summary = {"succeeded": 1, "expansion_s": 0.01, "search_s": 0.002, "right_arm_mp_s": 2.0,
               "left_arm_mp_s": 0.0, "base_mp_s": 0.5, "total_s": 2.5}
    missions._plot_habitat(tmp_path / "habitat.png", summary, PAPER_TABLE_2, agents, runs=1)
    assert _opens(tmp_path / "habitat.png") == (935, 462)


def test_fuzz_draws_each_key_and_each_services_memory(tmp_path: Path) -> None:
    from eaog.deploy.bench import fuzz

    rows = [fuzz.KeyResult("eaog/kb/query/req", "knowledge_base", "perception", payloads=100,
                           answerable=85, rejected_replies=85),
            fuzz.KeyResult("eaog/tmpi/action/req", "tmp_interface", "task_planner",
                           payloads=100, answerable=85, rejected_replies=80)]
    services = [{"service": "knowledge_base", "rss_before_mb": 50.0, "rss_after_mb": 52.0},
                {"service": "router", "rss_before_mb": None, "rss_after_mb": None}]
    fuzz._plot_fuzz(tmp_path / "fuzz.png", rows, services, per_endpoint=100, ok=False)
    assert _opens(tmp_path / "fuzz.png") == (1100, 506)


def test_chaos_draws_each_missions_extra_time_by_kind(tmp_path: Path) -> None:
    from eaog.deploy.bench import chaos

    rows = [chaos.ChaosRow(i, "hanoi", kind, "kill recorder", False,
                           _row("kill", "recorder", 9.0 + i, success=i != 2), 8.0, 0,
                           False, False, 1.0 + i)
            for i, kind in enumerate(chaos.KINDS)]
    chaos._plot(tmp_path / "chaos.png", rows)
    assert _opens(tmp_path / "chaos.png") == (935, 462)
