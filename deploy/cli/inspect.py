"""``eaog inspect``: a recording's channels and counts, and its mission's figures rebuilt."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from eaog.deploy.cli.args import verb


def add_parser(verbs: Any) -> None:
    inspect = verb(verbs, "inspect", "summarise an MCAP recording and rebuild its mission's "
                   "metrics")
    inspect.add_argument("path", type=Path, metavar="FILE.mcap")
    inspect.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mcap.exceptions import McapError

    from eaog.deploy.metrics import READ_BY_METRICS, describe, from_recording, printable
    from eaog.services.recorder.recording import open_recording, summarise

    try:
        recording = open_recording(args.path)
        print("\n".join(map(printable, summarise(recording).split("\n"))))
        metrics = from_recording(m.message for m in recording.decoded(READ_BY_METRICS))
        print(describe(metrics))
        if recording.invalid:
            print("undecodable payloads: " + ", ".join(
                f"{k} {n}" for k, n in recording.invalid.items()))
    except (OSError, ValueError, McapError) as error:
        print(f"eaog inspect: {args.path}: {error}", file=sys.stderr)
        return 1
    return 0
