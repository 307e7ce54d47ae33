"""The `eaog` command as a user runs it: a real process, its exit code, its output."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from eaog.deploy.cli import parse
from eaog.deploy.cli.service import SERVICES
from tests.conftest import GRAPHS, REPO
from tests.services.task_planner.test_planner import assert_legal_hanoi


def eaog(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "eaog.deploy.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=300, check=False)


@pytest.mark.parametrize("disks", [1, 3, 6])
def test_plan_hanoi_json_is_legal_and_optimal(disks: int) -> None:
    done = eaog("plan", "hanoi", "--disks", str(disks), "--task-only", "--json")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)  # one JSON object, nothing else on stdout
    moves = result["moves"]
    assert len(moves) == 2**disks - 1 == result["depth"] == result["optimal_depth"]
    assert all(isinstance(m["disk"], int) and m["agents"] for m in moves)
    assert_legal_hanoi(disks, [(m["disk"], m["from"], m["to"]) for m in moves])
    assert result["task_planning_s"] > 0


def test_plan_reports_expansions_under_injected_infeasibility() -> None:
    done = eaog("plan", "hanoi", "--disks", "4", "--task-only", "--json",
                "--infeasible-prob", "0.4", "--seed", "3")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["expansions"] and result["alternatives"]
    assert result["depth"] == len(result["moves"]) + len(result["expansions"])
    assert_legal_hanoi(4, [(m["disk"], m["from"], m["to"]) for m in result["moves"]])


def test_plan_habitat_prints_actions_and_a_human_summary(tmp_path: Path) -> None:
    out = tmp_path / "habitat.json"
    done = eaog("plan", "habitat", "--task-only", "--json", str(out))
    assert done.returncode == 0, done.stderr
    assert "habitat (samples=2 glassware=1): reached the goal" in done.stdout
    result = json.loads(out.read_text())
    assert result["success"] and result["actions"][0]["action"].startswith("navigate")


def test_graph_check_passes_the_shipped_graphs_and_fails_a_broken_copy(tmp_path: Path) -> None:
    done = eaog("graph", "check", *sorted(str(p) for p in GRAPHS.iterdir()))
    assert done.returncode == 0, done.stderr
    broken = tmp_path / "hanoi.toml"
    broken.write_text((GRAPHS / "hanoi.toml").read_text().replace('agent = "left_arm"',
                                                                 'agent = "lefty"', 1))
    done = eaog("graph", "check", str(broken))
    assert done.returncode == 1
    first = done.stderr.splitlines()[0]
    path, line, message = first.split(":", 2)
    assert path == str(broken) and line.isdigit() and "unknown agent 'lefty'" in message
    assert 'agent = "lefty"' in broken.read_text().splitlines()[int(line) - 1]


def test_graph_check_of_a_graph_checks_the_scene_beside_it(tmp_path: Path) -> None:
    """A user's task in a folder of its own: the graph named alone, its scene with a robot
    standing on the other's place is found out too, at its line (not once the stack runs)."""
    graph = tmp_path / "habitat2.toml"
    graph.write_text((GRAPHS / "habitat2.toml").read_text())
    (tmp_path / "habitat2.scene.toml").write_text(
        (GRAPHS / "habitat2.two.scene.toml").read_text().replace(
            "pose = [2.0, 2.0, 3.1416]", "pose = [-2.0, -2.0, 3.1416]", 1))
    done = eaog("graph", "check", str(graph))
    assert done.returncode == 1
    assert f"{tmp_path / 'habitat2.scene.toml'}:" in done.stderr
    assert "robot pr2-b stands on robot pr2" in done.stderr, done.stderr


def test_graph_render_writes_a_file(tmp_path: Path) -> None:
    done = eaog("graph", "render", str(GRAPHS / "hanoi.toml"), "-o", str(tmp_path / "h.dot"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "h.dot").read_text().startswith("digraph")


@pytest.mark.parametrize(("argv", "message"), [
    (["plan", "hanoi", "--disks", "3"], "`eaog plan` needs --task-only"),
    (["run", "hanoi", "--disks", "13"], "parameter disks=13 is outside 1..12"),
    (["run", "hanoi", "--gui"], "--gui needs --in-process"),
    (["run", "hanoi", "--in-process", "--connect", "tcp/127.0.0.1:9"], "choose one"),
    (["run", "hanoi", "--connect", "tcp/127.0.0.1:9", "--record", "x.mcap"], "--record"),
    (["run", "hanoi", "--in-process", "--port", "9000"], "--port is the router"),
    (["run", "hanoi", "--credentials", "op"], "--credentials and --tls-root-ca are for"),
    (["run", "hanoi", "--port", "70000"], "not a TCP port"),
    (["run", "hanoi", "--motion-time-scale", "-1"], "-1 is not between 0 (at once) and 10"),
    (["run", "hanoi", "--motion-time-scale", "fast"], "'fast' is not a number"),
    (["bench", "hanoi", "--disks", "3", "13"], "disks=13 is outside 1..12"),
    (["bench", "stack", "--runs", "0"], "must be at least 1"),
    (["bench", "rpc", "--delays", "-1"], "--delays must be between 0 and 10 s"),
    (["replay", "run.mcap", "--mission", "m1"], "--mission and --json go with --redecide"),
    (["service", "nope"], "invalid choice: 'nope'"),
    (["plan", "hanoi", "--task-only", "--disks", "0"], "must be at least 1"),
    (["plan", "hanoi", "--task-only", "--infeasible-prob", "1.5"], "not a probability"),
    (["plan", "hanoi", "--task-only", "--param", "disks"], "expected NAME=INT"),
    (["run", "hanoi", "--budget", "retries=3"], "NAME one of expansions, attempts_per_action"),
    (["run", "hanoi", "--budget", "actions=many"], "budget actions: 'many' is not a number"),
    (["run", "hanoi", "--budget", "actions=2.5"], "is not a whole number"),
    (["run", "hanoi", "--budget", "wall_s=-1"], "must be >= 0"),
    (["run", "hanoi", "--operator", "everything"], "everything is not a kind of decision"),
    (["run", "hanoi", "--operator", "--decision-timeout", "0"], "timeout_s must be > 0"),
    (["run", "hanoi", "--on-timeout", "continue"], "need --operator"),
    (["approve", "--connect", "tcp/127.0.0.1:9"], "say who decides: --by NAME"),
    (["approve", "--connect", "tcp/127.0.0.1:9", "--by", "a", "--wait", "0"], "between 0"),
])
def test_bad_arguments_are_refused_before_anything_runs(argv: list[str], message: str,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    with pytest.raises(SystemExit) as stop:
        args = parse(argv)
        if argv[0] == "replay":  # checked where it runs: nothing is read before that
            args.func(args)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert f"usage: eaog {argv[0]}" in err  # the program's own name, not python -m ...


VERBS = [["graph"], ["graph", "check"], ["graph", "render"], ["scene"], ["scene", "render"],
         ["plan"], ["run"], ["approve"], ["up"],
         ["service"], ["replay"], ["inspect"], ["recover"], ["bench"],
         ["bench", "task-planning"], ["bench", "hanoi"], ["bench", "stack"], ["bench", "rpc"],
         ["bench", "viewer"]]


@pytest.mark.parametrize("verb", VERBS, ids=" ".join)
def test_every_verb_has_help_with_its_name_and_defaults(
        verb: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        parse([*verb, "--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: eaog {' '.join(verb)}"), out[:80]
    if verb[:2] == ["bench", "hanoi"]:
        assert "(default: [3, 4, 5])" in out and "(default: bench-results)" in out
    if verb == ["replay"]:
        assert "--redecide" in out and "--mission" in out and "--json" in out


@pytest.mark.parametrize("service", SERVICES)
def test_every_service_says_its_own_name_and_options(service: str) -> None:
    done = eaog("service", service, "--help")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: eaog service {service}"), done.stdout[:80]
    assert ("--listen" if service == "router" else "--connect") in done.stdout


def test_a_stack_with_a_refused_argument_says_why_once_and_creates_nothing(
        tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "eaog.deploy.cli", "up", "--set", "seed=x"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          check=False)
    assert done.returncode == 1
    reasons = [line for line in done.stderr.splitlines() if "cannot start" in line]
    assert len(reasons) == 1 and "tmp_interface: argument --seed: invalid int value: 'x'" \
        in reasons[0]
    assert "Traceback" not in done.stdout + done.stderr
    assert list(tmp_path.iterdir()) == []  # no recording, no folder


def test_unknown_task_and_out_of_range_parameter_are_clear_errors() -> None:
    done = eaog("plan", "towers", "--task-only")
    assert done.returncode == 2 and "no graph named 'towers'" in done.stderr
    assert "hanoi" in done.stderr
    done = eaog("plan", "hanoi", "--task-only", "--disks", "13")
    assert done.returncode == 2 and "outside 1..12" in done.stderr


def test_a_run_on_a_stack_without_credentials_says_where_it_looked(tmp_path: Path) -> None:
    done = eaog("run", "hanoi", "--connect", "tcp/127.0.0.1:9")
    assert done.returncode == 1
    assert "no operator credentials for the stack at tcp/127.0.0.1:9" in done.stderr
    assert "--credentials FILE" in done.stderr and "Traceback" not in done.stderr


def test_bench_rpc_writes_its_figures(tmp_path: Path) -> None:
    done = eaog("bench", "rpc", "--calls", "5", "--delays", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "rpc.json").read_text())["rows"]
    assert [r["link"] for r in rows] == ["direct, authenticated + ACL", "direct, open router"]
    assert all(r["calls"] == 5 and 0 < r["min_ms"] <= r["median_ms"] <= r["max_ms"]
               for r in rows)
    assert rows[1]["vs_open"] == 1.0 and rows[0]["vs_open"] > 0


def test_service_and_up_pass_their_options_through(tmp_path: Path) -> None:
    done = eaog("service", "knowledge_base", "--help")
    assert done.returncode == 0 and "--connect" in done.stdout
    done = eaog("service", "nope")
    assert done.returncode == 2 and "invalid choice: 'nope'" in done.stderr
    done = eaog("up", "--profile", str(tmp_path / "missing.toml"))
    assert done.returncode == 2 and "missing.toml" in done.stderr


def test_bench_habitat_sweep_runs_each_cell_on_ground_truth_and_writes_its_table(
        tmp_path: Path) -> None:
    """One cell, one seed, in process: the real mission, judged on the robot's ground truth."""
    done = eaog("bench", "habitat", "--sweep", "--grid", "1,2", "--seeds", "3", "--out",
                str(tmp_path))
    assert done.returncode == 0, done.stderr[-2000:]
    data = json.loads((tmp_path / "habitat-sweep.json").read_text())
    [row] = data["rows"]
    assert (row["samples"], row["glassware"], row["seed"]) == (1, 2, 3)
    assert row["succeeded"] and row["checks_ok"] == row["checks"] == 9  # 3 + 2 + 2 x 2
    assert row["actions"] > 0 and row["planning_s"] > 0
    assert data["cells"][0]["planning_per_object_s"] == pytest.approx(row["planning_s"] / 3)
    md = (tmp_path / "habitat-sweep.md").read_text()
    assert md.startswith("`eaog bench habitat --sweep --grid 1,2 --seeds 3`")
    assert "| 1 | 2 | 3 | yes | 9/9 |" in md
    for wrong, message in ((["--grid", "1,1"], "--grid and --stack need --sweep"),
                           (["--sweep", "--grid", "7,1"], "7 is outside 1..6"),
                           (["--sweep", "--grid", "3"], "write SAMPLES,GLASSWARE")):
        refused = eaog("bench", "habitat", *wrong)
        assert refused.returncode == 2 and message in refused.stderr, refused.stderr


def test_bench_task_planning_habitat_writes_its_three_files(tmp_path: Path) -> None:
    done = eaog("bench", "task-planning", "--task", "habitat", "--sizes", "1", "--runs", "1",
                "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "task-planning-habitat.json").read_text())["rows"]
    assert [(r["size"], r["eaog_actions"], r["eaog_noop_drives"]) for r in rows] == [(1, 24, 3)]
    md = (tmp_path / "task-planning-habitat.md").read_text()
    assert md.startswith("`eaog bench task-planning --task habitat --sizes 1 --runs 1")
    assert "symbolic (no geometry)" in md and "CPUs" in md and "| 1 | 24 (23) |" in md
    assert (tmp_path / "task-planning-habitat.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    done = eaog("bench", "task-planning", "--task", "habitat", "--disks", "3")
    assert done.returncode == 2 and "--disks is not an option of --task habitat" in done.stderr


def test_bench_faults_covers_every_process_of_the_tasks_profile(
        capsys: pytest.CaptureFixture[str]) -> None:
    """The processes a fault bench kills come from the profile, per task: Habitat's stack
    has its base planner and a process per device besides Hanoi's; a process the stack has
    not is refused, naming those it has."""
    from eaog.deploy.bench.faults import targets_of

    hanoi = targets_of("hanoi", {"disks": 3})
    habitat = targets_of("habitat", {})
    assert hanoi[0] == "router" and {"recorder", "viewer", "task_planner"} <= set(hanoi)
    assert set(habitat) - set(hanoi) == {"motion_planner_pr2_base", "device_steriliser",
                                         "device_heater"}
    with pytest.raises(SystemExit) as stop:
        parse(["bench", "faults", "--kill", "device_heater"])
    assert stop.value.code == 2
    assert "no process 'device_heater' in a hanoi stack" in capsys.readouterr().err
    args = parse(["bench", "faults", "--task", "habitat", "--kill", "device_heater"])
    assert args.kill == ["device_heater"]


def test_a_run_of_expansions_for_one_reason_is_one_line() -> None:
    """78 expansions of one dead end printed as 78 lines buried the first, different cause
    (a session writing a robot file of its own met it): a run of one reason is one line."""
    from eaog.deploy.cli.run import expansion_lines

    first = {"failed_graph": 0, "reason": "place: execution_collision (fingertip hit table)"}
    same = [{"failed_graph": g, "reason": "pick: dead_end (held, put back)"} for g in range(1, 79)]
    last = {"failed_graph": 79, "reason": "place: no_ik"}
    assert expansion_lines([first, *same, last]) == [
        "expansion after graph 0: place: execution_collision (fingertip hit table)",
        "expansions after graphs 1-78 (78, all for one reason): pick: dead_end (held, put back)",
        "expansion after graph 79: place: no_ik"]
    assert expansion_lines([]) == []
