"""``eaog up``: the supervisor, starting and watching a profile's stack until stopped."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import Any

import msgspec

from eaog.deploy.cli.args import delay, verb


def add_parser(verbs: Any) -> None:
    from eaog.deploy.profile import DEFAULT_PROFILE

    up = verb(verbs, "up", "start the stack from a profile and supervise it until stopped")
    up.add_argument("--profile", type=Path, default=DEFAULT_PROFILE, metavar="FILE",
                    help="TOML profile of the stack")
    up.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a profile variable, e.g. --set disks=4 (repeatable)")
    up.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                    help="where the router listens, instead of the profile's (repeatable; "
                    "the first is where the services connect), e.g. --listen "
                    "tcp/127.0.0.1:7447 --listen tcp/10.0.0.5:7447 to take a link from "
                    "another host too")
    up.add_argument("--access", type=Path, metavar="FOLDER",
                    help="the access folder, instead of the profile's: made at the first "
                    "start and kept, to copy to another host")
    up.add_argument("--slow-link", action="append", default=[], metavar="INTERFACE",
                    help="the network interface of a slow link to another host (a ground "
                    "station's): what the router forwards there is dropped when it is "
                    "congested or down, never holding back the stack's own traffic")
    up.add_argument("--delay", action="append", type=delay, default=[],
                    metavar="SERVICE=SECONDS", help="put SERVICE behind a loopback link that "
                    "delays each direction this long, e.g. --delay robot=1.0 (repeatable)")
    up.set_defaults(func=lambda args: run(up, args))


def run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """Run a profile's stack until SIGINT/SIGTERM. Exit codes: 0 after a requested stop, 1 when
    the stack cannot come up or a service exhausted its restarts, 2 for a bad profile, 130
    when interrupted while starting."""
    from eaog.deploy.profile import PLACEHOLDER, ProfileError, load_profile
    from eaog.deploy.supervisor import ServiceGaveUp, StackFailed, Supervisor
    from eaog.services.transport.signals import on_stop_signals

    variables: dict[str, str] = {}
    for text in args.set:
        name, sep, value = text.partition("=")
        if not sep or not PLACEHOLDER.fullmatch(f"{{{name}}}"):
            parser.error(f"--set needs NAME=VALUE, got {text!r}")
        variables[name] = value
    try:
        profile = load_profile(args.profile)
        if args.listen or args.access or args.slow_link:
            router = profile.router
            if args.listen:
                router = msgspec.structs.replace(router, listen=tuple(args.listen),
                                                 connect=args.listen[0])
            if args.access:
                router = msgspec.structs.replace(router, access=str(args.access))
            for interface in args.slow_link:
                router = msgspec.structs.replace(
                    router, args=(*router.args, "--slow-link", interface))
            profile = msgspec.structs.replace(profile, router=router)
        supervisor = Supervisor(profile, variables=variables, delays=dict(args.delay))
    except (ProfileError, ValueError) as exc:
        print(f"eaog supervisor: bad profile: {exc}", file=sys.stderr, flush=True)
        return 2

    on_stop_signals(supervisor.request_stop)
    # `eaog reset`: every service but the recorder starts over, for the next mission.
    signal.signal(signal.SIGHUP, lambda signum, frame: supervisor.request_reset())
    try:
        try:
            supervisor.start()
        except StackFailed as exc:
            print(f"eaog supervisor: {exc}", file=sys.stderr, flush=True)
            return 130 if exc.interrupted else 1
        while not supervisor.stop_requested:
            try:
                supervisor.watch()
            except ServiceGaveUp as exc:
                print(f"eaog supervisor: {exc}", file=sys.stderr, flush=True)
                return 1
        return 0
    finally:
        supervisor.stop()
        supervisor.say("stopped")
