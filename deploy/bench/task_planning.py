"""``eaog bench task-planning``: the task planner alone, beside a peer planner.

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
(:func:`eaog.deploy.bench.habitat_pddl.habitat_problem`), plan lengths checked: what its files
say is ``_HABITAT_NOTES``.
"""

from __future__ import annotations

import itertools
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from eaog.deploy.bench import pictures, write_results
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
    from eaog.deploy.bench import peer_fd as fd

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
same lab written as PDDL with the graph's own actions
(`eaog.deploy.bench.habitat_pddl.habitat_problem`: navigate, pick, place with either arm,
sterilise, incubate). Symbolic: every action succeeds,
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
            "executed": [(a.name, [(str(x.kind), x.agent, dict(x.params)) for x in a.actions])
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
    from eaog.deploy.bench import peer_fd as fd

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
    from eaog.deploy.bench import habitat_pddl as pddl
    from eaog.deploy.bench import peer_fd as fd

    problems = {rules: pddl.habitat_problem(size, size, rules) for rules in (False, True)}
    real, noops = pddl.habitat_plan_from_graph(problems[False], ours["executed"])
    for rules, problem in problems.items():
        plan, _ = pddl.habitat_plan_from_graph(problem, ours["executed"])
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

