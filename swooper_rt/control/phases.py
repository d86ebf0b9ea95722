"""The mission's phases and the groups of them the tick asks about.

IDLE -> ARMED -> TAKEOFF -> HOVER -> APPROACH -> GRASP -> LIFT -> TERMINAL -> LAND -> DISARMED,
plus ABORT (fallback hover, then land): :mod:`swooper_rt.control.mission` moves between them.
"""

from __future__ import annotations

from enum import Enum
from typing import Final


class Phase(Enum):
    IDLE = "IDLE"
    ARMED = "ARMED"
    TAKEOFF = "TAKEOFF"
    HOVER = "HOVER"
    APPROACH = "APPROACH"
    GRASP = "GRASP"
    LIFT = "LIFT"
    TERMINAL = "TERMINAL"
    LAND = "LAND"
    DISARMED = "DISARMED"
    ABORT = "ABORT"


PILOT_PHASES: Final = frozenset({Phase.APPROACH, Phase.GRASP, Phase.LIFT})
"""The phases the grasp pilot (policy or classical) flies."""
FLYING_PHASES: Final = frozenset(
    {Phase.TAKEOFF, Phase.HOVER, Phase.APPROACH, Phase.GRASP, Phase.LIFT, Phase.TERMINAL,
     Phase.LAND, Phase.ABORT}
)  # fmt: skip
"""The phases in which the drone is (or may be) off the ground, motors spinning."""
