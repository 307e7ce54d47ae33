"""``eaog bench``: measure, and write the figures to files (never a timed test)."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
from typing import Any

from eaog.deploy.cli.args import disks, motion_scale, param, positive, shift, verb
from eaog.graphs.spec import shipped_tasks

RESULTS = Path("bench-results")


def add_parser(verbs: Any) -> None:
    """``eaog bench BENCH``: one sub-command per bench, each added by its own function."""
    bench = verb(verbs, "bench", "measure, and write results to files")
    kinds = bench.add_subparsers(dest="bench_verb", required=True, metavar="BENCH")
    for add in (_add_task_planning, _add_hanoi, _add_habitat, _add_stack, _add_viewer,
                _add_rpc, _add_fuzz, _add_robustness, _add_faults, _add_chaos, _add_delay,
                _add_multi):
        add(kinds)


def _add_task_planning(kinds: Any) -> None:
    tp = verb(kinds, "task-planning", "symbolic task planning, eaog beside Fast Downward "
              "(needs setup.sh --bench): Hanoi (staged domain, FD optimal) or Habitat (graph, "
              "FD optimal and satisficing, plan lengths checked)")
    tp.add_argument("--task", choices=("hanoi", "habitat"), default="hanoi",
                    help="hanoi: task-planning.*; habitat: task-planning-habitat.*")
    tp.add_argument("--disks", type=positive, nargs="+", default=None, metavar="N",
                    help="hanoi: numbers of disks (default: 3 to 10)")
    tp.add_argument("--sizes", type=habitat_size, nargs="+", default=None, metavar="K",
                    help="habitat: samples = glassware = K, each 1-6 (default: 1 to 6)")
    tp.add_argument("--runs", type=positive, default=3,
                    help="runs per N or K (medians reported)")
    tp.add_argument("--no-fast-downward", action="store_true", help="measure eaog alone")
    tp.add_argument("--fd-timeout", type=float, default=600.0, metavar="S",
                    help="give Fast Downward up to this long per run (habitat: an engine that "
                    "times out is not tried on larger K)")
    tp.add_argument("--out", type=Path, default=RESULTS,
                    help="folder for task-planning[-habitat].json, .md and .png")
    tp.set_defaults(func=_task_planning, check=lambda args: _check_task_planning(tp, args))


def _add_hanoi(kinds: Any) -> None:
    missions = verb(kinds, "hanoi", "Hanoi missions with geometry in the loop (in process, or "
                    "--stack), beside the paper's Table 1")
    missions.add_argument("--disks", type=disks, nargs="+", default=[3, 4, 5], metavar="N",
                          help="numbers of disks (1-8)")
    missions.add_argument("--stack", action="store_true",
                          help="each mission on the service stack, brought up for it (default: "
                          "the profile's services composed in this process)")
    missions.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], metavar="S",
                          help="one mission per seed and N")
    missions.add_argument("--out", type=Path, default=RESULTS,
                          help="folder for hanoi.json, hanoi.md and hanoi.png (rewritten after "
                          "each N)")
    missions.set_defaults(func=lambda args: _bench("missions").hanoi_missions(
        args.disks, args.seeds, args.out, args.stack))


def _add_habitat(kinds: Any) -> None:
    habitat = verb(kinds, "habitat", "Habitat missions with geometry in the loop (in "
                   "process), beside the paper's Table 2")
    habitat.add_argument("--seeds", type=int, nargs="+", default=None, metavar="S",
                         help="one mission per seed (default 0-4; with --sweep 0-2)")
    habitat.add_argument("--sweep", action="store_true",
                         help="over the graph's declared range instead: every --grid cell "
                         "with every seed, to habitat-sweep.json and .md")
    habitat.add_argument("--grid", type=habitat_cell, nargs="+", default=None,
                         metavar="S,G", help="with --sweep: (samples, glassware) cells, each "
                         "1-6 (default: the corners 1,1 2,1 3,2 4,3 6,1 1,6 6,6)")
    habitat.add_argument("--stack", action="store_true",
                         help="with --sweep: each mission on the service stack, brought up for "
                         "it (default: in process)")
    habitat.add_argument("--param", action="append", type=param, default=[],
                         metavar="NAME=INT", help="a graph parameter (default: the graph's)")
    habitat.add_argument("--out", type=Path, default=RESULTS,
                         help="folder for habitat.json, .md and .png (rewritten after each "
                         "mission)")
    habitat.set_defaults(func=_habitat, check=lambda args: _check_habitat(habitat, args))


def _add_stack(kinds: Any) -> None:
    stack = verb(kinds, "stack", "the same Hanoi mission in one process and on the service "
                 "stack: wall times and their ratio")
    stack.add_argument("--disks", type=disks, nargs="+", default=[3, 4], metavar="N",
                       help="numbers of disks (1-12; beyond 6 the scene makes the rings thinner)")
    stack.add_argument("--seed", type=int, default=0, help="the seed of every mission")
    stack.add_argument("--runs", type=positive, default=3, help="runs per mode (medians)")
    stack.add_argument("--out", type=Path, default=RESULTS,
                       help="folder for stack.json, .md and .png (rewritten after each N)")
    stack.set_defaults(func=lambda args: _bench("missions").stack_vs_in_process(
        args.disks, args.seed, args.runs, args.out))


def _add_viewer(kinds: Any) -> None:
    viewer = verb(kinds, "viewer", "the same Hanoi mission on the stack with and without "
                  "its viewer: what watching costs")
    viewer.add_argument("--disks", type=disks, default=4, metavar="N", help="number of disks")
    viewer.add_argument("--seed", type=int, default=0, help="the seed of every mission")
    viewer.add_argument("--runs", type=positive, default=3, help="runs of each (medians)")
    viewer.add_argument("--out", type=Path, default=RESULTS,
                        help="folder for viewer.json and .md")
    viewer.set_defaults(func=lambda args: _bench("missions").viewer_cost(args.disks, args.seed,
                                                               args.runs, args.out))


def _add_rpc(kinds: Any) -> None:
    rpc = verb(kinds, "rpc", "request/reply round trips over Zenoh on loopback, direct and "
               "through the delay proxy")
    rpc.add_argument("--calls", type=positive, default=200, help="round trips on the direct "
                     "link (at most 5 through the proxy)")
    rpc.add_argument("--delays", type=float, nargs="*", default=[0.0, 0.5, 1.0], metavar="S",
                     help="one-way delays to add through the proxy")
    rpc.add_argument("--out", type=Path, default=RESULTS, help="folder for rpc.json, .md and .png")
    rpc.set_defaults(func=lambda args: _bench("rpc").request_reply(args.calls, args.delays,
                                                              args.out),
                     check=lambda args: _check_delays(rpc, args))


def _add_fuzz(kinds: Any) -> None:
    fuzz = verb(kinds, "fuzz", "hostile payloads on every request key of a real stack "
                "(authentication and ACL on), then a mission on it")
    fuzz.add_argument("--per-endpoint", type=positive, default=1000, metavar="N",
                      help="payloads per request key")
    fuzz.add_argument("--seed", type=int, default=0, help="the corpus's and the mission's seed")
    fuzz.add_argument("--task", default="hanoi", help="the stack's task, a graph of graphs/ "
                      "(habitat: a process per device too)")
    fuzz.add_argument("--param", action="append", type=param, default=[], metavar="NAME=INT",
                      help="a graph parameter (default: the graph's; hanoi: disks=3)")
    fuzz.add_argument("--semantic", action="store_true",
                      help="well-formed payloads instead: plausible requests of the task, "
                      "each with one value at an extreme of its schema (a bound, just past "
                      "it, 1e308, -0.0, the longest list and id, a NUL, an unknown id), from "
                      "the rightful caller; then the world checked, the stack reset and a "
                      "mission run (fuzz-semantic.json, .md); --per-endpoint caps the probes")
    fuzz.add_argument("--out", type=Path, default=RESULTS,
                      help="folder for fuzz.json, .md, .png and the stack's recording")
    fuzz.set_defaults(func=lambda args: (
        _bench("fuzz_semantic").semantic_stack if args.semantic else _bench("fuzz").fuzz_stack)(
        args.per_endpoint, args.out, seed=args.seed, task=args.task,
        params=dict(args.param)), check=lambda args: _check_task(fuzz, args))


def _add_robustness(kinds: Any) -> None:
    robust = verb(kinds, "robustness", "missions under disturbances (objects moved, "
                  "misplaced, grasps slipping, perception noise) per level: success rate, "
                  "wrong final states, the cost of recovery")
    robust.add_argument("--task", choices=shipped_tasks(), default="hanoi",
                        help="the task (hanoi: --disks, default 3; the others: the graph's "
                        "defaults, or --param)")
    robust.add_argument("--stack", action="store_true",
                        help="each mission on the service stack (brought up for it), not in "
                        "process")
    robust.add_argument("--disks", type=disks, default=None, metavar="N", help="hanoi: disks")
    robust.add_argument("--param", action="append", type=param, default=[],
                        metavar="NAME=INT", help="a graph parameter")
    robust.add_argument("--disturb", required=True, choices=("move", "slip", "noise",
                                                              "misplaced"),
                        help="move: an object shifted after a look drawn per seed; "
                        "misplaced: shifted at the start; slip: each grasp slips; noise: "
                        "detections off")
    robust.add_argument("--levels", type=float, nargs="+", required=True, metavar="L",
                        help="sizes: move and misplaced a shift in metres, slip a "
                        "probability, noise sigma in millimetres")
    robust.add_argument("--seeds", type=seed_range, nargs="+", default=[[0, 1, 2]],
                        metavar="S", help="seeds, e.g. 0 1 2 or 0..19")
    robust.add_argument("--out", type=Path, default=RESULTS,
                        help="folder for robustness-TASK-KIND.json, .md and .png (rewritten "
                        "after each level)")
    robust.set_defaults(func=_robustness, check=lambda args: _check_robustness(robust, args))


def _add_faults(kinds: Any) -> None:
    faults = verb(kinds, "faults", "missions on the stack with each process SIGKILLed once "
                  "mid-mission, and one hung by SIGSTOP: what each costs")
    faults.add_argument("--task", default="hanoi", help="the stack's task, a graph of graphs/")
    faults.add_argument("--param", action="append", type=param, default=[], metavar="NAME=INT",
                        help="a graph parameter (default: the graph's)")
    faults.add_argument("--disks", type=disks, default=None, metavar="N",
                        help="Hanoi: shorthand for --param disks=N (default 3)")
    faults.add_argument("--seed", type=int, default=0, help="the seed of every mission")
    faults.add_argument("--kill", nargs="*", default=None, metavar="PROCESS",
                        help="the processes to kill, one mission each (default: every "
                        "process of the task's stack, the router, the viewer and each device "
                        "included)")
    faults.add_argument("--stop", default=None, metavar="SERVICE",
                        help="the service to hang with SIGSTOP (default "
                        "the planner of the task's first arm; 'none': no such mission)")
    faults.add_argument("--after", type=positive, default=3, metavar="K",
                        help="do the fault once the run printed its K-th decision")
    faults.add_argument("--out", type=Path, default=RESULTS,
                        help="folder for faults.json, .md, .png and the missions' files")
    faults.set_defaults(func=lambda args: _bench("faults").faults(
        args.task, _task_params(args), args.seed,
        args.kill, _hung(args.stop, args), args.after,
        args.out), check=lambda args: _check_targets(faults, args))


def _add_chaos(kinds: Any) -> None:
    chaos = verb(kinds, "chaos", "missions on the stack (Hanoi and Habitat in turn) under "
                 "random faults at random moments, recorder kills on top: what is lost, "
                 "duplicated, wrong or decided otherwise")
    chaos.add_argument("--missions", type=positive, default=30, metavar="N",
                       help="missions under faults (besides one control per task)")
    chaos.add_argument("--seed", type=int, default=0,
                       help="the seed of the faults drawn and of every mission")
    chaos.add_argument("--out", type=Path, default=RESULTS,
                       help="folder for chaos.json, .md, .png and the missions' files")
    chaos.add_argument("--move", type=shift, default=0.0, metavar="M",
                       help="in one mission of three also push an object M metres after a "
                       "look (0: no push)")
    chaos.set_defaults(func=lambda args: _bench("chaos").chaos(args.missions, args.seed,
                                                               args.out, args.move))


def _add_delay(kinds: Any) -> None:
    delay = verb(kinds, "delay", "Hanoi missions on the stack with one service behind the "
                 "loopback delay proxy, per one-way delay")
    delay.add_argument("--link", default="robot_pr2", metavar="SERVICE",
                       help="the service behind the slow link (default: the driver of "
                       "Hanoi's robot, pr2)")
    delay.add_argument("--delays", type=float, nargs="+", default=[0.0, 0.1, 0.5, 1.0],
                       metavar="S", help="one-way delays (each direction); the first is the "
                       "reference of the ratios")
    delay.add_argument("--disks", type=disks, default=3, metavar="N", help="disks (1-12)")
    delay.add_argument("--seed", type=int, default=0, help="the seed of every mission")
    delay.add_argument("--profile", choices=("local", "two-host"), default="local",
                       help="local: --link behind the proxy on one stack; two-host: the "
                       "ground station's link to the robot's stack, each side in a network "
                       "namespace of its own (eaog twohost; needs root)")
    delay.add_argument("--blackout", type=float, default=0.0, metavar="S",
                       help="two-host: the link is also down this long mid-mission")
    delay.add_argument("--out", type=Path, default=RESULTS,
                       help="folder for delay.json, .md, .png (delay-two-host.*) and the "
                       "missions' files")
    delay.set_defaults(func=lambda args: _bench("faults").delays(
        args.link, args.delays, args.disks, args.seed, args.out)
        if args.profile == "local" else _bench("faults").two_host_delays(
            args.delays, args.disks, args.seed, args.blackout, args.out),
        check=lambda args: _check_delays(delay, args, most=5.0))


def _add_multi(kinds: Any) -> None:
    multi = verb(kinds, "multi", "the same task with one robot and with two, on the stack: "
                 "makespan, time executing at once, collisions between robots")
    multi.add_argument("--task", default="sort", help="the task (a graph of graphs/ or a "
                       "graph file; default: sort, whose boxes two robots can sort at once)")
    multi.add_argument("--param", action="append", type=param, default=[],
                       metavar="NAME=INT", help="a graph parameter (default: the graph's)")
    multi.add_argument("--one", type=Path, default=None, metavar="SCENE",
                       help="its one-robot scene (default: the graph's, TASK.scene.toml)")
    multi.add_argument("--two", type=Path, default=None, metavar="SCENE",
                       help="its two-robot scene (default: TASK.two.scene.toml beside it)")
    multi.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], metavar="S",
                       help="one mission per seed and scene")
    multi.add_argument("--motion-time-scale", type=motion_scale, default=1.0, metavar="S",
                       help="each motion takes S times its time at the speed limits (default "
                       "1: as the robots would; 0: at once, and nothing overlaps)")
    multi.add_argument("--out", type=Path, default=RESULTS,
                       help="folder for multi.json and multi.md")
    multi.set_defaults(func=lambda args: _bench("multi").multi(
        args.task, args.one, args.two, args.seeds, args.motion_time_scale, args.out,
        dict(args.param)))


def seed_range(text: str) -> list[int]:
    """``S`` or ``A..B`` (both included): one or more seeds."""
    first, sep, last = text.partition("..")
    try:
        low, high = int(first), int(last) if sep else int(first)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a seed nor A..B") from None
    if high < low:
        raise argparse.ArgumentTypeError(f"{text!r}: the range is empty")
    return list(range(low, high + 1))


def _task_params(args: argparse.Namespace) -> dict[str, int]:
    """The bench's task parameters: ``--param``'s, ``--disks N`` as ``disks=N``, the graph's
    defaults for the rest (ValueError for one the graph does not take, or out of range)."""
    from eaog.graphs.task import load_task

    params = dict(args.param)
    if args.disks is not None:
        params["disks"] = args.disks
    return dict(load_task(args.task, params).params)


def _check_robustness(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from eaog.deploy.bench.robustness import check

    args.seeds = sorted({s for group in args.seeds for s in group})
    try:
        check(args.disturb, args.levels, args.task, _task_params(args))
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))


def _robustness(args: argparse.Namespace) -> int:
    from eaog.deploy.bench.robustness import robustness

    return robustness(args.task, _task_params(args), args.disturb, args.levels,
                      args.seeds, args.out, stack=args.stack)


def _task_planning(args: argparse.Namespace) -> int:
    fd = not args.no_fast_downward
    if args.task == "habitat":
        return int(_bench("task_planning").task_planning_habitat(
            args.sizes or list(range(1, 7)), args.runs, fd, args.fd_timeout, args.out))
    return int(_bench("task_planning").task_planning(
        args.disks or list(range(3, 11)), args.runs, fd, args.fd_timeout, args.out))


def _check_task_planning(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """--disks is Hanoi's, --sizes Habitat's: the other task's option would be ignored."""
    wrong = {"hanoi": ("--sizes", args.sizes), "habitat": ("--disks", args.disks)}[args.task]
    if wrong[1] is not None:
        parser.error(f"{wrong[0]} is not an option of --task {args.task}")
    if args.fd_timeout <= 0:
        parser.error("--fd-timeout must be positive")


def _check_habitat(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if not args.sweep and (args.grid is not None or args.stack):
        parser.error("--grid and --stack need --sweep")
    if args.sweep and args.param:
        parser.error("--sweep sets the parameters (--grid), not --param")


def _habitat(args: argparse.Namespace) -> int:
    if args.sweep:
        from eaog.deploy.bench.habitat_sweep import CORNERS, sweep

        return sweep(args.grid or CORNERS, args.seeds or [0, 1, 2], args.out, args.stack)
    return int(_bench("missions").habitat_missions(args.seeds or [0, 1, 2, 3, 4], dict(args.param),
                                         args.out))


def habitat_cell(text: str) -> tuple[int, int]:
    """``S,G``: a (samples, glassware) cell of the Habitat graph's range."""
    samples, sep, glassware = text.partition(",")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r}: write SAMPLES,GLASSWARE (e.g. 3,2)")
    return habitat_size(samples), habitat_size(glassware)


def habitat_size(text: str) -> int:
    """K, the samples and the glassware of a Habitat bench row: 1-6, as the graph allows."""
    value = positive(text)
    if value > 6:
        raise argparse.ArgumentTypeError(f"{value} is outside 1..6 (graphs/habitat.toml)")
    return value



def _hung(stop: str | None, args: argparse.Namespace) -> str | None:
    from eaog.deploy.bench.faults import hung_by_default

    if stop is None:
        return hung_by_default(args.task, _task_params(args))
    return None if stop == "none" else stop


def _check_targets(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from eaog.deploy.bench.faults import targets_of

    try:
        targets = targets_of(args.task, _task_params(args))
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    asked = {*(args.kill or ()),
             *filter(None, [_hung(args.stop, args)])}
    unknown = sorted(asked - set(targets))
    if unknown:
        parser.error(f"no process {', '.join(map(repr, unknown))} in a {args.task} stack "
                     f"(its processes: {', '.join(targets)})")





def _check_task(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from eaog.graphs.task import load_task

    try:
        load_task(args.task, dict(args.param))
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))


def _check_delays(parser: argparse.ArgumentParser, args: argparse.Namespace,
                  most: float = 10.0) -> None:
    if any(not 0 <= d <= most for d in args.delays):
        parser.error(f"--delays must be between 0 and {most:g} s")


def _bench(name: str) -> Any:
    """The bench module ``name`` of ``eaog.deploy.bench``, imported when its verb runs (each
    pulls in its own heavy parts: matplotlib, Fast Downward, the stack)."""
    return importlib.import_module(f"eaog.deploy.bench.{name}")
