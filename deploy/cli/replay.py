"""``eaog replay``: republish a recording with its timing, or re-decide its mission."""

from __future__ import annotations

import argparse
from typing import Any

from eaog.deploy.cli.args import verb


def add_parser(verbs: Any) -> None:
    from eaog.services.recorder import replay

    parser = verb(verbs, "replay", "republish a recording on Zenoh with its timing, or with "
                  "--redecide re-run the Task Planner against the recorded answers",
                  epilog="With --redecide nothing is published: the Task Planner alone "
                  "re-decides the recorded mission against the recorded feasibility answers "
                  "and says whether every decision matches (exit 0), diverges (1) or cannot "
                  "be re-decided (2).")
    replay.add_arguments(parser)
    decide = parser.add_argument_group("re-deciding (--redecide)")
    decide.add_argument("--redecide", action="store_true",
                        help="re-decide the recorded mission offline instead of replaying")
    decide.add_argument("--mission", metavar="REQUEST_ID",
                        help="the mission request to re-decide (default: the only one, or "
                        "the last whole one)")
    decide.add_argument("--json", action="store_true", help="print the verdict as JSON")
    parser.set_defaults(func=lambda args: run(parser, args))


def run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    if args.redecide:
        from eaog.deploy.redecide import run_redecide

        return run_redecide(args.path, args.mission, args.json)
    if args.mission or args.json:
        parser.error("--mission and --json go with --redecide")
    from eaog.services.recorder import replay

    return replay.run(replay.options(parser, args))
