"""The TMP Interface: from symbolic actions to planned, executed motions."""

from typing import Literal

#: How far ahead of deciding the TMP Interface plans (``TmpConfig.plan_ahead``): here, not
#: in the interface, so that the command line can name the choices without loading it.
PlanAhead = Literal["off", "hyperarc", "next"]
