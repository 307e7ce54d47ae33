"""``python -m eaog.services.knowledge_base``: the command line only (see ``node.py``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from eaog.services.knowledge_base.node import KnowledgeBaseConfig, run
from eaog.services.transport.config import add_transport_arguments, transport_from_args
from eaog.services.transport.signals import run_until_stopped


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eaog.services.knowledge_base",
                                     description="The Knowledge Base service.")
    add_transport_arguments(parser)
    parser.add_argument("--disks", type=int, default=3, help="Hanoi disks on rod A at start")
    args = parser.parse_args(argv)
    try:
        config = KnowledgeBaseConfig(disks=args.disks)
    except ValueError as exc:
        parser.error(str(exc))
    transport = transport_from_args(parser, args)
    return run_until_stopped("knowledge_base", lambda stop: run(
        config, transport, stop,
        ready=lambda s: print(f"eaog knowledge_base ready at revision {s.revision}",
                              flush=True)))


if __name__ == "__main__":
    sys.exit(main())
