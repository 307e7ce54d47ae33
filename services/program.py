"""One skeleton for every service process: its command line, and how it runs until stopped.

Each service package (``eaog.services.NAME``) has the same shape: a core that never imports
zenoh, ``node.py`` binding it to a :class:`~eaog.services.transport.Node` with a ``run``
function and a :class:`Program` named ``PROGRAM``, and ``__main__.py`` calling
``PROGRAM.main()``. The same ``PROGRAM`` runs a service alone (``eaog service NAME``, one
process on the stack) or as a thread of one process (``eaog run --in-process`` composes the
profile's services over an in-process network), so there is one wiring.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Generic, NoReturn, TypeVar

from eaog.services.transport.config import (
    TransportConfig,
    add_transport_arguments,
    transport_from_args,
)
from eaog.services.transport.signals import exit_now, run_until_stopped

C = TypeVar("C")

#: The service programs (``eaog service NAME``): found, not listed, as the packages
#: ``eaog.services.NAME`` that run as a program (their ``__main__.py``); the transport and
#: the PR2 model are libraries.
SERVICE_PROGRAMS: Final = tuple(sorted(main.parent.name for main in
                                       Path(__file__).parent.glob("*/__main__.py")))

Body = Callable[[threading.Event], object]


class UsageError(ValueError):
    """Arguments a service refuses (what argparse would print before exiting 2)."""


class _RaisingParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in ``--help``, except where there is none to say (None, a
    flag that is off) or the help text already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action) or text


@dataclass(frozen=True)
class Program(Generic[C]):
    """A service as a program. ``configure`` turns parsed arguments into the service's
    config (a ValueError is a usage error, before anything starts); ``run(config, transport,
    stop, ready)`` serves until ``stop`` is set and calls ``ready(service)`` once it serves;
    ``announce(config, service)`` is the line printed then."""

    name: str
    description: str
    arguments: Callable[[argparse.ArgumentParser], None]
    configure: Callable[[argparse.Namespace], C]
    run: Callable[[C, TransportConfig, threading.Event, Callable[[Any], None]], object]
    announce: Callable[[C, Any], str]

    def parser(self, *, raising: bool = False) -> argparse.ArgumentParser:
        """The service's command line; ``raising``: errors raise UsageError, no exit."""
        parser = (_RaisingParser if raising else argparse.ArgumentParser)(
            prog=f"eaog service {self.name}", description=self.description,
            formatter_class=HelpFormatter)
        self.arguments(parser)
        add_transport_arguments(parser)
        return parser

    def prepare(self, argv: Sequence[str] | None = None,
                transport: TransportConfig | None = None, *,
                announce: bool = True) -> tuple[C, Body]:
        """Parse and validate ``argv`` (exit 2 with the reason on a bad one) and return the
        config and the body that serves until its stop event is set. ``transport`` is the
        base the flags apply to (the in-process network, for a composed run); ``announce``
        prints the ready line (a process's; a composed run keeps its output for progress)."""
        parser = self.parser()
        args = parser.parse_args(argv)
        try:
            config = self.configure(args)
        except ValueError as exc:
            parser.error(str(exc))
        link = transport_from_args(parser, args, transport)

        def ready(service: Any) -> None:
            if announce:
                print(f"eaog {self.name} ready: {self.announce(config, service)}", flush=True)

        return config, lambda stop: self.run(config, link, stop, ready)

    def check(self, argv: Sequence[str]) -> None:
        """Raise UsageError if ``argv`` would be refused, without running anything (the
        supervisor checks a whole profile before it starts a process)."""
        parser = self.parser(raising=True)
        args = parser.parse_args(argv)
        try:
            self.configure(args)
        except ValueError as exc:
            raise UsageError(str(exc)) from exc
        transport_from_args(parser, args)

    def main(self, argv: Sequence[str] | None = None) -> int:
        """The process: serve until SIGINT or SIGTERM (exit 0), or exit 1 with the reason
        when the router or the peers it needs cannot be reached in time."""
        _, body = self.prepare(argv)
        return run_until_stopped(self.name, body)


def program(name: str) -> Program[Any]:
    """The program of the service package ``name`` (imported on demand: each pulls in its
    own heavy parts, pybullet or OMPL)."""
    if name not in SERVICE_PROGRAMS:
        raise KeyError(f"no service {name!r}; services: {', '.join(SERVICE_PROGRAMS)}")
    found: Program[Any] = importlib.import_module(f"eaog.services.{name}.node").PROGRAM
    return found


def program_of_command(command: Sequence[str]) -> tuple[str, list[str]] | None:
    """The service program and its arguments in a profile command:
    ``… -m eaog.deploy.cli service NAME ARGS`` or ``… -m eaog.services.NAME ARGS``; None for
    any other command."""
    words = list(command)
    if "-m" not in words[:-1]:
        return None
    module = words[words.index("-m") + 1]
    rest = words[words.index("-m") + 2:]
    if module == "eaog.deploy.cli" and rest[:1] == ["service"] and rest[1:2]:
        return (rest[1], rest[2:]) if rest[1] in SERVICE_PROGRAMS else None
    prefix = "eaog.services."
    if module.startswith(prefix) and module.removeprefix(prefix) in SERVICE_PROGRAMS:
        return module.removeprefix(prefix), rest
    return None


def main_of(name: str) -> NoReturn:
    """``python -m eaog.services.NAME``: the process ends with the service (``exit_now``)."""
    exit_now(program(name).main(sys.argv[1:]))
