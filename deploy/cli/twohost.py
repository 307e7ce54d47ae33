"""``eaog twohost``: a mission from a ground station, the robot behind a slow link."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from eaog.deploy.cli.args import disks, positive, verb


def add_parser(verbs: Any) -> None:
    two = verb(verbs, "twohost", "a Hanoi mission run from a ground station, the robot's "
               "stack and the ground's each in a network namespace of its own, joined by a "
               "slow link (needs root)")
    two.add_argument("--disks", type=disks, default=3, metavar="N", help="disks (1-12)")
    two.add_argument("--seed", type=int, default=0, help="the stack's seed")
    two.add_argument("--delay", type=float, default=1.0, metavar="SECONDS",
                     help="one-way delay of the ground<->robot link, each direction")
    two.add_argument("--blackout", type=float, default=0.0, metavar="SECONDS",
                     help="the link is down this long once the run printed decision "
                     "--blackout-after")
    two.add_argument("--blackout-after", type=positive, default=3, metavar="K",
                     help="the decision after which the link goes down")
    two.add_argument("--out", type=Path, default=Path("twohost"),
                     help="folder for both sides' recordings, the report and twohost.json "
                     "(new, empty, or an earlier run's: emptied first)")
    two.set_defaults(func=run, check=lambda args: check(two, args))


def check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    from eaog.deploy.profile import MAX_DELAY_S

    if not 0 <= args.delay <= MAX_DELAY_S:
        parser.error(f"--delay must be between 0 and {MAX_DELAY_S:g} s")
    if not 0 <= args.blackout <= 600:
        parser.error("--blackout must be between 0 and 600 s")


def run(args: argparse.Namespace) -> int:
    from eaog.deploy import twohost

    why = twohost.unavailable()
    if why is not None:
        print(f"eaog twohost: {why}", file=sys.stderr)
        return 1
    try:
        result = twohost.mission(args.disks, args.seed, args.delay, args.out,
                                 blackout_s=args.blackout, blackout_after=args.blackout_after)
    except ValueError as exc:
        print(f"eaog twohost: {exc}", file=sys.stderr)
        return 2
    print(twohost.summary(result))
    print(json.dumps({k: v for k, v in asdict(result).items() if k != "report"}),
          file=sys.stderr)
    clean = result.success and result.final_state_ok and not result.ground_missing
    return 0 if clean and result.sent == result.recorded else 1
