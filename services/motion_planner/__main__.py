"""``python -m eaog.services.motion_planner``: the command line only (see ``node.py``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from eaog.services.motion_planner.node import (
    MotionPlannerNodeConfig,
    MotionPlannerService,
    run,
)
from eaog.services.pr2.model import ARM_AGENTS
from eaog.services.transport.config import add_transport_arguments, transport_from_args
from eaog.services.transport.signals import run_until_stopped


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eaog.services.motion_planner",
                                     description="The motion planner service of one arm.")
    parser.add_argument("--agent", "--arm", required=True, choices=ARM_AGENTS)
    add_transport_arguments(parser)
    args = parser.parse_args(argv)
    config = MotionPlannerNodeConfig(agent=args.agent)
    transport = transport_from_args(parser, args)

    def announce(service: MotionPlannerService) -> None:
        print(f"eaog motion_planner {args.agent} ready at KB revision {service.revision}",
              flush=True)

    return run_until_stopped(f"motion_planner {args.agent}",
                             lambda stop: run(config, transport, stop, ready=announce))


if __name__ == "__main__":
    sys.exit(main())
