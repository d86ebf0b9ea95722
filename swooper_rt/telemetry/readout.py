"""What the rerun view derives from the ticks: the tracking split, the grasp pass and the
moment the camera can be framed. Pure (no rerun): fed one tick at a time, in order.

Units: m, s, m/s, world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swooper_rt.control.phases import PILOT_PHASES, Phase
from swooper_rt.telemetry.view import Framing, is_setpoint_step

NO_SETPOINT = (Phase.IDLE.value, Phase.ARMED.value, Phase.DISARMED.value)
"""Phases whose desired position is the drone's own (nothing is tracked)."""
GOAL_PHASES = tuple(p.value for p in PILOT_PHASES)
"""Phases whose desired position is the pilot's goal (grasp point, terminal), not a setpoint
to track."""
GOAL_PILOTS = ("policy", "classical")
PASS_PHASES = (Phase.APPROACH.value, Phase.GRASP.value)
FRAMING_WAIT_S = 3.0
"""Frame the camera without the object or the terminal when they are unknown this long
after home; without home this long after the first tick, send the view unframed."""


@dataclass(frozen=True)
class Tracking:
    """One tick's distances (m; NaN where they do not apply): to the pilot's goal
    (APPROACH..LIFT), to the fallback's setpoint, and the setpoint's step this tick."""

    goal: float = math.nan
    setpoint: float = math.nan
    step: float = math.nan


class TrackingSplit:
    """Separates the setpoint's steps from tracking: a setpoint that moved faster than the
    drone can fly (:func:`~.view.is_setpoint_step`) is a step, drawn on its own, and the
    distance lines break there instead of reading the jump as a tracking error."""

    def __init__(self) -> None:
        self._prev: np.ndarray | None = None
        self._prev_t = math.nan

    def update(
        self, t: float, phase: str, pilot: str, position: np.ndarray, desired: np.ndarray
    ) -> Tracking:
        """The tick at mission time ``t`` (s) with the drone at ``position`` and the mission's
        ``desired`` position (m, world)."""
        if phase in NO_SETPOINT or not (
            np.all(np.isfinite(position)) and np.all(np.isfinite(desired))
        ):
            self._prev = None
            return Tracking()
        prev, dt = self._prev, t - self._prev_t
        self._prev, self._prev_t = desired.copy(), t
        if prev is not None:
            step = float(np.linalg.norm(desired - prev))
            if is_setpoint_step(step, dt):
                return Tracking(step=step)
        d = float(np.linalg.norm(position - desired))
        if pilot in GOAL_PILOTS and phase in GOAL_PHASES:
            return Tracking(goal=d)
        if pilot == "fallback":
            return Tracking(setpoint=d)
        return Tracking()


class GraspPass:
    """The drone's pass by the grasp point: the distance still to go while it shrinks in
    APPROACH and GRASP, then the closest pass and the speed there."""

    def __init__(self) -> None:
        self.closest: tuple[float, float] | None = None
        """(distance m, speed m/s) at the closest point so far."""
        self.text = "grasp point"

    def update(self, phase: str, distance: float, speed: float) -> str:
        """The grasp point's label after a tick at ``distance`` (m) from it at ``speed`` (m/s)."""
        if phase not in PASS_PHASES or not math.isfinite(distance):
            return self.text
        if self.closest is None or distance < self.closest[0]:
            self.closest = (distance, speed)
            self.text = f"grasp point: {distance * 100:.0f} cm to go"
        else:
            d, v = self.closest
            self.text = f"grasp point: passed {d * 100:.1f} cm off at {v:.2f} m/s"
        return self.text


class FramingWatch:
    """Collects what the camera must frame (home: the first valid drone position; the
    object's first position; the terminal) and says when the view can be sent."""

    def __init__(self, ground_z: float, hover_height_m: float, table_xy_m: tuple[float, float]):
        self.ground_z = ground_z
        self.hover_height_m = hover_height_m
        self.table_xy_m = table_xy_m
        self.home: tuple[float, float, float] | None = None
        self.object: tuple[float, float, float] | None = None
        self.terminal: tuple[float, float, float] | None = None
        self._first_t: float | None = None
        self._home_t = math.nan

    def see(
        self,
        t: float,
        drone: np.ndarray | None,
        obj: np.ndarray | None,
        terminal: np.ndarray | None,
    ) -> None:
        """The tick at mission time ``t`` (s): valid positions (m, world) or None."""
        if self._first_t is None:
            self._first_t = t
        if self.home is None and drone is not None:
            self.home, self._home_t = _triple(drone), t
        if self.object is None and obj is not None:
            self.object = _triple(obj)
        if terminal is not None:
            self.terminal = _triple(terminal)

    def ready(self, t: float) -> bool:
        """Whether to frame now: everything is known, or home is and the rest is late."""
        if self.home is None:
            return False
        return (self.object is not None and self.terminal is not None) or (
            t - self._home_t >= FRAMING_WAIT_S
        )

    def late(self, t: float) -> bool:
        """Whether home is still unknown :data:`FRAMING_WAIT_S` after the first tick."""
        return (
            self.home is None and self._first_t is not None and t - self._first_t >= FRAMING_WAIT_S
        )

    def framing(self) -> Framing:
        assert self.home is not None
        return Framing(
            self.home,
            self.object,
            self.terminal,
            self.ground_z,
            self.hover_height_m,
            self.table_xy_m,
        )


def _triple(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
