"""``eaog recover``: rewrite a cut-short recording as a whole, indexed one."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from eaog.deploy.cli.args import verb


def add_parser(verbs: Any) -> None:
    recover = verb(verbs, "recover", "rewrite a cut-short MCAP file as a whole one")
    recover.add_argument("source", type=Path, metavar="CUT.mcap")
    recover.add_argument("target", type=Path, metavar="WHOLE.mcap")
    recover.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mcap.exceptions import McapError

    from eaog.services.recorder.recording import recover

    try:
        count = recover(args.source, args.target)
    except (OSError, ValueError, McapError) as error:
        print(f"eaog recover: {error}", file=sys.stderr)
        return 1
    print(f"wrote {count} messages to {args.target}")
    return 0
