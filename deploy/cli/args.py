"""Argument types and the parser shape every verb shares."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from eaog.services.program import HelpFormatter


def verb(verbs: Any, name: str, summary: str, **kwargs: Any) -> argparse.ArgumentParser:
    """A verb's parser: ``summary`` in ``eaog --help`` and as its description, defaults shown
    in its ``--help``. (``verbs`` is argparse's private subparsers action.)"""
    parser: argparse.ArgumentParser = verbs.add_parser(
        name, help=summary, description=kwargs.pop("description", summary),
        formatter_class=HelpFormatter, **kwargs)
    return parser


def print_problems(problems: Sequence[object]) -> bool:
    """Print a checked file's problems (``FILE:LINE: …``) to stderr; whether there were any."""
    for problem in problems:
        print(problem, file=sys.stderr)
    return bool(problems)


def param(text: str) -> tuple[str, int]:
    """``NAME=INT``: a graph parameter."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=INT, got {text!r}")
    try:
        return name, int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"parameter {name!r}: {value!r} is not an integer") \
            from None


def budget(text: str) -> tuple[str, float]:
    """``NAME=NUMBER``: one of a mission's limits (``Budgets``' fields)."""
    from eaog.protocol.messages import Budgets

    name, sep, value = text.partition("=")
    known = ", ".join(Budgets.__struct_fields__)
    if not sep or name not in Budgets.__struct_fields__:
        raise argparse.ArgumentTypeError(f"expected NAME=NUMBER with NAME one of {known}, got "
                                         f"{text!r}")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"budget {name}: {value!r} is not a number") from None
    if name not in ("motion_planning_s", "wall_s") and not number.is_integer():
        raise argparse.ArgumentTypeError(f"budget {name}: {value!r} is not a whole number")
    if not number >= 0:
        raise argparse.ArgumentTypeError(f"budget {name}: {value!r} must be >= 0")
    return name, number


def delay(text: str) -> tuple[str, float]:
    """``SERVICE=SECONDS``: a service behind a slow link (one way, each direction)."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected SERVICE=SECONDS, got {text!r}")
    try:
        seconds = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--delay {name}: {value!r} is not a number of "
                                         "seconds") from None
    from eaog.deploy.profile import MAX_DELAY_S

    if not 0 <= seconds <= MAX_DELAY_S:
        raise argparse.ArgumentTypeError(f"--delay {name}: {seconds:g} s is not between 0 "
                                         f"and {MAX_DELAY_S:g} s")
    return name, seconds


def probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"{value} is not a probability in [0, 1)")
    return value


def motion_scale(text: str) -> float:
    """A multiple of a motion's time at the robot's speed limits (0: at once)."""
    from eaog.services.world.node import MAX_MOTION_TIME_SCALE

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value <= MAX_MOTION_TIME_SCALE:
        raise argparse.ArgumentTypeError(f"{value:g} is not between 0 (at once) and "
                                         f"{MAX_MOTION_TIME_SCALE:g}")
    return value


def shift(text: str) -> float:
    """A push in metres, as a disturbance plan allows one (0: none)."""
    from eaog.services.disturb import MAX_SHIFT_M

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of metres") from None
    if not 0.0 <= value <= MAX_SHIFT_M:
        raise argparse.ArgumentTypeError(f"{value:g} m is not between 0 and {MAX_SHIFT_M:g} m")
    return value


def positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def port(text: str) -> int:
    value = positive(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a TCP port (1-65535)")
    return value


def disks(text: str) -> int:
    """A number of Hanoi disks the graph allows and the scene can build (rings the gripper
    can hold)."""
    value = positive(text)
    from eaog.graphs.task import load_task
    from eaog.services.pr2.scene import hanoi_layout

    try:
        hanoi_layout(value, load_task("hanoi", {"disks": value}).scene.objects)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return value
