"""Position/velocity Kalman filter: three per-axis constant-velocity filters in closed form.

Each world axis (x, y, z) carries a state ``(p, v)`` in (m, m/s) driven by white
acceleration noise of spectral density ``q = sigma_a**2`` ((m/s^2)^2/Hz) and
observed through a position measurement with variance ``r = sigma_p**2`` (m^2).
For a step ``dt`` the discrete model is::

    F = [[1, dt], [0, 1]]      Q = q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]      H = [1, 0]

The three axes see the same ``dt``, ``q``, ``r`` and prior, so they share one
2x2 covariance ``[[P00, P01], [P01, P11]]``; only the means are per axis. All
arithmetic is on Python floats (no per-call NumPy allocation).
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

    __slots__ = ("P00", "P01", "P11", "initialised", "p", "q", "r", "t", "v", "var_v0")

    def __init__(self, accel_noise_mps2: float, position_noise_m: float, velocity_std_mps: float):
        self.q = accel_noise_mps2 * accel_noise_mps2
        self.r = position_noise_m * position_noise_m
        self.var_v0 = velocity_std_mps * velocity_std_mps
        self.initialised = False
        self.t = 0.0
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.P00 = self.r
        self.P01 = 0.0
        self.P11 = self.var_v0

    def reset(self, t: float, position: list[float]) -> None:
        """Start from a measured position (m) at time ``t`` (s) with zero velocity."""
        self.t = t
        self.p = [position[0], position[1], position[2]]
        self.v = [0.0, 0.0, 0.0]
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
        dt = t - self.t
        if dt <= 0.0:
            return
        p, v, q = self.p, self.v, self.q
        if accel is not None:
            h = 0.5 * dt * dt
            for i in range(3):
                p[i] += v[i] * dt + accel[i] * h
                v[i] += accel[i] * dt
        else:
            p[0] += v[0] * dt
            p[1] += v[1] * dt
            p[2] += v[2] * dt
        dt2 = dt * dt
        self.P00 += 2.0 * dt * self.P01 + dt2 * self.P11 + q * dt2 * dt / 3.0
        self.P01 += dt * self.P11 + q * dt2 / 2.0
        self.P11 += q * dt
        self.t = t

    def update(self, position: list[float]) -> None:
        """Fuse one position measurement (m, world) taken at the filter's current time."""
        s = self.P00 + self.r
        k0 = self.P00 / s
        k1 = self.P01 / s
        p, v = self.p, self.v
        for i in range(3):
            y = position[i] - p[i]
            p[i] += k0 * y
            v[i] += k1 * y
        p11 = self.P11 - k1 * self.P01
        self.P00 = self.r * k0
        self.P01 = self.r * k1
        self.P11 = p11

    def step(self, t: float, position: list[float]) -> None:
        """Predict to ``t`` (s) then fuse the position (m) measured there."""
        self.predict(t)
        self.update(position)

    def predicted_position(
        self, t: float, accel: Sequence[float] | None = None
    ) -> tuple[float, float, float]:
        """Mean position (m) at time ``t`` (s) without changing the filter."""
        dt = t - self.t
        p, v = self.p, self.v
        if accel is None:
            return (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt)
        h = 0.5 * dt * dt
        return (
            p[0] + v[0] * dt + accel[0] * h,
            p[1] + v[1] * dt + accel[1] * h,
            p[2] + v[2] * dt + accel[2] * h,
        )

    def position_std(self) -> float:
        """Current 1-sigma position uncertainty per axis (m)."""
        return math.sqrt(self.P00)

    def velocity_std(self) -> float:
        """Current 1-sigma velocity uncertainty per axis (m/s)."""
        return math.sqrt(self.P11)
