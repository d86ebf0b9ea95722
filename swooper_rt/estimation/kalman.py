"""Position/velocity Kalman filter: three per-axis constant-velocity filters in closed form.

Each world axis (x, y, z) carries a state ``(p, v)`` in (m, m/s) driven by white
acceleration noise of spectral density ``q = sigma_a**2`` ((m/s^2)^2/Hz) and
observed through a position measurement with variance ``r = sigma_p**2`` (m^2).
For a step ``dt`` the discrete model is::

    F = [[1, dt], [0, 1]]      Q = q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]      H = [1, 0]

The three axes see the same ``dt``, ``q``, ``r`` and prior, so they share one
2x2 covariance ``[[P00, P01], [P01, P11]]``; only the means are per axis. All
arithmetic is on plain floats (no per-call NumPy allocation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class ConstantVelocityKF:
    """Kalman filter on world position (m) and velocity (m/s), time in seconds.

    ``dt`` is taken from the measurement times, so irregular sample spacing is
    handled exactly. A step backwards in time (``t`` older than the filter) is
    applied as a zero-length prediction: the measurement still updates the state.
    """

    __slots__ = (
        "P00", "P01", "P11", "initialised", "px", "py", "pz", "q", "r", "t", "var_v0",
        "vx", "vy", "vz",
    )  # fmt: skip

    def __init__(self, accel_noise_mps2: float, position_noise_m: float, velocity_std_mps: float):
        self.q = accel_noise_mps2 * accel_noise_mps2
        self.r = position_noise_m * position_noise_m
        self.var_v0 = velocity_std_mps * velocity_std_mps
        self.initialised = False
        self.t = 0.0
        self.px = self.py = self.pz = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.P00 = self.r
        self.P01 = 0.0
        self.P11 = self.var_v0

    def reset(self, t: float, position: Sequence[float]) -> None:
        """Start from a measured position (m) at time ``t`` (s) with zero velocity."""
        self.t = t
        self.px, self.py, self.pz = position[0], position[1], position[2]
        self.vx = self.vy = self.vz = 0.0
        self.P00 = self.r
        self.P01 = 0.0
        self.P11 = self.var_v0
        self.initialised = True

    def predict(self, t: float, accel: Sequence[float] | None = None) -> None:
        """Propagate the state and covariance to time ``t`` (s); never moves backwards.

        ``accel`` (m/s^2, world) is a known acceleration input over the step (the
        IMU's specific force rotated to world, minus gravity); without it the
        model is constant velocity.
        """
        if accel is None:
            self._propagate(t, 0.0, 0.0, 0.0, False)
        else:
            self._propagate(t, accel[0], accel[1], accel[2], True)

    def predict_accel(self, t: float, ax: float, ay: float, az: float) -> None:
        """:meth:`predict` with the acceleration input given as three floats (m/s^2, world)."""
        self._propagate(t, ax, ay, az, True)

    def _propagate(self, t: float, ax: float, ay: float, az: float, aided: bool) -> None:
        dt = t - self.t
        if dt <= 0.0:
            return
        q = self.q
        if aided:
            h = 0.5 * dt * dt
            self.px += self.vx * dt + ax * h
            self.py += self.vy * dt + ay * h
            self.pz += self.vz * dt + az * h
            self.vx += ax * dt
            self.vy += ay * dt
            self.vz += az * dt
        else:
            self.px += self.vx * dt
            self.py += self.vy * dt
            self.pz += self.vz * dt
        dt2 = dt * dt
        self.P00 += 2.0 * dt * self.P01 + dt2 * self.P11 + q * dt2 * dt / 3.0
        self.P01 += dt * self.P11 + q * dt2 / 2.0
        self.P11 += q * dt
        self.t = t

    def update(self, position: Sequence[float]) -> None:
        """Fuse one position measurement (m, world) taken at the filter's current time."""
        self.update_xyz(position[0], position[1], position[2])

    def update_xyz(self, x: float, y: float, z: float) -> None:
        """:meth:`update` with the measured position given as three floats (m, world)."""
        s = self.P00 + self.r
        k0 = self.P00 / s
        k1 = self.P01 / s
        e = x - self.px
        self.px += k0 * e
        self.vx += k1 * e
        e = y - self.py
        self.py += k0 * e
        self.vy += k1 * e
        e = z - self.pz
        self.pz += k0 * e
        self.vz += k1 * e
        p11 = self.P11 - k1 * self.P01
        self.P00 = self.r * k0
        self.P01 = self.r * k1
        self.P11 = p11

    def step(self, t: float, position: Sequence[float]) -> None:
        """Predict to ``t`` (s) then fuse the position (m) measured there."""
        self.predict(t)
        self.update(position)

    def predicted_position(
        self, t: float, accel: Sequence[float] | None = None
    ) -> tuple[float, float, float]:
        """Mean position (m) at time ``t`` (s) without changing the filter."""
        dt = t - self.t
        if accel is None:
            return (self.px + self.vx * dt, self.py + self.vy * dt, self.pz + self.vz * dt)
        return self.predicted_position_accel(t, accel[0], accel[1], accel[2])

    def predicted_position_accel(
        self, t: float, ax: float, ay: float, az: float
    ) -> tuple[float, float, float]:
        """:meth:`predicted_position` with the acceleration input as three floats (m/s^2)."""
        dt = t - self.t
        h = 0.5 * dt * dt
        return (
            self.px + self.vx * dt + ax * h,
            self.py + self.vy * dt + ay * h,
            self.pz + self.vz * dt + az * h,
        )

    @property
    def p(self) -> list[float]:
        """Mean position (m, world) at the filter's time."""
        return [self.px, self.py, self.pz]

    @property
    def v(self) -> list[float]:
        """Mean velocity (m/s, world) at the filter's time."""
        return [self.vx, self.vy, self.vz]

    def position_std(self) -> float:
        """Current 1-sigma position uncertainty per axis (m)."""
        return math.sqrt(self.P00)

    def velocity_std(self) -> float:
        """Current 1-sigma velocity uncertainty per axis (m/s)."""
        return math.sqrt(self.P11)
