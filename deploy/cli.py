"""The ``eaog`` command. Parsing and validation are separate from running, so tests can call
them without running anything; each verb is a small function over validated arguments."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import msgspec

from eaog.services.program import SERVICE_PROGRAMS

#: ``eaog service NAME``: the router, and every service program.
SERVICES = ("router", *SERVICE_PROGRAMS)


def _param(text: str) -> tuple[str, int]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=INT, got {text!r}")
    try:
        return name, int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"parameter {name!r}: {value!r} is not an integer") \
            from None


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"{value} is not a probability in [0, 1)")
    return value


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="eaog", description="Task and motion planning on expanding AND/OR graphs.")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    graph = verbs.add_parser("graph", help="check and draw graph files")
    graph_verbs = graph.add_subparsers(dest="graph_verb", required=True, metavar="ACTION")
    check = graph_verbs.add_parser("check", help="validate graph files; FILE:LINE: on errors")
    check.add_argument("paths", nargs="+", metavar="PATH",
                       help="graph files, or folders searched for *.toml")
    render = graph_verbs.add_parser("render", help="draw a graph file for review")
    render.add_argument("path", metavar="FILE")
    render.add_argument("-o", "--output", required=True, type=Path,
                        help="picture to write: .svg, .png, .pdf (Graphviz), .dot or .mmd")
    render.add_argument("--format", choices=("svg", "png", "pdf", "dot", "mmd"),
                        help="override the format the suffix implies")
    render.add_argument("--param", action="append", type=_param, default=[],
                        metavar="NAME=INT", help="set a graph parameter (repeatable)")

    plan = verbs.add_parser("plan", help="plan a mission on the AND/OR graph network")
    plan.add_argument("task", help="a shipped graph (hanoi, habitat) or a graph file path")
    plan.add_argument("--task-only", action="store_true",
                      help="symbolic feasibility: no geometry, no motion planning")
    plan.add_argument("--disks", type=_positive, help="shorthand for --param disks=N")
    plan.add_argument("--param", action="append", type=_param, default=[],
                      metavar="NAME=INT", help="set a graph parameter (repeatable)")
    plan.add_argument("--json", nargs="?", const="-", metavar="FILE",
                      help="write the report as JSON (to stdout without FILE)")
    plan.add_argument("--infeasible-prob", type=_probability, default=0.0, metavar="P",
                      help="each action is infeasible with probability P (seeded)")
    plan.add_argument("--seed", type=int, default=0, help="seed of --infeasible-prob")
    plan.add_argument("--fail", action="append", default=[], metavar="GLOB[#K]",
                      help="make actions whose label matches GLOB infeasible (the first K "
                      "times only with #K), e.g. 'place(*rodC*)@right_arm' (repeatable)")
    plan.add_argument("--max-depth", type=_positive,
                      help="give up when the network has this many graphs")

    run = verbs.add_parser("run", help="run a mission with geometry in the loop")
    run.add_argument("task", choices=("hanoi",), help="the benchmark to run")
    run.add_argument("--disks", type=_positive, default=3, help="number of disks (1-6)")
    run.add_argument("--seed", type=int, help="seed of IK restarts and planners (default 0; "
                     "with --connect, the running stack's)")
    run.add_argument("--in-process", action="store_true",
                     help="the profile's services composed in this process over an "
                     "in-process network (default: the service stack, one process per "
                     "service over Zenoh)")
    run.add_argument("--connect", metavar="ENDPOINT",
                     help="run on the stack whose router is at ENDPOINT (default: bring one "
                     "up from --profile for this run and take it down after)")
    run.add_argument("--profile", type=Path, metavar="FILE",
                     help="the stack's services: brought up, composed with --in-process, or "
                     "expected with --connect (default deploy/profiles/local.toml)")
    run.add_argument("--record", type=Path, metavar="FILE.mcap",
                     help="where the stack brought up records (default "
                     "recordings/hanoiN-sS-TIME.mcap; never overwritten); --in-process "
                     "records only when given")
    run.add_argument("--gui", action="store_true", help="show the robot (needs a display)")
    run.add_argument("--json", metavar="FILE", help="write the report as JSON to FILE ('-': "
                     "stdout)")
    run.add_argument("--quiet", action="store_true", help="no progress lines")

    service = verbs.add_parser("service", help="run one process of the stack (the rest of the "
                               "command line is the service's own options)", add_help=False)
    service.add_argument("name", choices=sorted(SERVICES), help="which service")
    service.add_argument("service_args", nargs=argparse.REMAINDER,
                         help="its options, e.g. --connect tcp/127.0.0.1:7447 (see NAME --help)")
    up = verbs.add_parser("up", help="start the stack from a profile (the supervisor)",
                          add_help=False)
    up.add_argument("supervisor_args", nargs=argparse.REMAINDER,
                    help="the supervisor's options, e.g. --profile deploy/profiles/local.toml")

    replay = verbs.add_parser(
        "replay", add_help=False,
        help="republish a recording on Zenoh with its timing (--rate, --topics, "
        "--start-offset, --loop), or with --redecide re-run the Task Planner against the "
        "recorded feasibility answers and say whether every decision matches")
    replay.add_argument("replay_args", nargs=argparse.REMAINDER,
                        help="FILE.mcap and options (see eaog replay --help)")
    inspect = verbs.add_parser("inspect", help="summarise an MCAP recording and rebuild "
                               "its mission's metrics")
    inspect.add_argument("path", type=Path, metavar="FILE.mcap")
    recover = verbs.add_parser("recover", help="rewrite a cut-short MCAP file as a whole one")
    recover.add_argument("source", type=Path, metavar="CUT.mcap")
    recover.add_argument("target", type=Path, metavar="WHOLE.mcap")

    bench = verbs.add_parser("bench", help="measure, and write results to files")
    bench_verbs = bench.add_subparsers(dest="bench_verb", required=True, metavar="BENCH")
    tp = bench_verbs.add_parser("task-planning",
                                help="Hanoi task planning vs Fast Downward (optimal)")
    tp.add_argument("--disks", type=_positive, nargs="+", default=list(range(3, 11)),
                    metavar="N")
    tp.add_argument("--runs", type=_positive, default=3, help="runs per N (medians reported)")
    tp.add_argument("--no-fast-downward", action="store_true",
                    help="measure eaog alone")
    tp.add_argument("--fd-timeout", type=float, default=600.0, metavar="S")
    tp.add_argument("--out", type=Path, default=Path("bench-results"),
                    help="folder for task-planning.json and task-planning.md")
    missions = bench_verbs.add_parser("hanoi", help="Hanoi missions with geometry in the "
                                      "loop, beside the paper's Table 1")
    missions.add_argument("--disks", type=_positive, nargs="+", default=[3, 4, 5], metavar="N")
    missions.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], metavar="S")
    missions.add_argument("--out", type=Path, default=Path("bench-results"),
                          help="folder for hanoi.json and hanoi.md")
    stack = bench_verbs.add_parser("stack", help="the same Hanoi mission in one process and "
                                   "on the service stack: wall times and their ratio")
    stack.add_argument("--disks", type=_positive, nargs="+", default=[3, 4], metavar="N")
    stack.add_argument("--seed", type=int, default=0)
    stack.add_argument("--runs", type=_positive, default=3, help="runs per mode (medians)")
    stack.add_argument("--out", type=Path, default=Path("bench-results"),
                       help="folder for stack.json and stack.md")
    rpc = bench_verbs.add_parser("rpc", help="request/reply round trips over Zenoh on "
                                 "loopback, direct and through the delay proxy")
    rpc.add_argument("--calls", type=_positive, default=200)
    rpc.add_argument("--delays", type=float, nargs="*", default=[0.0, 0.5, 1.0], metavar="S",
                     help="one-way delays to add through the proxy")
    rpc.add_argument("--out", type=Path, default=Path("bench-results"),
                     help="folder for rpc.json and rpc.md")
    return parser


def parse(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb == "run":
        if args.in_process and args.connect:
            parser.error("run: --connect runs on a running stack; --in-process composes the "
                         "profile's services in this process: choose one")
        if args.connect and args.record:
            parser.error("run: with --connect the running stack records where it was told; "
                         "--record applies to a stack brought up for the run")
        if args.gui and not args.in_process:
            parser.error("run: --gui needs --in-process (the stack's robot has no display)")
    if args.verb == "plan":
        if args.disks is not None:
            args.param.append(("disks", args.disks))
        if not args.task_only:
            parser.error("plan: only --task-only planning is available so far; geometry in "
                         "the loop arrives with `eaog run`")
    return args


# --- verbs ----------------------------------------------------------------------------------


def cmd_graph_check(args: argparse.Namespace) -> int:
    from eaog.graphs.check import check_file

    files: list[Path] = []
    for raw in args.paths:
        path = Path(raw)
        if path.is_dir():
            files.extend(sorted(path.rglob("*.toml")))
        else:
            files.append(path)
    if not files:
        print("eaog graph check: no graph files (*.toml) found in "
              + ", ".join(args.paths), file=sys.stderr)
        return 2
    failed = 0
    for path in files:
        problems = check_file(path)
        for problem in problems:
            print(problem, file=sys.stderr)
        if problems:
            failed += 1
        else:
            print(f"{path}: ok")
    if failed:
        print(f"{failed} of {len(files)} graph file(s) invalid", file=sys.stderr)
    return 1 if failed else 0


def cmd_graph_render(args: argparse.Namespace) -> int:
    from eaog.graphs.check import check_file
    from eaog.graphs.render import RenderError, render
    from eaog.graphs.spec import load

    problems = check_file(args.path)
    if problems:
        for problem in problems:
            print(problem, file=sys.stderr)
        return 1
    try:
        out = render(load(args.path), args.output, args.format, dict(args.param))
    except (RenderError, ValueError, OSError) as error:
        print(f"eaog graph render: {error}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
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
    problems = check_file(path)
    if problems:
        for problem in problems:
            print(problem, file=sys.stderr)
        return 2
    loaded = load(path)
    feasibility = SymbolicFeasibility(rules, args.infeasible_prob, args.seed)
    try:
        planner = TaskPlanner(loaded, feasibility, dict(args.param), args.max_depth)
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


def cmd_run(args: argparse.Namespace) -> int:
    from eaog.deploy.mission import StackError, StackFailed, run_hanoi
    from eaog.deploy.supervisor import DEFAULT_PROFILE, ProfileError
    from eaog.services.pr2.scene import HanoiLayout

    progress = None if args.quiet or args.json == "-" else sys.stderr
    try:
        HanoiLayout(args.disks)  # more disks than the gripper can hold: say so before anything
        result = run_hanoi(args.disks, args.seed, in_process=args.in_process,
                           connect=args.connect, profile=args.profile or DEFAULT_PROFILE,
                           record=args.record, progress=progress, gui=args.gui)
    except (StackError, StackFailed, ProfileError, ConnectionError) as error:
        print(f"eaog run: {error}", file=sys.stderr)
        return 1
    except ValueError as error:  # e.g. more disks than the gripper can hold
        print(f"eaog run: {error}", file=sys.stderr)
        return 2
    data = msgspec.to_builtins(result)
    if args.json == "-":
        print(json.dumps(data))
    elif args.json:
        Path(args.json).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    if args.json != "-":
        _print_run_summary(data)
    return 0 if result.success and result.final_state_ok else 1


def _print_run_summary(r: dict[str, Any]) -> None:
    verdict = "SUCCESS" if r["success"] and r["final_state_ok"] else "FAILED"
    print(f"hanoi N={r['disks']} seed={r['seed']}: {verdict} (ground truth: "
          f"{' '.join(f'{k}:{v}' for k, v in r['final_stacks'].items())})")
    print(f"  network depth {r['depth']} (optimum {r['optimal_depth']}), "
          f"{len(r['moves'])} moves, {r['handovers']} handovers, "
          f"{r['actions_executed']} actions, {len(r['expansions'])} expansions")
    for agent, m in r["agents"].items():
        print(f"  {agent}: motion planning {m['mp_time_s']:.2f} s, {m['mp_attempts']} attempts, "
              f"{m['mp_failures']} failures")
    print(f"  task planning {r['task_planning_s']:.3f} s, perception error median "
          f"{r['perception_error_median_mm']:.1f} mm (mean {r['perception_error_mm']:.1f}, max "
          f"{r['perception_error_max_mm']:.1f}; {r['perception_rejected']} detections refused "
          f"by the KB's gate, worst accepted {r['perception_accepted_max_mm']:.1f}), "
          f"wall {r['wall_s']:.1f} s")
    if r["mode"] == "stack":
        print(f"  stack: {len(r['services'])} service processes ("
              + ", ".join(f"{s['name']} {s['pid']}" for s in r["services"]) + ")")
    else:
        print(f"  in process: {len(r['services'])} services composed")
    if r["messages"] is not None:
        m = r["messages"]
        verdict = "all recorded" if m["sent"] == m["recorded"] else "MISMATCH"
        print(f"  messages: {m['sent']} sent, {m['recorded']} recorded ({verdict}) -> "
              f"{r['recording']}")
    for e in r["expansions"]:
        print(f"  expansion after graph {e['failed_graph']}: {e['reason']}")
    if r["message"]:
        print(f"  {r['message']}")


def cmd_inspect(args: argparse.Namespace) -> int:
    from mcap.exceptions import McapError

    from eaog.deploy.metrics import describe, from_recording
    from eaog.services.recorder.mcap_log import decode_messages, read_recording, summarise

    try:
        recording = read_recording(args.path)
        print(summarise(recording))
        decoded = decode_messages(recording)
        print(describe(from_recording(m.message for m in decoded.messages)))
        if decoded.invalid:
            print("undecodable payloads: " + ", ".join(f"{k} {n}"
                                                       for k, n in decoded.invalid.items()))
    except (OSError, ValueError, McapError) as error:
        print(f"eaog inspect: {args.path}: {error}", file=sys.stderr)
        return 1
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    from mcap.exceptions import McapError

    from eaog.services.recorder.mcap_log import recover

    try:
        count = recover(args.source, args.target)
    except (OSError, ValueError, McapError) as error:
        print(f"eaog recover: {error}", file=sys.stderr)
        return 1
    print(f"wrote {count} messages to {args.target}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from eaog.deploy.bench import (
        hanoi_missions,
        request_reply,
        stack_vs_in_process,
        task_planning,
    )

    if args.bench_verb == "stack":
        return stack_vs_in_process(args.disks, args.seed, args.runs, args.out)
    if args.bench_verb == "hanoi":
        return hanoi_missions(args.disks, args.seeds, args.out)
    if args.bench_verb == "rpc":
        return request_reply(args.calls, args.delays, args.out)
    return task_planning(args.disks, args.runs, not args.no_fast_downward, args.fd_timeout,
                         args.out)


def _module_main(module: str, argv: Sequence[str]) -> int:
    import importlib

    entry = importlib.import_module(module).main
    return int(entry(list(argv)))


def main(argv: Sequence[str] | None = None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    # Pass-through verbs hand every option, --help included, to the process they start.
    if words[:1] == ["up"]:
        return _module_main("eaog.deploy.supervisor", words[1:])
    if words[:1] == ["service"] and len(words) > 1 and words[1] in SERVICES:
        if words[1] == "router":
            return _module_main("eaog.services.transport.router", words[2:])
        from eaog.services.program import program
        return program(words[1]).main(words[2:])
    if words[:1] == ["replay"]:
        rest = words[1:]
        if "--redecide" in rest:
            rest.remove("--redecide")
            return _module_main("eaog.deploy.redecide", rest)
        return _module_main("eaog.services.recorder.replay", rest)
    args = parse(words)
    if args.verb == "graph":
        return cmd_graph_check(args) if args.graph_verb == "check" else cmd_graph_render(args)
    if args.verb == "plan":
        return cmd_plan(args)
    if args.verb == "run":
        return cmd_run(args)
    if args.verb == "inspect":
        return cmd_inspect(args)
    if args.verb == "recover":
        return cmd_recover(args)
    return cmd_bench(args)


if __name__ == "__main__":
    sys.exit(main())
