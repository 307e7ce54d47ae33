"""``eaog service NAME``: one process of the stack (the rest of the line is its own)."""

from __future__ import annotations

import argparse
import importlib
from typing import Any, NoReturn

from eaog.deploy.cli.args import verb
from eaog.services.program import SERVICE_PROGRAMS

#: ``eaog service NAME``: the router, and every service program.
SERVICES = ("router", *SERVICE_PROGRAMS)


def add_parser(verbs: Any) -> None:
    service = verb(verbs, "service", "run one process of the stack (see eaog service NAME "
                   "--help for its options)")
    service.add_argument("name", choices=SERVICES, help="which service")
    service.add_argument("service_args", nargs=argparse.REMAINDER, metavar="...",
                         help="its options, e.g. --connect tcp/127.0.0.1:7447")
    service.set_defaults(func=run)


def run(args: argparse.Namespace) -> NoReturn:
    """The process is the service: it ends with it (``exit_now``)."""
    from eaog.services.transport.signals import exit_now

    if args.name == "router":
        router = importlib.import_module("eaog.services.transport.router")
        exit_now(router.main(args.service_args))
    from eaog.services.program import program

    exit_now(program(args.name).main(args.service_args))
