"""The fixed joints a robot file makes move (``[joints.NAME]``): the checks of each, every
problem at its line, and the :class:`Move` the derived URDF is written with.

example-robot-data's Kinova Jaco2 declares its finger joints ``fixed`` (its URDF is the one a
visualiser needs, not a simulator), so nothing could open or close its hand. Rather than ship
a hand-edited copy of the URDF, the robot file says which fixed joints move, how (revolute or
prismatic), between which limits and about which axis; ``urdf.derive`` writes that into the
derived URDF every service loads, as it writes tool frames and added grippers.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from eaog.graphs.robot_model import JointSpec, near
from eaog.graphs.urdf import Move, Urdf

#: The widest range a revolute joint a file frees may have (rad): a full turn either way.
MAX_TURN_RAD = 2 * math.pi
#: The longest travel a prismatic joint a file frees may have (m).
MAX_TRAVEL_M = 2.0


def check_moves(urdf: Urdf, joints: dict[str, JointSpec],
                error: Callable[[tuple[str, ...], str], None]) -> list[Move]:
    """The moves of the file's ``[joints]`` tables that hold against ``urdf``; each problem
    goes to ``error(where, message)``, ``where`` the table (and field) it is about."""
    moves = []
    for name, spec in joints.items():
        where = ("joints", name)
        joint = urdf.joints.get(name)
        if joint is None:
            error(where, f"joints: the URDF has no joint {name!r}{near(name, urdf.joints)}")
            continue
        if joint.kind != "fixed":
            error(where, f"joints: {name!r} is {joint.kind} in the URDF already: "
                  "[joints] makes only fixed joints move")
            continue
        bound = MAX_TURN_RAD if spec.kind == "revolute" else MAX_TRAVEL_M
        unit = "rad" if spec.kind == "revolute" else "m"
        ok = True
        if not (math.isfinite(spec.lower) and math.isfinite(spec.upper)
                and -bound <= spec.lower < spec.upper <= bound):
            ok = False
            key = "lower" if not (math.isfinite(spec.lower) and -bound <= spec.lower <= bound) \
                else "upper"
            error((*where, key), f"joints: {name}'s limits [{spec.lower:g}, "
                  f"{spec.upper:g}]: lower < upper, each within ±{bound:g} {unit}")
        elif not spec.lower <= spec.fixed_at <= spec.upper:
            ok = False
            error((*where, "fixed_at"), f"joints: {name}'s fixed_at {spec.fixed_at:g} (where "
                  f"the URDF fixes it) is outside its limits [{spec.lower:g}, {spec.upper:g}]")
        axis = spec.axis if spec.axis is not None else joint.axis
        if axis is None:
            ok = False
            error(where, f"joints: {name} declares no axis in the URDF: give one "
                  "(axis = [x, y, z])")
        elif len(axis) != 3 or not all(math.isfinite(v) for v in axis) or \
                math.hypot(*axis) < 1e-6:
            ok = False
            error((*where, "axis"), "joints: axis is three numbers, not all 0")
        if ok and axis is not None:
            moves.append(Move(name, spec.kind, spec.lower, spec.upper, tuple(axis),
                              spec.fixed_at))
    return moves
