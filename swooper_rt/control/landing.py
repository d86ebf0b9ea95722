"""One landing of the mission (pure): travel to the landing point, descend, touchdown.

A landing away from the current point climbs first and travels at hover height at least:
low, it would sweep through whatever is near (the table, the object). Touchdown is found
on any surface: at home height, or resting (commanded well below, not moving) for 0.5 s.
Positions in m, world; times in s on the runtime clock.
"""

from __future__ import annotations

from typing import Final

import numpy as np

from swooper_rt.config import MissionConfig
from swooper_rt.estimates import Vec3
from swooper_rt.samples import StateEstimate
from swooper_rt.vecmath import dist2

CARROT_M: Final = 0.2
"""How far ahead of the drone the travel setpoint runs on return flights (m)."""
ARRIVED_M: Final = 0.15
"""Horizontal distance to the landing point below which the descent starts (m)."""
BELOW_GROUND_M: Final = 0.2
"""The descent aims this far below home, so that it finishes (m)."""
REST_CONFIRM_S: Final = 0.5
"""Resting on a surface above home must last this long to count as touchdown (s)."""


class Landing:
    """From ``start`` (the drone's position) to ``xy`` (None: straight down) and down to the
    ground at ``home``'s height."""

    def __init__(
        self, cfg: MissionConfig, start: Vec3, home: Vec3, xy: tuple[float, float] | None = None
    ) -> None:
        self.cfg = cfg
        self.home = home
        x, y, z = start
        self.climb_xy: tuple[float, float] | None = None
        """Where the drone climbs before it travels (None: no climb, or done)."""
        if xy is not None and dist2(start, xy) > ARRIVED_M:
            safe_z = cfg.ground_height_m + cfg.hover_height_m
            self.target: Vec3 = (float(xy[0]), float(xy[1]), max(z, safe_z))
            self.climb_xy = (x, y)
        else:
            self.target = start
        """Where the descent starts (m, world)."""
        self.descent_t0: float | None = None
        self._still_since: float | None = None

    def height(self, t: float) -> float:
        """Desired height at ``t`` (m): the travel height, then down at ``land_speed_mps``."""
        if self.descent_t0 is None:
            return self.target[2]
        return max(
            self.target[2] - self.cfg.land_speed_mps * (t - self.descent_t0),
            self.home[2] - BELOW_GROUND_M,
        )

    def progress(self, t: float, est: StateEstimate) -> bool:
        """Advance (climb done, descent begun) at ``t``; True at touchdown."""
        pz = est.position[2]
        if self.descent_t0 is None:
            if self.climb_xy is not None and pz >= self.target[2] - 0.1:
                self.climb_xy = None  # high enough: now travel
            if dist2(est.position, self.target) < ARRIVED_M:
                self.descent_t0 = t
            return False
        on_ground = pz <= self.home[2] + self.cfg.land_touchdown_height_m
        blocked = self.height(t) < pz - 0.15  # commanded well below, not moving: resting
        if (on_ground or blocked) and abs(est.velocity[2]) < 0.1:
            if self._still_since is None:
                self._still_since = t
            return on_ground or t - self._still_since >= REST_CONFIRM_S
        self._still_since = None
        return False

    def setpoint(self, t: float, est: StateEstimate) -> tuple[Vec3, Vec3]:
        """Desired position (m) and feed-forward velocity (m/s), world, at ``t``."""
        z = self.height(t)
        if self.climb_xy is not None:
            x, y = self.climb_xy
            vx = vy = 0.0
        else:
            x, y, vx, vy = self._carrot(est, self.target[0], self.target[1])
        descending = self.descent_t0 is not None and z > self.home[2] - BELOW_GROUND_M
        vz = -self.cfg.land_speed_mps if descending else 0.0
        return (x, y, z), (vx, vy, vz)

    def _carrot(self, est: StateEstimate, gx: float, gy: float) -> tuple[float, ...]:
        """A setpoint at most ``CARROT_M`` ahead of the drone toward ``(gx, gy)`` with a
        feed-forward of ``travel_speed_mps``, as ``(x, y, vx, vy)`` (m, m/s, world): return
        flights stay slow and predictable."""
        px, py, _ = est.position
        dx, dy = gx - px, gy - py
        n = float(np.hypot(dx, dy))
        if n <= CARROT_M:
            return gx, gy, 0.0, 0.0
        ux, uy = dx / n, dy / n
        speed = self.cfg.travel_speed_mps
        return px + CARROT_M * ux, py + CARROT_M * uy, speed * ux, speed * uy
