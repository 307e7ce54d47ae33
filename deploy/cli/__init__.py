"""The ``eaog`` command: one module per verb (the ros2cli pattern). Each verb module has
``add_parser(verbs)``, which adds its parser with every option and its default and sets
``func`` (and, where arguments must agree with each other, ``check``); parsing and checking
are separate from running, so tests call :func:`parse` without running anything."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence

from eaog.deploy.cli import (
    apart,
    approve,
    bench,
    graph,
    inspect,
    plan,
    recover,
    replay,
    reset,
    robot,
    run,
    scene,
    service,
    twohost,
    up,
)

#: In the order ``eaog --help`` lists them.
VERBS = (graph, scene, robot, plan, run, approve, up, reset, twohost, apart, service, replay,
         inspect, recover, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="eaog", description="Task and motion planning on expanding AND/OR graphs.")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb in VERBS:
        verb.add_parser(verbs)
    return parser


def parse(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse and check ``argv`` (exit 2 with the reason on bad arguments)."""
    args = build_parser().parse_args(argv)
    check = getattr(args, "check", None)
    if check is not None:
        check(args)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    # SIGTERM ends a command as Ctrl-C does, through its `finally`s: a run, a bench or a fuzz
    # then stops the stack it brought up instead of leaving its processes behind (Python's
    # default for SIGTERM is to die at once). `eaog up` and the services set their own.
    signal.signal(signal.SIGTERM, _terminated)
    code: int = args.func(args)
    return code


def _terminated(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)
