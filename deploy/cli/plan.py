"""``eaog plan``: a mission on the AND/OR graph network, symbolic feasibility only."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import msgspec

from eaog.deploy.cli.args import param, positive, print_problems, probability, verb


def add_parser(verbs: Any) -> None:
    plan = verb(verbs, "plan", "plan a mission on the AND/OR graph network (no geometry)")
    plan.add_argument("task", help="a shipped graph (hanoi, habitat) or a graph file path")
    plan.add_argument("--task-only", action="store_true",
                      help="symbolic feasibility: no geometry, no motion planning (required: "
                      "geometry in the loop is `eaog run`)")
    plan.add_argument("--disks", type=positive, help="shorthand for --param disks=N")
    plan.add_argument("--param", action="append", type=param, default=[],
                      metavar="NAME=INT", help="set a graph parameter (repeatable)")
    plan.add_argument("--json", nargs="?", const="-", metavar="FILE",
                      help="write the report as JSON (to stdout without FILE)")
    plan.add_argument("--infeasible-prob", type=probability, default=0.0, metavar="P",
                      help="each action is infeasible with probability P (seeded)")
    plan.add_argument("--seed", type=int, default=0, help="seed of --infeasible-prob")
    plan.add_argument("--fail", action="append", default=[], metavar="GLOB[#K]",
                      help="make actions whose label matches GLOB infeasible (the first K "
                      "times only with #K), e.g. 'place(*rodC*)@right_arm' (repeatable)")
    plan.add_argument("--max-depth", type=positive,
                      help="give up when the network has this many graphs")
    plan.set_defaults(func=run, check=lambda args: check(plan, args))


def check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.disks is not None:
        args.param.append(("disks", args.disks))
    if not args.task_only:
        parser.error("planning with geometry in the loop is `eaog run TASK`; `eaog plan` "
                     "needs --task-only")


def run(args: argparse.Namespace) -> int:
    from eaog.graphs.check import check_file
    from eaog.graphs.spec import load, resolve_graph
    from eaog.services.task_planner.planner import TaskPlanner
    from eaog.services.task_planner.symbolic import FailRule, SymbolicFeasibility

    try:
        path = resolve_graph(args.task)
        rules = [FailRule.parse(text) for text in args.fail]
    except (FileNotFoundError, ValueError) as error:
        print(f"eaog plan: {error}", file=sys.stderr)
        return 2
    if print_problems(check_file(path)):
        return 2
    feasibility = SymbolicFeasibility(rules, args.infeasible_prob, args.seed)
    try:
        planner = TaskPlanner(load(path), feasibility, dict(args.param), args.max_depth)
    except ValueError as error:
        print(f"eaog plan: {error}", file=sys.stderr)
        return 2
    report = planner.run()
    result: dict[str, Any] = msgspec.to_builtins(report)
    if planner.domain is not None:
        domain = planner.domain
        result["moves"] = [domain.summarise(s.binding, s.agents) for s in report.stages]
        result["optimal_depth"] = domain.optimal_depth(planner.params)
    if args.json is not None:
        text = json.dumps(result, indent=None if args.json == "-" else 2)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n", encoding="utf-8")
    if args.json != "-":
        _print_summary(result)
    return 0 if report.success else 1


def _print_summary(result: dict[str, Any]) -> None:
    params = " ".join(f"{k}={v}" for k, v in result["parameters"].items())
    verdict = "reached the goal" if result["success"] else f"FAILED: {result['message']}"
    print(f"{result['task']} ({params}): {verdict}")
    optimum = f" (optimum {result['optimal_depth']})" if "optimal_depth" in result else ""
    print(f"  network depth {result['depth']}{optimum}, {result['actions_executed']} actions, "
          f"{len(result['alternatives'])} alternatives taken, "
          f"{len(result['expansions'])} expansions")
    print(f"  task planning {result['task_planning_s'] * 1e3:.1f} ms (expansion "
          f"{result['expansion_s'] * 1e3:.1f} ms, search {result['search_s'] * 1e3:.1f} ms)")
    for i, move in enumerate(result.get("moves", [])[:20], 1):
        print(f"  {i:3d}. disk {move['disk']} {move['from']} -> {move['to']}  "
              f"by {' + '.join(move['agents'])}")
    if len(result.get("moves", [])) > 20:
        print(f"  ... {len(result['moves']) - 20} more moves")
