"""``python -m eaog.services.knowledge_base``: the command line only (see ``node.py``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import msgspec

from eaog.services.knowledge_base.node import KnowledgeBaseConfig, run
from eaog.services.transport import TransportConfig
from eaog.services.transport.signals import stop_event


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eaog.services.knowledge_base",
                                     description="The Knowledge Base service.")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="router endpoint, repeatable (default tcp/127.0.0.1:7447)")
    parser.add_argument("--disks", type=int, default=3, help="Hanoi disks on rod A at start")
    args = parser.parse_args(argv)
    try:
        config = KnowledgeBaseConfig(disks=args.disks)
    except ValueError as exc:
        parser.error(str(exc))
    transport = TransportConfig()
    if args.connect:
        transport = msgspec.structs.replace(transport, connect=tuple(args.connect))
    stop = stop_event()
    try:
        run(config, transport, stop,
            ready=lambda s: print(f"eaog knowledge_base ready at revision {s.revision}",
                                  flush=True))
    except ConnectionError as exc:
        print(f"eaog knowledge_base: {exc}", file=sys.stderr, flush=True)
        return 1
    print("eaog knowledge_base stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
