"""``eaog up``: the supervisor, starting and watching a profile's stack until stopped."""

from __future__ import annotations

from typing import Any

from eaog.deploy.cli.args import verb


def add_parser(verbs: Any) -> None:
    from eaog.deploy import supervisor

    up = verb(verbs, "up", "start the stack from a profile and supervise it until stopped")
    supervisor.add_arguments(up)
    up.set_defaults(func=lambda args: supervisor.run(up, args))
