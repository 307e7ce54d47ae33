"""Out of another robot's way: the drive an idle robot makes when another's request found
no room where it stands (the TMP Interface's service asks it, then tries the request again).

Not a hyper-arc of the graph: a motion no task state depends on, like tucking an arm before a
drive. Back to where the scene stood the robot at the start first (the scene's starts are
out of the way of the areas); if it cannot get there (the other robot blocks the way back:
two robots side by side along the lab's devices, each where the other must pass) or stands
there already, to the nearest area of the scene that the waiting request's drives do not go
to, at most ``MAKE_WAY_TRIES`` goals in all. Two robots each blocking the other's drive and
the other's way back would otherwise wait for each other until the mission's bounds end it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Final

from eaog.protocol.messages import (
    Action,
    ActionKind,
    ActionRequest,
    ActionResult,
    FailureReason,
    Outcome,
)
from eaog.services.pr2.model import BASE_AGENT
from eaog.services.tmp_interface.skills.navigate import START, middle

if TYPE_CHECKING:
    from eaog.services.tmp_interface.interface import TmpInterface

#: Goals a drive out of the way tries at most: the start, then the two nearest areas.
MAKE_WAY_TRIES: Final = 3


def make_way(tmpi: TmpInterface, request_id: str, avoid: Sequence[str] = ()) -> ActionResult:
    """Drive ``tmpi``'s base out of the way of another robot's request ``request_id``,
    whose drives go to the areas ``avoid``: the first goal it gets to (see the module
    docstring), its ids ``ID/way`` then ``ID/way/K`` (derived from the waiting request's,
    so the journal resumes one after a restart); ``no_room`` if none."""
    here = tmpi.world_model.start(tmpi.kb.snapshot()).base[:2]
    areas = tmpi.scene.areas if tmpi.scene is not None else {}
    nearest = sorted((a for a in areas if a not in avoid),
                     key=lambda a: math.dist(here, middle(areas[a].region)))
    for k, goal in enumerate([START, *nearest][:MAKE_WAY_TRIES]):
        drives = tmpi.navigations
        result = tmpi.attempt(ActionRequest(
            f"{request_id}/way" + (f"/{k}" if k else ""), 0, "make_way",
            [Action(ActionKind.NAVIGATE, BASE_AGENT, {"to": goal})]))
        if result.outcome is Outcome.SUCCEEDED and tmpi.navigations > drives:
            tmpi.made_way += 1
            return result
    return ActionResult(f"{request_id}/way", Outcome.INFEASIBLE, FailureReason.NO_ROOM,
                        detail=f"{tmpi.reach.robot_id} found no way out of the way")

