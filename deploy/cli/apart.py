"""``eaog apart``: a mission with each robot on a host of its own (network namespaces)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from eaog.deploy.cli.args import param, verb


def add_parser(verbs: Any) -> None:
    apart = verb(verbs, "apart", "a mission with each robot's driver and motion planners in a "
                 "network namespace of its own, behind a router of its own, and the rest of "
                 "the stack in a third (needs root)")
    apart.add_argument("task", help="a shipped graph (habitat2) or a graph file")
    apart.add_argument("--scene", type=Path, metavar="FILE",
                       help="the task's scene (default TASK.scene.toml beside the graph)")
    apart.add_argument("--param", action="append", type=param, default=[],
                       metavar="NAME=INT", help="a graph parameter (repeatable)")
    apart.add_argument("--delay", action="append", type=_delay, default=[],
                       metavar="ROBOT=SECONDS",
                       help="one-way delay of ROBOT's link to the stack, each direction "
                       "(repeatable; default: none slow)")
    apart.add_argument("--seed", type=int, default=0, help="the stack's seed")
    apart.add_argument("--motion-time-scale", type=float, default=0.0, metavar="S",
                       help="how long each motion takes, as a multiple of its time at the "
                       "robot's speed limits (default 0: at once)")
    apart.add_argument("--out", type=Path, default=Path("apart"),
                       help="folder for the recording, the report and apart.json (new, empty, "
                       "or an earlier run's: emptied first)")
    apart.set_defaults(func=run, check=lambda args: check(apart, args))


def _delay(text: str) -> tuple[str, float]:
    robot, sep, value = text.partition("=")
    try:
        if sep and robot:
            return robot, float(value)
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"expected ROBOT=SECONDS, got {text!r}")


def check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The task, its scene and the delays agree before any namespace is made."""
    from eaog.deploy.profile import MAX_DELAY_S
    from eaog.graphs.task import load_task

    try:
        task = load_task(args.task, dict(args.param), args.scene)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    args.robots = [r.id for r in task.scene.robots]
    for robot, seconds in args.delay:
        if robot not in args.robots:
            parser.error(f"--delay {robot}=...: the scene has no robot {robot} (its robots: "
                         f"{', '.join(args.robots)})")
        if not 0 <= seconds <= MAX_DELAY_S:
            parser.error(f"--delay {robot}: must be between 0 and {MAX_DELAY_S:g} s")
    if args.motion_time_scale < 0:
        parser.error("--motion-time-scale must be >= 0")


def run(args: argparse.Namespace) -> int:
    from eaog.deploy import apart, twohost

    why = twohost.unavailable()
    if why is not None:
        print(f"eaog apart: {why}", file=sys.stderr)
        return 1
    try:
        result = apart.mission(args.task, args.scene, dict(args.param), dict(args.delay),
                               args.robots, args.out, seed=args.seed,
                               motion_time_scale=args.motion_time_scale)
    except ValueError as exc:
        print(f"eaog apart: {exc}", file=sys.stderr)
        return 2
    print(apart.summary(result))
    print(json.dumps({k: v for k, v in asdict(result).items() if k != "report"}),
          file=sys.stderr)
    return 0 if result.success and result.final_state_ok and result.sent == result.recorded \
        else 1
