"""``eaog bench``: measurements written to files, never pass/fail tests.

Every bench writes its ``.json`` and ``.md`` files after each row, so a run stopped (or
failing) late keeps what it measured.

``task-planning`` times the AND/OR-graph task planner on symbolic Hanoi for several N and,
in the same run, Fast Downward's optimal configuration on the same problem, so the two are
compared as ratios from one machine state. Medians of ``runs`` runs are reported. Not a
like-for-like search: eaog's Hanoi graph is staged (``graphs/engine/domains/hanoi.py`` picks
each stage's move by an exact distance to the goal, so its first candidate is optimal by
construction), while Fast Downward searches the PDDL problem domain-independently.

What each figure includes:
- ``eaog_plan_s``: :meth:`TaskPlanner.run` in this process (graph file already loaded):
  network expansion, Graph Net Search and bookkeeping; the symbolic feasibility answers are
  excluded (there are none to speak of).
- ``eaog_cli_s``: the whole ``eaog plan hanoi --task-only --json`` process: interpreter
  start-up, imports, loading and checking the graph file, planning, printing.
- ``fd_solve_s``: UP's ``OneshotPlanner.solve()``: writing PDDL, FD's driver and translator
  (two Python start-ups), the search (A* with LM-cut) and reading the plan back.
- ``fd_total_s``: ``fd_solve_s`` plus building the UP problem and creating the planner.

``task-planning --task habitat`` makes the same comparison on a task without such an oracle:
Graph Net Search on ``graphs/habitat.toml`` (samples = glassware = K), symbolically, beside
Fast Downward's optimal and satisficing engines on the lab written as PDDL
(:func:`eaog.deploy.peer_fd.habitat_problem`), plan lengths checked: what its files say is
``_HABITAT_NOTES``.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec

from eaog.deploy import pictures
from eaog.graphs.model import HyperArc
from eaog.graphs.spec import load, resolve_graph
from eaog.services.task_planner.planner import TaskPlanner
from eaog.services.task_planner.symbolic import SymbolicFeasibility


def _eaog_in_process(disks: int) -> dict[str, Any]:
    loaded = load(resolve_graph("hanoi"))
    report = TaskPlanner(loaded, SymbolicFeasibility(), {"disks": disks}).run()
    if not report.success or len(report.stages) != 2**disks - 1:
        raise RuntimeError(f"eaog did not find the optimal plan for {disks} disks")
    return {"plan_s": report.task_planning_s, "expansion_s": report.expansion_s,
            "search_s": report.search_s, "moves": len(report.stages)}


def _eaog_cli(disks: int) -> float:
    elapsed, result = _timed_plan_cli("hanoi", "--disks", str(disks))
    if len(result["moves"]) != 2**disks - 1:
        raise RuntimeError(f"eaog CLI plan for {disks} disks is not optimal")
    return elapsed


def _timed_plan_cli(task: str, *args: str) -> tuple[float, dict[str, Any]]:
    """The whole ``eaog plan TASK --task-only ... --json`` process: its wall time and its
    JSON report (a failed command raises, with the end of what it printed)."""
    command = [sys.executable, "-m", "eaog.deploy.cli", "plan", task, "--task-only", *args,
               "--json"]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, timeout=600, check=False)
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {done.stderr.decode()[-500:]}")
    return elapsed, json.loads(done.stdout)


def task_planning(disk_counts: list[int], runs: int, with_fd: bool, fd_timeout_s: float,
                  out: Path) -> int:
    """Measure, print a table as it goes, and write ``task-planning.{json,md}`` to ``out``."""
    from eaog.deploy import peer_fd as fd

    fd_ok = with_fd and fd.is_available()
    if with_fd and not fd_ok:
        print("Fast Downward is not installed (bash deploy/setup.sh --bench); measuring eaog "
              "alone", file=sys.stderr)
    command = (f"eaog bench task-planning --disks {' '.join(map(str, disk_counts))} --runs "
               f"{runs}{'' if with_fd else ' --no-fast-downward'}")
    rows: list[dict[str, Any]] = []
    header = "| N | moves | eaog plan [s] | eaog CLI [s] | FD solve [s] | FD total [s] | " \
             "FD solve / eaog CLI |"
    print(header)
    print("|---|---|---|---|---|---|---|")
    for disks in disk_counts:
        ours = [_eaog_in_process(disks) for _ in range(runs)]
        cli = [_eaog_cli(disks) for _ in range(runs)]
        row: dict[str, Any] = {
            "disks": disks,
            "moves": ours[0]["moves"],
            "eaog_plan_s": statistics.median(r["plan_s"] for r in ours),
            "eaog_expansion_s": statistics.median(r["expansion_s"] for r in ours),
            "eaog_search_s": statistics.median(r["search_s"] for r in ours),
            "eaog_cli_s": statistics.median(cli),
        }
        if fd_ok:
            try:
                results = [fd.solve_hanoi(disks, fd_timeout_s) for _ in range(runs)]
            except (TimeoutError, RuntimeError) as error:
                row["fd_error"] = str(error)
            else:
                if any(r.plan_length != 2**disks - 1 for r in results):
                    raise RuntimeError(f"Fast Downward's plan for {disks} disks is not optimal")
                row["fd_solve_s"] = statistics.median(r.solve_s for r in results)
                row["fd_total_s"] = statistics.median(r.total_s for r in results)
                row["fd_engine"] = results[0].engine
        rows.append(row)
        print(_markdown_row(row), flush=True)
        write_results(out, "task-planning", rows,
               f"`{command}`: medians of {runs} runs, "
               f"symbolic (no geometry), {pictures.machine()}.\n\n{_NOTES}",
               [header, "|---|---|---|---|---|---|---|", *(_markdown_row(r) for r in rows)])
        _plot_task_planning(out / "task-planning.png", rows, command)
    print(f"wrote {out / 'task-planning.json'}, {out / 'task-planning.md'} and "
          f"{out / 'task-planning.png'}")
    return 0


#: What the task-planning figures include, for the files (from this module's docstring).
_NOTES = "`task-planning` " + (__doc__ or "").split("``task-planning``", 1)[1] \
    .split("``task-planning --task habitat``", 1)[0].strip().replace("``", "`")


def write_results(out: Path, stem: str, rows: list[dict[str, Any]], preamble: str,
           table: list[str], extra: dict[str, Any] | None = None) -> None:
    """``out/STEM.json`` (the rows, ``extra``, and the preamble as ``note``) and
    ``out/STEM.md``."""
    out.mkdir(parents=True, exist_ok=True)
    meta = {"python": platform.python_version(), "machine": platform.machine(),
            "cpus": pictures.cpu_count(), "note": preamble}
    (out / f"{stem}.json").write_text(json.dumps({"meta": meta, **(extra or {}), "rows": rows},
                                                 indent=2) + "\n", encoding="utf-8")
    (out / f"{stem}.md").write_text(preamble + "\n\n" + "\n".join(table) + "\n",
                                    encoding="utf-8")


def _markdown_row(row: dict[str, Any]) -> str:
    def cell(key: str) -> str:
        return f"{row[key]:.4f}" if key in row else ("error" if "fd_error" in row else "-")

    ratio = (f"{row['fd_solve_s'] / row['eaog_cli_s']:.1f}x" if "fd_solve_s" in row else "-")
    return (f"| {row['disks']} | {row['moves']} | {cell('eaog_plan_s')} | {cell('eaog_cli_s')} "
            f"| {cell('fd_solve_s')} | {cell('fd_total_s')} | {ratio} |")


def _plot_task_planning(path: Path, rows: list[dict[str, Any]], command: str) -> None:
    """Task-planning time against plan length, eaog beside Fast Downward, log-log
    (``eaog bench task-planning``), the command under the title."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(7.5, 4.2))
    moves = [r["moves"] for r in rows]
    for key, label, style in (("eaog_plan_s", "eaog, planning in process", "o-"),
                              ("eaog_cli_s", "eaog, whole `eaog plan` command", "o--"),
                              ("fd_solve_s", "Fast Downward (A*, LM-cut), solve", "s-"),
                              ("fd_total_s", "Fast Downward, with problem building", "s--")):
        points = [(m, r[key]) for m, r in zip(moves, rows, strict=True) if key in r]
        if points:
            axes.plot(*zip(*points, strict=True), style, label=label)
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set_xlabel("plan length (moves, 2^N - 1)")
    axes.set_ylabel("time [s] (median)")
    axes.set_title("Symbolic Hanoi: eaog's staged graph (exact distance) and Fast Downward"
                   f"\n`{command}`", fontsize="small")
    axes.legend(fontsize="small")
    axes.grid(which="both", alpha=0.3)
    pictures.save(plt, figure, path)



# --- task planning on Habitat (``eaog bench task-planning --task habitat``) -------------------

#: What the task-planning-habitat figures include, for its files.
_HABITAT_NOTES = """\
Graph Net Search on `graphs/habitat.toml` (samples = glassware = K) beside Fast Downward on the
same lab written as PDDL with the graph's own actions (`eaog.deploy.peer_fd.habitat_problem`:
navigate, pick, place with either arm, sterilise, incubate). Symbolic: every action succeeds,
so eaog runs one graph, no expansion. No distance oracle here: eaog's graph is an expert's
decomposition into hyper-arcs, each naming its own drives, and search chooses among its OR
alternatives; Fast Downward searches the primitive actions, domain-independently.

What each figure includes:
- eaog actions (cost): the actions of the hyper-arcs eaog executed, as the graph writes them
  (every hyper-arc names its drives, also to where the base already is), and the sum of their
  hyper-arc costs.
- eaog plan: `TaskPlanner.run()` in this process (graph file already loaded): instantiating
  the graph, Graph Net Search and bookkeeping; the symbolic feasibility answers excluded.
- eaog CLI: the whole `eaog plan habitat --task-only --param samples=K --param glassware=K
  --json` process: interpreter start-up, imports, loading and checking the graph, planning.
- FD opt: `fast-downward-opt` (A* with LM-cut, optimal). The metric is action costs chosen so
  that every hyper-arc costs the sum of its actions (every action 1, `incubate` 0: the graph's
  `incubate_sample` has 4 actions and costs 3), so FD minimises the graph's own cost measure;
  cost = actions - K. Solve and total as for Hanoi: `OneshotPlanner.solve()` (PDDL writing,
  FD's driver and translator, search, plan reading), and that plus building the problem.
- FD sat: `fast-downward` (lama-first, no optimality guarantee), the same problem.
- A timeout shows in its cell; that engine is not tried on larger K (if only a later run of
  a K timed out, the medians are of the runs before it, and the json says so).

Plan lengths, checked for every K (the bench stops on a difference it cannot account for):
eaog's executed actions, read as a PDDL plan, pass UP's plan validator on the problem, and
every plan has the same picks, places and cycles, so every difference is drives. It splits as
eaog - FD opt = no-op drives + order + graph rules:
- no-op drives: drives the graph writes to the area the base is already in (dropped in PDDL);
- order: the drives eaog's order of hyper-arcs costs beyond the best order of the same
  hyper-arcs (FD opt on the problem with the graph's rules). Every order costs the graph the
  same, since each hyper-arc is charged its own drives, so Graph Net Search has no reason to
  share a drive between hyper-arcs (it finishes one sample before it fetches the next);
- graph rules: what the graph's hyper-arcs forbid and PDDL allows: carrying two items at once
  (one per arm) or taking a detour with one (a hyper-arc carries one item from its pick
  straight to its place), and not driving to the workbench to see a container left in place
  (`container_untouched`).
The graph-rules problem is solved once per K, untimed; where it or FD opt timed out, the
split is left open."""


def _executed_arcs(planner: TaskPlanner) -> list[HyperArc]:
    """The hyper-arcs a finished run executed, in order: what its actions came from."""
    arcs = {(g.index, a.name): a for g in planner.network.graphs for a in g.graph.arcs}
    order: list[tuple[int, str]] = []
    for done in planner.report.actions:
        if not order or order[-1] != (done.graph, done.hyperarc):
            order.append((done.graph, done.hyperarc))
    return [arcs[key] for key in order]


def _eaog_habitat(size: int) -> dict[str, Any]:
    """Graph Net Search on Habitat with K samples and K glasses, symbolically, in this process:
    its times, and what it executed (for the plan-length check)."""
    loaded = load(resolve_graph("habitat"))
    planner = TaskPlanner(loaded, SymbolicFeasibility(), {"samples": size, "glassware": size})
    report = planner.run()
    if not report.success:
        raise RuntimeError(f"eaog did not reach Habitat's goal for K={size}: {report.message}")
    arcs = _executed_arcs(planner)
    return {"plan_s": report.task_planning_s, "expansion_s": report.expansion_s,
            "search_s": report.search_s, "actions": report.actions_executed,
            "cost": sum(a.cost for a in arcs), "depth": report.depth,
            "executed": [(a.name, [(x.kind.value, x.agent, dict(x.params)) for x in a.actions])
                         for a in arcs]}


def _eaog_habitat_cli(size: int, actions: int) -> float:
    elapsed, result = _timed_plan_cli("habitat", "--param", f"samples={size}", "--param",
                                      f"glassware={size}")
    if result["actions_executed"] != actions:
        raise RuntimeError(f"eaog CLI's Habitat plan for K={size} differs from in-process")
    return elapsed


#: The three Fast Downward runs of a Habitat row: key, optimal, with the graph's rules, timed.
_FD_HABITAT_RUNS = (("fd_opt", True, False, True), ("fd_sat", False, False, True),
                    ("fd_rules", True, True, False))


def task_planning_habitat(sizes: list[int], runs: int, with_fd: bool, fd_timeout_s: float,
                          out: Path) -> int:
    """Measure Habitat for each K, print a table as it goes, and write
    ``task-planning-habitat.{json,md,png}`` to ``out``."""
    from eaog.deploy import peer_fd as fd

    fd_ok = with_fd and fd.is_available()
    if with_fd and not fd_ok:
        print("Fast Downward is not installed (bash deploy/setup.sh --bench); measuring eaog "
              "alone", file=sys.stderr)
    command = (f"eaog bench task-planning --task habitat --sizes {' '.join(map(str, sizes))} "
               f"--runs {runs}" + (f" --fd-timeout {fd_timeout_s:g}" if with_fd
                                   else " --no-fast-downward"))
    rows: list[dict[str, Any]] = []
    timed_out: dict[str, int] = {}  # FD run key -> the K it timed out at
    print(_HABITAT_HEADER[0])
    print(_HABITAT_HEADER[1])
    for size in sizes:
        ours = [_eaog_habitat(size) for _ in range(runs)]
        row: dict[str, Any] = {
            "size": size, "samples": size, "glassware": size,
            "eaog_actions": ours[0]["actions"], "eaog_cost": ours[0]["cost"],
            "eaog_depth": ours[0]["depth"],
            "eaog_plan_s": statistics.median(r["plan_s"] for r in ours),
            "eaog_expansion_s": statistics.median(r["expansion_s"] for r in ours),
            "eaog_search_s": statistics.median(r["search_s"] for r in ours),
            "eaog_cli_s": statistics.median(_eaog_habitat_cli(size, ours[0]["actions"])
                                            for _ in range(runs)),
        }
        plans: dict[str, Any] = {}
        for key, optimal, rules, timed in _FD_HABITAT_RUNS if fd_ok else ():
            if key in timed_out:
                row[f"{key}_error"] = f"not tried (timed out at K={timed_out[key]})"
                continue
            results: list[Any] = []
            try:
                for _ in range(runs if timed else 1):
                    results.append(fd.solve_habitat(size, size, optimal, rules, fd_timeout_s))
            except TimeoutError:
                timed_out[key] = size
                if not results:
                    row[f"{key}_error"] = f"timeout ({fd_timeout_s:g} s)"
                    continue
                row[f"{key}_note"] = (f"medians of {len(results)} runs: run "
                                      f"{len(results) + 1} timed out ({fd_timeout_s:g} s)")
            except RuntimeError as error:
                row[f"{key}_error"] = str(error)
                continue
            if len({r.plan_cost for r in results}) > 1 and optimal:
                raise RuntimeError(f"{key}: optimal plan costs differ between runs for K={size}")
            plans[key] = results[0]
            row.update({f"{key}_actions": results[0].plan_length,
                        f"{key}_cost": results[0].plan_cost,
                        f"{key}_drives": results[0].counts.get("navigate", 0),
                        f"{key}_solve_s": statistics.median(r.solve_s for r in results),
                        f"{key}_total_s": statistics.median(r.total_s for r in results),
                        f"{key}_engine": results[0].engine,
                        f"{key}_plan": results[0].actions})
        if fd_ok:  # the check reads plans with unified-planning
            row.update(_check_habitat_plans(size, ours[0], plans))
        rows.append(row)
        print(_habitat_row(row), flush=True)
        write_results(out, "task-planning-habitat", rows,
                      f"`{command}`: medians of {runs} runs, symbolic (no geometry), "
                      f"{pictures.machine()}.\n\n{_HABITAT_NOTES}",
                      [*_HABITAT_HEADER, *(_habitat_row(r) for r in rows), "",
                       "Plan lengths (actions; cost = actions - K, eaog's graph cost also counts "
                       "its no-op drives):", "", *_HABITAT_CHECK_HEADER,
                       *(_habitat_check_row(r) for r in rows)])
        _plot_task_planning_habitat(out / "task-planning-habitat.png", rows, command)
    print(f"wrote {out / 'task-planning-habitat.json'}, {out / 'task-planning-habitat.md'} and "
          f"{out / 'task-planning-habitat.png'}")
    return 0


def _check_habitat_plans(size: int, ours: dict[str, Any], plans: dict[str, Any]
                         ) -> dict[str, Any]:
    """Account for every difference between eaog's plan and Fast Downward's, or raise.

    eaog's actions must read as a valid plan of both PDDL problems (so the PDDL admits what
    the graph does), cost what the graph says, and use the same picks, places and cycles as
    every FD plan; FD's plans must be valid and no optimal one longer than a plan it could have
    found. What is left is drives, split into no-op drives, order and graph rules."""
    from eaog.deploy import peer_fd as fd

    problems = {rules: fd.habitat_problem(size, size, rules) for rules in (False, True)}
    real, noops = fd.habitat_plan_from_graph(problems[False], ours["executed"])
    for rules, problem in problems.items():
        plan, _ = fd.habitat_plan_from_graph(problem, ours["executed"])
        why = fd.validate_habitat_plan(problem, plan)
        if why:
            raise RuntimeError(f"eaog's Habitat plan for K={size} is no plan of the PDDL "
                               f"problem{' with graph rules' if rules else ''}: {why}")
    if fd.habitat_plan_cost(real) + noops != ours["cost"]:
        raise RuntimeError(f"K={size}: eaog's actions cost {fd.habitat_plan_cost(real)} + "
                           f"{noops} no-op drives in PDDL, but {ours['cost']:g} in the graph")
    counts = fd.habitat_counts(real)
    not_drives = {k: v for k, v in counts.items() if k != "navigate"}
    for key, result in plans.items():
        why = fd.validate_habitat_plan(problems[result.graph_rules], result.plan)
        if why:
            raise RuntimeError(f"{key}'s plan for K={size} is invalid: {why}")
        theirs = {k: v for k, v in result.counts.items() if k != "navigate"}
        if key != "fd_sat" and theirs != not_drives:
            raise RuntimeError(f"K={size}: {key} differs from eaog in more than drives: "
                               f"{theirs} against {not_drives}")
    length = {"eaog_real": len(real.actions)} | {k: r.plan_length for k, r in plans.items()}
    chain = [k for k in ("fd_opt", "fd_rules", "eaog_real") if k in length]
    if any(length[a] > length[b] for a, b in itertools.pairwise(chain)) or (
            "fd_opt" in length and "fd_sat" in length and length["fd_sat"] < length["fd_opt"]):
        raise RuntimeError(f"K={size}: an optimal plan is longer than another valid one: "
                           f"{length}")
    check: dict[str, Any] = {"eaog_noop_drives": noops, "eaog_real_actions": len(real.actions),
                             "eaog_real_drives": counts["navigate"],
                             "non_drive_actions": sum(not_drives.values())}
    if "fd_rules" in plans:
        check["order_drives"] = length["eaog_real"] - length["fd_rules"]
    if "fd_opt" in plans and "fd_rules" in plans:
        check["graph_rules_drives"] = length["fd_rules"] - length["fd_opt"]
    return check


_HABITAT_HEADER = ("| K | eaog actions (cost) | eaog plan [s] | eaog CLI [s] | FD opt actions "
                   "(cost) | FD opt solve [s] | FD opt total [s] | FD sat actions (cost) | FD sat "
                   "solve [s] | FD sat total [s] |", "|---|---|---|---|---|---|---|---|---|---|")

_HABITAT_CHECK_HEADER = ("| K | eaog | no-op drives | eaog without them (drives) | best order "
                         "under the graph's rules (drives) | FD opt (drives) | eaog - FD opt = "
                         "no-op + order + graph rules |", "|---|---|---|---|---|---|---|")


def _habitat_cells(row: dict[str, Any], key: str) -> list[str]:
    """One engine's cells: actions (cost), solve and total time, or its error once."""
    if f"{key}_actions" in row:
        partly = " (not every run: see json)" if f"{key}_note" in row else ""
        return [f"{row[f'{key}_actions']} ({row[f'{key}_cost']})",
                f"{row[f'{key}_solve_s']:.4f}{partly}", f"{row[f'{key}_total_s']:.4f}"]
    return [str(row.get(f"{key}_error", "-")), "-", "-"]


def _habitat_row(row: dict[str, Any]) -> str:
    cells = [str(row["size"]), f"{row['eaog_actions']} ({row['eaog_cost']:g})",
             f"{row['eaog_plan_s']:.4f}", f"{row['eaog_cli_s']:.4f}",
             *_habitat_cells(row, "fd_opt"), *_habitat_cells(row, "fd_sat")]
    return "| " + " | ".join(cells) + " |"


def _habitat_check_row(row: dict[str, Any]) -> str:
    if "eaog_noop_drives" not in row:
        return f"| {row['size']} | {row['eaog_actions']} | not checked (no Fast Downward) " \
               "| - | - | - | - |"

    def plan(key: str) -> str:
        if f"{key}_actions" not in row:
            return str(row.get(f"{key}_error", "-"))
        return f"{row[f'{key}_actions']} ({row[f'{key}_drives']})"

    if "fd_opt_actions" not in row:
        split = "- (no FD opt plan)"
    else:
        split = (f"{row['eaog_actions']} - {row['fd_opt_actions']} = "
                 f"{row['eaog_actions'] - row['fd_opt_actions']} = {row['eaog_noop_drives']} + ")
        if "graph_rules_drives" in row:
            split += f"{row['order_drives']} + {row['graph_rules_drives']}"
        else:  # the graph-rules problem was not solved: order and rules together
            split += (f"({row['eaog_real_actions'] - row['fd_opt_actions']}: order and graph "
                      "rules, not split)")
    return (f"| {row['size']} | {row['eaog_actions']} | {row['eaog_noop_drives']} | "
            f"{row['eaog_real_actions']} ({row['eaog_real_drives']}) | {plan('fd_rules')} | "
            f"{plan('fd_opt')} | {split} |")


def _plot_task_planning_habitat(path: Path, rows: list[dict[str, Any]], command: str) -> None:
    """Task-planning time against plan length on Habitat, eaog beside Fast Downward's optimal
    and satisficing engines, log-log; a timeout is drawn at the timeout, as an x."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(7.5, 4.6))
    series = (("eaog", "eaog_plan_s", "eaog, planning in process", "o-", "tab:blue"),
              ("eaog", "eaog_cli_s", "eaog, whole `eaog plan` command", "o--", "tab:blue"),
              ("fd_opt", "fd_opt_solve_s", "Fast Downward opt (A*, LM-cut), solve", "s-",
               "tab:red"),
              ("fd_sat", "fd_sat_solve_s", "Fast Downward sat (lama-first), solve", "^-",
               "tab:green"))
    for engine, key, label, style, colour in series:
        points = [(r[f"{engine}_actions"], r[key]) for r in rows if key in r]
        if points:
            axes.plot(*zip(*points, strict=True), style, color=colour, label=label)
        timeouts = [(r["eaog_actions"], _timeout_s(r[f"{engine}_error"])) for r in rows
                    if str(r.get(f"{engine}_error", "")).startswith("timeout")]
        if timeouts:
            axes.plot(*zip(*timeouts, strict=True), "x", color=colour, markersize=9,
                      label=f"{label.split(',')[0].split(' (')[0]}: timeout (at eaog's length)")
    for r in rows:
        axes.annotate(f"K={r['size']}", (r["eaog_actions"], r["eaog_plan_s"]),
                      textcoords="offset points", xytext=(0, 7), ha="center",
                      fontsize="x-small", color="grey")
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.xaxis.set_major_formatter("{x:g}")
    axes.xaxis.set_minor_formatter("{x:g}")
    axes.tick_params(axis="x", which="minor", labelsize="x-small")
    axes.set_xlabel("plan length (actions of each planner's own plan)")
    axes.set_ylabel("time [s] (median)")
    axes.set_title(f"Symbolic Habitat, samples = glassware = K: eaog's graph beside Fast "
                   f"Downward\n`{command}`", fontsize="small")
    axes.legend(fontsize="x-small")
    axes.grid(which="both", alpha=0.3)
    pictures.save(plt, figure, path)


def _timeout_s(error: str) -> float:
    """The seconds of a ``timeout (S s)`` cell."""
    return float(error.split("(", 1)[1].split()[0])

def _plot_hanoi(path: Path, rows: list[dict[str, Any]], mode: str) -> None:
    """Motion-planning time per arm against N, eaog's medians beside the paper's Table 1,
    on a log scale (``eaog bench hanoi``)."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(7.5, 4.2))
    disks = [r["disks"] for r in rows]
    for agent, colour in (("right_arm", "tab:blue"), ("left_arm", "tab:orange")):
        side = agent.split("_")[0]
        axes.plot(disks, [r[f"{agent}_mp_s"] for r in rows], "o-", color=colour,
                  label=f"eaog, {side} arm")
        paper = [(r["disks"], r["paper"][f"{side}_mp_s"]) for r in rows if r["paper"]]
        if paper:
            axes.plot(*zip(*paper, strict=True), "s--", color=colour, alpha=0.6,
                      label=f"paper, {side} arm")
    axes.set_yscale("log")
    axes.set_xticks(disks)
    axes.set_xlabel("disks N")
    axes.set_ylabel("motion planning per mission [s]")
    axes.set_title(f"Hanoi motion planning per arm ({mode}, medians of seeds "
                   f"{' '.join(map(str, rows[0]['seeds']))})")
    axes.legend(fontsize="small")
    axes.grid(which="both", alpha=0.3)
    pictures.save(plt, figure, path)


def _plot_stack(path: Path, rows: list[dict[str, Any]], modes: tuple[str, ...]) -> None:
    """Mission wall time per N and mode, bars side by side (``eaog bench stack``)."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(7.5, 4.2))
    width = 0.8 / len(modes)
    for k, mode in enumerate(modes):
        xs = [i + (k - (len(modes) - 1) / 2) * width for i in range(len(rows))]
        axes.bar(xs, [r[f"mission_{mode}_s"] for r in rows], width, label=mode.replace("_", "-"))
    axes.set_xticks(range(len(rows)), [f"N = {r['disks']}" for r in rows])
    axes.set_ylabel("mission wall time [s] (median)")
    axes.set_title(f"Hanoi on the stack and in one process, seed {rows[0]['seed']}, "
                   f"{rows[0]['runs']} runs each")
    axes.legend(fontsize="small")
    axes.grid(axis="y", alpha=0.3)
    pictures.save(plt, figure, path)


def hanoi_missions(disk_counts: list[int], seeds: list[int], out: Path,
                   stack: bool = False) -> int:
    """``eaog bench hanoi``: whole missions with geometry in the loop, in process or (with
    ``stack``) each on a stack brought up for it; the paper's Table 1 columns (d, TP, MP time
    and attempts per arm) beside the paper's figures; medians over the seeds. Writes
    ``hanoi.json``, ``hanoi.md`` and ``hanoi.png`` to ``out``."""
    import tempfile

    from eaog.deploy.mission import run_hanoi
    from eaog.deploy.profile import DEFAULT_PROFILE, load_profile, on_port
    from eaog.deploy.report import PAPER_TABLE_1

    folder = tempfile.TemporaryDirectory()
    mode = "stack" if stack else "in-process"

    def mission(disks: int, seed: int) -> Any:
        if not stack:
            return run_hanoi(disks, seed, in_process=True, progress=None)
        return run_hanoi(disks, seed, progress=None,  # on free ports, as eaog run's stack
                         profile=on_port(load_profile(DEFAULT_PROFILE), None),
                         record=Path(folder.name) / f"hanoi{disks}-s{seed}.mcap")

    rows: list[dict[str, Any]] = []
    header = ("| N | runs ok | d (optimum) | TP [s] | right MP [s] / attempts | "
              "left MP [s] / attempts | handovers | expansions | wall [s] | paper d | paper TP "
              "[s] | paper right MP [s] / att. | paper left MP [s] / att. |")
    lines = [header, "|" + "---|" * 13]
    print(header)
    for disks in disk_counts:
        runs = [mission(disks, seed) for seed in seeds]
        ok = [r for r in runs if r.success and r.final_state_ok]

        def med(values: list[float]) -> float:
            return statistics.median(values) if values else float("nan")

        row: dict[str, Any] = {
            "disks": disks, "seeds": seeds, "succeeded": len(ok), "mode": mode,
            "mission_s": med([r.mission_s for r in runs]),
            "depth": med([r.depth for r in runs]), "optimal_depth": runs[0].optimal_depth,
            "task_planning_s": med([r.task_planning_s for r in runs]),
            "handovers": med([r.handovers for r in runs]),
            "expansions": med([len(r.expansions) for r in runs]),
            "wall_s": med([r.wall_s for r in runs]),
            "perception_error_median_mm": med([r.perception_error_median_mm for r in runs]),
            "paper": PAPER_TABLE_1.get(disks),
            "runs": [msgspec.to_builtins(r) for r in runs],
        }
        for agent in ("right_arm", "left_arm"):
            row[f"{agent}_mp_s"] = med([r.agents[agent].mp_time_s for r in runs])
            row[f"{agent}_attempts"] = med([r.agents[agent].mp_attempts for r in runs])
            row[f"{agent}_failures"] = med([r.agents[agent].mp_failures for r in runs])
        rows.append(row)
        line = _hanoi_row(row)
        lines.append(line)
        print(line, flush=True)
        where = ("on the service stack (the shipped profile, brought up for each mission, "
                 "recorder on)" if stack else "in process (the profile's services composed in "
                 "one process over the in-process network; `eaog bench stack` compares it "
                 "with the stack)")
        write_results(out, "hanoi", rows,
               f"`eaog bench hanoi --disks {' '.join(map(str, disk_counts))} --seeds "
               f"{' '.join(map(str, seeds))}{' --stack' if stack else ''}`: medians over the "
               f"seeds, {pictures.machine()}, each mission {where}. d = "
               "network depth (the optimum 2^N - 1 in brackets); TP = task planning "
               "(network expansion + Graph Net Search); MP = motion planning (OMPL solve and "
               "path validation, summed over the planner's replies) and attempts (plan "
               "requests that reached planning) per arm; wall = the whole run with start-up "
               "(mission = the Task Planner's run from first decision to goal, in the json). "
               "Paper = Mastrogiovanni & Thomas, Table 1.", lines)
        _plot_hanoi(out / "hanoi.png", rows, mode)
    folder.cleanup()
    print(f"wrote {out / 'hanoi.json'}, {out / 'hanoi.md'} and {out / 'hanoi.png'}")
    return 0 if all(r["succeeded"] == len(seeds) for r in rows) else 1


def _hanoi_row(row: dict[str, Any]) -> str:
    paper = row["paper"] or {}

    def p(key: str) -> str:
        return f"{paper[key]:g}" if key in paper else "-"

    return (f"| {row['disks']} | {row['succeeded']}/{len(row['seeds'])} | {row['depth']:g} "
            f"({row['optimal_depth']}) | {row['task_planning_s']:.3f} | "
            f"{row['right_arm_mp_s']:.2f} / {row['right_arm_attempts']:g} | "
            f"{row['left_arm_mp_s']:.2f} / {row['left_arm_attempts']:g} | {row['handovers']:g} | "
            f"{row['expansions']:g} | {row['wall_s']:.1f} | {p('d')} | {p('tp_s')} | "
            f"{p('right_mp_s')} / {p('right_attempts')} | {p('left_mp_s')} / "
            f"{p('left_attempts')} |")


def habitat_missions(seeds: list[int], params: dict[str, int], out: Path) -> int:
    """``eaog bench habitat``: whole Habitat missions (in process), the paper's Table 2
    columns beside ours, one row per seed and the medians. Writes ``habitat.{json,md,png}``
    to ``out`` after each mission."""
    from eaog.deploy.mission import run_task
    from eaog.deploy.report import PAPER_TABLE_2, TaskRun

    agents = ("right_arm", "left_arm", "base")
    header = ("| seed | ok | final checks | expansion [s] | search [s] | right arm MP [s] / "
              "att. | left arm MP [s] / att. | base MP [s] / att. | total [s] | per action "
              "[s] | actions | navigations | alternatives | expansions | wall [s] |")
    lines = [header, "|" + "---|" * 15]
    print(header)
    rows: list[dict[str, Any]] = []
    for seed in seeds:
        run = run_task("habitat", params, seed, in_process=True, progress=None)
        assert isinstance(run, TaskRun)
        mp = {a: run.agents.get(a) for a in agents}
        row: dict[str, Any] = {
            "seed": seed, "succeeded": run.success and run.final_state_ok,
            "checks_ok": sum(c.ok for c in run.checks), "checks": len(run.checks),
            "expansion_s": run.expansion_s, "search_s": run.search_s,
            **{f"{a}_mp_s": m.mp_time_s if m else 0.0 for a, m in mp.items()},
            **{f"{a}_attempts": m.mp_attempts if m else 0 for a, m in mp.items()},
            "total_s": run.planning_total_s, "per_action_s": run.planning_per_action_s,
            "actions": run.actions_executed, "navigations": run.navigations,
            "alternatives": len(run.alternatives), "expansions": len(run.expansions),
            "wall_s": run.wall_s, "run": msgspec.to_builtins(run)}
        rows.append(row)
        line = (f"| {seed} | {'yes' if row['succeeded'] else 'NO'} | {row['checks_ok']}/"
                f"{row['checks']} | {row['expansion_s']:.3f} | {row['search_s']:.3f} | "
                + " | ".join(f"{row[f'{a}_mp_s']:.2f} / {row[f'{a}_attempts']}" for a in agents)
                + f" | {row['total_s']:.2f} | {row['per_action_s']:.3f} | {row['actions']} | "
                f"{row['navigations']} | {row['alternatives']} | {row['expansions']} | "
                f"{row['wall_s']:.1f} |")
        lines.append(line)
        print(line, flush=True)
        summary = _habitat_summary(rows, PAPER_TABLE_2, agents)
        write_results(out, "habitat", rows,
               f"`eaog bench habitat --seeds {' '.join(map(str, seeds))}"
               + "".join(f" --param {k}={v}" for k, v in params.items())
               + f"`: Habitat missions with {params or 'the defaults'}, one "
               f"per seed, in process, {pictures.machine()}. MP = motion planning (OMPL solve "
               "and path validation, summed over each planner's replies) and attempts (plan "
               "requests that reached planning); total = expansion + Graph Net Search + every "
               "agent's MP (what the paper's Table 2 adds up to 505 s); per action = total / "
               "executed actions; final checks = the scene's goals on the robot's ground truth "
               "and the KB. Paper = Mastrogiovanni & Thomas, Table 2 (means).",
               [*lines, "", _habitat_median_line(summary, PAPER_TABLE_2, agents)],
               {"params": params, "seeds": seeds, "paper": PAPER_TABLE_2, "median": summary})
        _plot_habitat(out / "habitat.png", summary, PAPER_TABLE_2, agents, len(rows))
    print(_habitat_median_line(_habitat_summary(rows, PAPER_TABLE_2, agents), PAPER_TABLE_2,
                               agents))
    print(f"wrote {out / 'habitat.json'}, {out / 'habitat.md'} and {out / 'habitat.png'}")
    return 0 if all(r["succeeded"] for r in rows) else 1


def _plot_habitat(path: Path, summary: dict[str, Any], paper: dict[str, float],
                  agents: tuple[str, ...], runs: int) -> None:
    """The paper's Table 2 components beside eaog's medians, log scale (``bench habitat``)."""
    plt = pictures.pyplot()
    if plt is None:
        return
    keys = ["expansion_s", "search_s", *(f"{a}_mp_s" for a in agents), "total_s"]
    labels = ["expansion", "graph search", *(f"{a.replace('_', ' ')} MP" for a in agents),
              "total"]
    figure, axes = plt.subplots(figsize=(8.5, 4.2))
    xs = range(len(keys))
    floor = 1e-4  # a zero (nothing to plan) drawn at the axis' foot, not lost on a log scale
    axes.bar([x - 0.2 for x in xs], [max(summary[k], floor) for k in keys], 0.4,
             label=f"eaog (median of {runs}, in process)")
    axes.bar([x + 0.2 for x in xs], [paper[k] for k in keys], 0.4, label="paper, Table 2",
             alpha=0.7)
    axes.set_yscale("log")
    axes.set_xticks(list(xs), labels, fontsize="small")
    axes.set_ylabel("time per mission [s]")
    axes.set_title(f"Habitat lab: planning time by part ({summary['succeeded']} of {runs} "
                   "missions right on ground truth)")
    axes.legend(fontsize="small")
    axes.grid(axis="y", which="both", alpha=0.3)
    pictures.save(plt, figure, path)


def _habitat_summary(rows: list[dict[str, Any]], paper: dict[str, float],
                     agents: tuple[str, ...]) -> dict[str, Any]:
    def med(key: str) -> float:
        return float(statistics.median(r[key] for r in rows))

    summary: dict[str, Any] = {
        "succeeded": sum(r["succeeded"] for r in rows), "runs": len(rows),
        **{k: med(k) for k in ("expansion_s", "search_s", "total_s", "per_action_s",
                               "wall_s", *(f"{a}_mp_s" for a in agents))}}
    summary["total_vs_paper"] = summary["total_s"] / paper["total_s"]
    return summary


def _habitat_median_line(summary: dict[str, Any], paper: dict[str, float],
                         agents: tuple[str, ...]) -> str:
    ours = ", ".join(f"{a} {summary[f'{a}_mp_s']:.2f} s (paper {paper[f'{a}_mp_s']} s)"
                     for a in agents)
    return (f"Medians: {summary['succeeded']}/{summary['runs']} succeeded on ground truth; "
            f"expansion {summary['expansion_s']:.3f} s (paper {paper['expansion_s']} s), "
            f"search {summary['search_s']:.3f} s (paper {paper['search_s']} s), motion "
            f"planning {ours}; total {summary['total_s']:.2f} s = "
            f"1/{1 / summary['total_vs_paper']:.0f} of the paper's {paper['total_s']:g} s; "
            f"{summary['per_action_s']:.3f} s per executed action.")


def request_reply(calls: int, delays_s: list[float], out: Path) -> int:
    """``eaog bench rpc``: request/reply round trips through a real router on loopback (KbQuery
    -> KbSnapshot, the smallest call of the loop): direct through a router as the stack runs
    it (authentication and ACL on), direct through an open router (the cost of security, as
    a ratio measured in the same run), and through the delay proxy. Writes
    ``rpc.{json,md,png}`` to ``out``."""
    import tempfile

    from eaog.deploy.delay_proxy import DelayProxy
    from eaog.protocol import keys
    from eaog.services.transport.access import AccessFolder

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as folder:
        access = AccessFolder.create(Path(folder) / "access",
                                     ["knowledge_base", keys.OPERATOR])
        secured = ["--users", str(access.users), "--acl", str(access.acl)]
        with _router(secured) as port, _kb_server(port, access) as _:
            rows.append(_round_trips("direct, authenticated + ACL", port, calls, access))
            for delay in delays_s:
                with DelayProxy(("127.0.0.1", 0), ("127.0.0.1", port), delay_s=delay) as proxy:
                    rows.append(_round_trips(f"proxy {delay:g} s one-way", proxy.port,
                                             max(3, min(calls, 5)) if delay else calls,
                                             access))
        with _router([]) as port, _kb_server(port, None) as _:
            rows.append(_round_trips("direct, open router", port, calls, None))
    open_ms = rows[-1]["median_ms"]
    for row in rows:
        row["vs_open"] = row["median_ms"] / open_ms
    table = ["| link | calls | median [ms] | min [ms] | max [ms] | median / open |",
             "|---|---|---|---|---|---|"]
    table += [f"| {r['link']} | {r['calls']} | {r['median_ms']:.2f} | {r['min_ms']:.2f} | "
              f"{r['max_ms']:.2f} | {r['vs_open']:.2f} |" for r in rows]
    command = f"eaog bench rpc --calls {calls} --delays {' '.join(f'{d:g}' for d in delays_s)}"
    write_results(
        out, "rpc", rows, f"`{command}`, {pictures.machine()}: KbQuery -> KbSnapshot round "
        "trips (Node.call "
        "to Node.serve, two sessions in this one process) through a real router on "
        "loopback: as the stack runs it (user/password authentication and the ACL made "
        "from the key table), through the delay proxy adding a one-way delay each way "
        "(fewer calls when delayed), and through an open router; ratios to the open "
        "router's median, from the same run.", table)
    _plot_rpc(out / "rpc.png", rows, command)
    print("\n".join(table))
    return 0


def _plot_rpc(path: Path, rows: list[dict[str, Any]], command: str) -> None:
    """Median round trip per link with its range, log scale (``eaog bench rpc``)."""
    plt = pictures.pyplot()
    if plt is None:
        return
    figure, axes = plt.subplots(figsize=(8.5, 4.2))
    medians = [r["median_ms"] for r in rows]
    low = [r["median_ms"] - r["min_ms"] for r in rows]
    high = [r["max_ms"] - r["median_ms"] for r in rows]
    axes.bar(range(len(rows)), medians, yerr=[low, high], capsize=4, color="tab:blue")
    for x, median in enumerate(medians):
        axes.annotate(f"{median:.2f} ms", (x, median), textcoords="offset points",
                      xytext=(8, 2), fontsize="x-small")
    axes.set_yscale("log")
    axes.set_xticks(range(len(rows)), [r["link"].replace(", ", ",\n") for r in rows],
                    fontsize="x-small")
    axes.set_ylabel("round trip [ms] (median; bar: min to max)")
    axes.set_title(f"Request/reply on loopback through the router\n`{command}`",
                   fontsize="small")
    axes.grid(axis="y", which="both", alpha=0.3)
    pictures.save(plt, figure, path)


@contextlib.contextmanager
def _router(args: list[str]) -> Iterator[int]:
    """A router process on a free loopback port with ``args``; yields the port."""
    from eaog.deploy.profile import free_loopback_port

    port = free_loopback_port()
    router = subprocess.Popen([sys.executable, "-m", "eaog.services.transport.router",
                               "--listen", f"tcp/127.0.0.1:{port}", *args],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert router.stdout is not None
        if not router.stdout.readline().startswith("eaog router ready"):
            raise RuntimeError("the router did not start")
        yield port
    finally:
        router.terminate()
        router.wait(10)


def _config(port: int, access: Any, identity: str) -> Any:
    from eaog.services.transport import TransportConfig

    return TransportConfig(connect=(f"tcp/127.0.0.1:{port}",), credentials=None
                           if access is None else str(access.credentials(identity)))


@contextlib.contextmanager
def _kb_server(port: int, access: Any) -> Iterator[Any]:
    """A session serving KB queries as the knowledge base does (its identity)."""
    from eaog.protocol import keys
    from eaog.protocol.messages import KbQuery, KbSnapshot, Stamp
    from eaog.services.transport import Node

    with Node(_config(port, access, "knowledge_base"), name="knowledge_base") as server:
        def answer(query: KbQuery) -> KbSnapshot:
            return KbSnapshot(revision=query.min_revision, stamp=Stamp(0))

        server.serve(keys.KB_QUERY, answer)
        server.declare_alive("knowledge_base")
        yield server


def _round_trips(label: str, port: int, calls: int, access: Any) -> dict[str, Any]:
    from eaog.protocol import keys
    from eaog.protocol.keys import CallPolicy
    from eaog.protocol.messages import KbQuery
    from eaog.services.transport import Node

    with Node(_config(port, access, keys.OPERATOR), name="bench-client") as client:
        client.wait_for(["knowledge_base"], 60)
        times = []
        for i in range(calls):
            began = time.perf_counter()
            client.call(keys.KB_QUERY, KbQuery(request_id=f"{label}-{i}"),
                        policy=CallPolicy(deadline_s=30))
            times.append(time.perf_counter() - began)
    return {"link": label, "calls": calls, "median_ms": 1e3 * statistics.median(times),
            "min_ms": 1e3 * min(times), "max_ms": 1e3 * max(times)}


def viewer_cost(disks: int, seed: int, runs: int, out: Path) -> int:
    """``eaog bench viewer``: the same Hanoi mission on the shipped stack with its viewer and
    on the same stack without it, in turn, ``runs`` times each: the mission's and the whole
    run's medians and their ratio (the viewer only subscribes, so the ratio should be 1
    within the machine's noise), and the messages the viewer published. Writes
    ``viewer.json`` and ``viewer.md`` to ``out``."""
    import tempfile

    from eaog.deploy.mission import VIEWER, run_hanoi
    from eaog.deploy.profile import DEFAULT_PROFILE, free_loopback_port, load_profile
    from eaog.deploy.report import HanoiRun

    base = load_profile(DEFAULT_PROFILE)
    without = tuple(s for s in base.services if s.name != VIEWER)
    results: dict[str, list[HanoiRun]] = {"viewer": [], "no_viewer": []}
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as folder:
        for k in range(runs):
            for mode, services in (("viewer", base.services), ("no_viewer", without)):
                router = msgspec.structs.replace(
                    base.router, listen=(f"tcp/127.0.0.1:{free_loopback_port()}",))
                variables = dict(base.variables, viewer_port=str(free_loopback_port()))
                spec = msgspec.structs.replace(base, router=router, services=services,
                                               variables=variables)
                results[mode].append(run_hanoi(
                    disks, seed, profile=spec, progress=None,
                    record=Path(folder) / f"hanoi{disks}-{mode}-{k}.mcap"))
    row: dict[str, Any] = {"disks": disks, "seed": seed, "runs": runs}
    for mode, done in results.items():
        row[f"{mode}_ok"] = sum(r.success and r.final_state_ok for r in done)
        row[f"mission_{mode}_s"] = statistics.median(r.mission_s for r in done)
        row[f"whole_{mode}_s"] = statistics.median(r.wall_s for r in done)
        row[f"mission_{mode}_all_s"] = [r.mission_s for r in done]
        row[f"whole_{mode}_all_s"] = [r.wall_s for r in done]
        row[f"{mode}_messages"] = [[r.messages.sent, r.messages.recorded] if r.messages
                                   else None for r in done]
        row[f"{mode}_all_recorded"] = all(r.messages is not None
                                          and r.messages.sent == r.messages.recorded
                                          for r in done)
    row["mission_ratio"] = row["mission_viewer_s"] / row["mission_no_viewer_s"]
    row["whole_ratio"] = row["whole_viewer_s"] / row["whole_no_viewer_s"]
    row["viewer_sent"] = statistics.median(
        (r.messages.by_service.get(VIEWER, 0) if r.messages else 0) for r in results["viewer"])
    header = ("| N | runs ok: viewer / none | mission [s]: viewer / none | ratio | whole run "
              "[s]: viewer / none | ratio | viewer's messages | sent = recorded |")
    line = (f"| {disks} | {row['viewer_ok']} / {row['no_viewer_ok']} of {runs} | "
            f"{row['mission_viewer_s']:.2f} / {row['mission_no_viewer_s']:.2f} | "
            f"{row['mission_ratio']:.3f} | {row['whole_viewer_s']:.2f} / "
            f"{row['whole_no_viewer_s']:.2f} | {row['whole_ratio']:.3f} | "
            f"{row['viewer_sent']:.0f} | "
            f"{'yes' if row['viewer_all_recorded'] and row['no_viewer_all_recorded'] else 'NO'} |")
    print(header)
    print(line)
    write_results(out, "viewer", [row],
                  f"`eaog bench viewer --disks {disks} --seed {seed} --runs {runs}`: medians "
                  f"of {runs} runs of each, in turn, {pictures.machine()}. viewer = the shipped "
                  "stack (its viewer publishing the robot, the world, the motions and the "
                  "network for Foxglove); none = the same stack without the viewer.",
                  [header, "|" + "---|" * 8, line])
    print(f"wrote {out / 'viewer.json'} and {out / 'viewer.md'}")
    return 0 if row["viewer_ok"] == row["no_viewer_ok"] == runs else 1


def stack_vs_in_process(disk_counts: list[int], seed: int, runs: int, out: Path) -> int:
    """``eaog bench stack``: the same mission (same N, same seed) in one process and on the
    stack (eight service processes over Zenoh, recorder on), in turn, ``runs`` times each;
    medians and ratios to in-process. Modes: ``in_process`` (the TMP Interface plans each
    hyper-arc ahead); ``stack``, the shipped profile (the OS places every process; the TMP
    Interface also plans the hyper-arcs named next while the robot executes) brought up by
    the run and taken down after; ``hyperarc``, the same planning only each hyper-arc ahead
    (``eaog run --plan-ahead hyperarc``); ``sequential``, the same with plan-ahead off
    (``--plan-ahead off``); ``pinned``, the same with every service on CPU 0; ``connect``, the
    shipped stack already up, the run connecting to it (its start and stop not timed). Two
    figures per run: the Task Planner's mission time (first decision to goal) and the whole
    run (the command's work: start-up, and for ``stack`` bringing every process up and
    down). And whether every run of every mode made the same decisions (executed actions and
    failed alternatives, in order). Writes ``stack.json``, ``stack.md`` and ``stack.png``
    to ``out``."""
    import io
    import tempfile

    from eaog.deploy.mission import run_hanoi
    from eaog.deploy.profile import DEFAULT_PROFILE, ProfileSpec, free_loopback_port, load_profile
    from eaog.deploy.report import HanoiRun
    from eaog.deploy.supervisor import Supervisor

    base = load_profile(DEFAULT_PROFILE)
    pinned = tuple(msgspec.structs.replace(s, cpus=(0,)) for s in base.services)
    modes = ("in_process", "stack", "hyperarc", "sequential", "pinned", "connect")
    header = ("| N | runs ok | mission [s]: in-process / stack / hyperarc / sequential / pinned "
              "/ connect | mission ratio to in-process: stack / hyperarc / sequential / pinned "
              "/ connect | whole run [s]: in-process / stack / connect | same decisions | "
              "sent = recorded |")
    lines = [header, "|" + "---|" * 7]
    print(header)
    rows: list[dict[str, Any]] = []
    out.mkdir(parents=True, exist_ok=True)

    def med(values: list[float]) -> float:
        return statistics.median(values) if values else float("nan")

    def profile(services: tuple[Any, ...]) -> ProfileSpec:
        router = msgspec.structs.replace(
            base.router, listen=(f"tcp/127.0.0.1:{free_loopback_port()}",))
        return msgspec.structs.replace(base, router=router, services=services)

    def decisions(run: HanoiRun) -> str:
        return json.dumps([run.moves, run.expansions,
                           [(a["graph"], a["hyperarc"], a["reason"]) for a in run.alternatives]],
                          sort_keys=True)

    with tempfile.TemporaryDirectory() as folder:
        for disks in disk_counts:
            results: dict[str, list[HanoiRun]] = {mode: [] for mode in modes}
            for k in range(runs):
                results["in_process"].append(run_hanoi(disks, seed, in_process=True,
                                                       progress=None))
                for mode, services, ahead in (("stack", base.services, None),
                                              ("hyperarc", base.services, "hyperarc"),
                                              ("sequential", base.services, "off"),
                                              ("pinned", pinned, None)):
                    results[mode].append(run_hanoi(
                        disks, seed, profile=profile(services), progress=None,
                        record=Path(folder) / f"hanoi{disks}-{mode}-{k}.mcap",
                        plan_ahead=ahead))
                spec = profile(base.services)
                variables = {"disks": str(disks), "seed": str(seed),
                             "record": str(Path(folder) / f"hanoi{disks}-connect-{k}.mcap")}
                with Supervisor(spec, output=io.StringIO(), variables=variables):
                    results["connect"].append(run_hanoi(
                        disks, seed, connect=spec.router.endpoint, progress=None))
            row: dict[str, Any] = {"disks": disks, "seed": seed, "runs": runs}
            for mode, done in results.items():
                row[f"{mode}_ok"] = sum(r.success and r.final_state_ok for r in done)
                row[f"mission_{mode}_s"] = med([r.mission_s for r in done])
                row[f"whole_{mode}_s"] = med([r.wall_s for r in done])
                row[mode] = [msgspec.to_builtins(r) for r in done]
            for mode in modes[1:]:
                row[f"mission_{mode}_ratio"] = (row[f"mission_{mode}_s"]
                                                / row["mission_in_process_s"])
                row[f"whole_{mode}_ratio"] = row[f"whole_{mode}_s"] / row["whole_in_process_s"]
            row["same_decisions"] = len({decisions(r) for done in results.values()
                                         for r in done}) == 1
            row["all_recorded"] = all(
                r.messages is not None and r.messages.sent == r.messages.recorded
                for mode in modes[1:] for r in results[mode])
            rows.append(row)
            line = (f"| {disks} | " + " / ".join(f"{row[f'{m}_ok']}" for m in modes)
                    + f" of {runs} | "
                    + " / ".join(f"{row[f'mission_{m}_s']:.2f}" for m in modes) + " | "
                    + " / ".join(f"{row[f'mission_{m}_ratio']:.3f}" for m in modes[1:]) + " | "
                    + " / ".join(f"{row[f'whole_{m}_s']:.2f}"
                                 for m in ("in_process", "stack", "connect"))
                    + f" | {'yes' if row['same_decisions'] else 'NO'}"
                    + f" | {'yes' if row['all_recorded'] else 'NO'} |")
            lines.append(line)
            print(line, flush=True)
            write_results(out, "stack", rows,
                   f"`eaog bench stack --disks {' '.join(map(str, disk_counts))} --seed {seed} "
                   f"--runs {runs}`: medians of {runs} runs of each mode in turn, "
                   f"{pictures.machine()}. Mission = the Task Planner's run from first decision to "
                   "goal; whole run = the command's work: start-up, and for `stack` bringing "
                   "every process up and down. in-process = the profile's services composed "
                   "in one process over the in-process network (no recorder; the TMP "
                   "Interface plans each hyper-arc ahead); stack = the shipped profile (the OS "
                   "places every process, the TMP Interface also plans the hyper-arcs named "
                   "next while the robot executes), brought up by the run; hyperarc = the same "
                   "planning only each hyper-arc ahead (`eaog run --plan-ahead hyperarc`); "
                   "sequential = the same with plan-ahead off (`--plan-ahead off`); pinned = "
                   "the same with every service on CPU 0; "
                   "connect = the shipped stack already up. Same decisions = every run of "
                   "every mode executed the same actions and struck out the same "
                   "alternatives, in the same order.", lines)
            _plot_stack(out / "stack.png", rows, modes)
    print(f"wrote {out / 'stack.json'}, {out / 'stack.md'} and {out / 'stack.png'}")
    ok = all(r[f"{m}_ok"] == runs for r in rows for m in modes)
    return 0 if ok else 1
