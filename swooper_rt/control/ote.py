"""Online throttle estimation: mixer throttle <-> mass-normalised collective thrust.

Model (``OteConfig``)::

    a_z = k * h(u),   h(u) = (1 - q) m + q m^2,   m = idle + (1 - idle) u

``a_z`` is the body-z specific force (m/s^2, accelerometer z in body FLU),
which in flight is the collective thrust over mass whatever the drone's
motion; ``u`` the mixer throttle in [0, 1]; ``m`` Betaflight's motor output
after ``motor_idle``; ``q`` the thrust curvature (0: thrust affine in the motor
output, 1: thrust ~ output^2). Only the gain ``k`` (m/s^2 at full output) is
estimated: it absorbs mass changes (a grasped object) and battery sag. The
default is q = 0 with Betaflight's idle: the affine model px4ctrl flies
(a_z = k u) plus the idle offset. One gain fits any curve at the operating
point; the curvature only matters away from hover, so set q from a thrust
stand rather than guess it.

Estimator: scalar recursive least squares with forgetting (px4ctrl, FACTS 7)
written with an explicit measurement variance ``R`` so that the prior
(``initial_gain_std_frac``) and the noise have units::

    gamma = 1 / (rho R + phi P phi),  K = P phi gamma,
    k += K (a_z - phi k),  P = (1 - K phi) P / rho,   phi = h(u)

with ``rho = exp(-dt / forgetting_time_s)`` per update (``dt`` = time since the
previous accepted update), so the memory is the same at any IMU rate. Each
measurement is paired with the command sent ``delay_s`` before it (a ring
buffer of sent commands). Updates happen only when the caller says the model
holds (airborne), the paired throttle is above ``min_throttle_update``, and
the innovation is within ``outlier_mps2``. Outliers of one sign that persist
for ``recovery_s`` mean the model really changed: the covariance is reopened
to the prior and the sample is used. The gain is clamped to
[gain_min_frac, gain_max_frac] * k0.
"""

from __future__ import annotations

import math
from typing import Final

from swooper_rt.config import OteConfig
from swooper_rt.frames import GRAVITY

_COMMAND_BUFFER: Final = 512


def motor_output(u: float, idle: float) -> float:
    """Betaflight motor output (0..1) for mixer throttle ``u`` with ``motor_idle`` ``idle``."""
    return idle + (1.0 - idle) * u


def thrust_shape(u: float, idle: float, q: float) -> float:
    """h(u): collective thrust as a fraction of full thrust for mixer throttle ``u``."""
    m = motor_output(u, idle)
    return (1.0 - q) * m + q * m * m


def throttle_for_shape(h: float, idle: float, q: float) -> float:
    """Inverse of :func:`thrust_shape`: mixer throttle (unclipped) giving thrust fraction ``h``."""
    if q <= 0.0:
        m = h
    else:
        b = 1.0 - q
        m = 2.0 * h / (b + math.sqrt(b * b + 4.0 * q * max(h, 0.0))) if h > 0.0 else 0.0
    return (m - idle) / (1.0 - idle)


class ThrottleEstimator:
    """Online estimate of the throttle -> thrust gain (see module doc); time is an argument."""

    def __init__(self, cfg: OteConfig) -> None:
        if not 0.0 <= cfg.motor_idle < 1.0:
            raise ValueError(f"motor_idle must be in [0, 1), got {cfg.motor_idle}")
        self.cfg = cfg
        self._idle = cfg.motor_idle
        self._q = cfg.thrust_curve_quadratic
        self.gain0 = GRAVITY / thrust_shape(cfg.hover_throttle, self._idle, self._q)
        """Initial gain k0 (m/s^2 at full motor output) implied by ``hover_throttle``."""
        self.gain_min = cfg.gain_min_frac * self.gain0
        self.gain_max = cfg.gain_max_frac * self.gain0
        self._p0 = (cfg.initial_gain_std_frac * self.gain0) ** 2
        self._r = cfg.accel_noise_mps2**2
        # the per-sample settings, read once
        self._delay = cfg.delay_s
        self._max_command_age = cfg.max_command_age_s
        self._min_throttle = cfg.min_throttle_update
        self._outlier = cfg.outlier_mps2
        self._recovery_s = cfg.recovery_s
        self._min_valid_updates = cfg.min_valid_updates
        self._forgetting_time_s = cfg.forgetting_time_s
        # commands sent: times (s) and throttles, oldest first, at most 2 x _COMMAND_BUFFER
        self._cmd_t: list[float] = []
        self._cmd_u: list[float] = []
        self.counters: dict[str, int] = {
            "accepted": 0,
            "not_in_flight": 0,
            "low_throttle": 0,
            "no_command": 0,
            "outlier": 0,
            "bad_input": 0,
            "recoveries": 0,
            "saturated": 0,
        }
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Back to the prior (k0, P0); the command history is kept."""
        self._k = self.gain0
        self._p = self._p0
        self._last_update_t: float | None = None
        self._outlier_since: float | None = None
        self._outlier_sign = 0.0
        self._updates_since_reset = 0
        self._saturated = False
        self._last_innovation = 0.0

    @property
    def gain(self) -> float:
        """Estimated gain k (m/s^2 of specific force at full motor output)."""
        return self._k

    @property
    def hover_throttle(self) -> float:
        """Mixer throttle in [0, 1] that holds hover (1 g) with the current gain."""
        return self.throttle_for(GRAVITY)

    @property
    def valid(self) -> bool:
        """Enough accepted updates since the last reset and the gain not pinned at a bound."""
        return self._updates_since_reset >= self._min_valid_updates and not self._saturated

    def thrust_for(self, throttle: float) -> float:
        """Predicted mass-normalised collective thrust (m/s^2) for mixer throttle in [0, 1]."""
        u = min(max(throttle, 0.0), 1.0)
        return self._k * thrust_shape(u, self._idle, self._q)

    def throttle_for(self, thrust_mps2: float) -> float:
        """Mixer throttle in [0, 1] for a mass-normalised collective thrust (m/s^2)."""
        if not math.isfinite(thrust_mps2):
            raise ValueError(f"thrust command must be finite, got {thrust_mps2}")
        u = throttle_for_shape(thrust_mps2 / self._k, self._idle, self._q)
        return min(max(u, 0.0), 1.0)

    def state(self) -> dict:
        """Telemetry snapshot (plain floats, ints and bools)."""
        return {
            "gain": self._k,
            "gain0": self.gain0,
            "gain_ratio": self._k / self.gain0,
            "hover_throttle": self.hover_throttle,
            "valid": self.valid,
            "saturated": self._saturated,
            "variance": self._p,
            "last_innovation_mps2": self._last_innovation,
            "last_update_t": self._last_update_t,
            **self.counters,
        }

    # ------------------------------------------------------------------ inputs

    def record_command(self, t: float, throttle: float) -> None:
        """Remember the mixer throttle actually sent at time ``t`` (s). Bad input is counted."""
        times = self._cmd_t
        if not (math.isfinite(t) and math.isfinite(throttle)) or (times and t < times[-1]):
            self.counters["bad_input"] += 1
            return
        times.append(t)
        self._cmd_u.append(min(max(throttle, 0.0), 1.0))
        if len(times) > 2 * _COMMAND_BUFFER:
            del times[:_COMMAND_BUFFER]
            del self._cmd_u[:_COMMAND_BUFFER]

    def command_at(self, t: float) -> float | None:
        """The throttle in force at time ``t`` (zero-order hold), or None if unknown or stale."""
        times = self._cmd_t
        for k in range(len(times) - 1, -1, -1):
            tc = times[k]
            if tc <= t:
                return self._cmd_u[k] if t - tc <= self._max_command_age else None
        return None

    def update(self, t: float, accel_z_mps2: float, in_flight: bool) -> bool:
        """One measurement of body-z specific force (m/s^2) at time ``t``; True if it was used.

        ``in_flight`` is the caller's word that the model holds (airborne, not
        touching the ground or a table).
        """
        if not (math.isfinite(t) and math.isfinite(accel_z_mps2)):
            self.counters["bad_input"] += 1
            return False
        if not in_flight:
            self.counters["not_in_flight"] += 1
            self._outlier_since = None
            return False
        u = self.command_at(t - self._delay)
        if u is None:
            self.counters["no_command"] += 1
            return False
        if u < self._min_throttle:
            self.counters["low_throttle"] += 1
            return False
        phi = thrust_shape(u, self._idle, self._q)
        innovation = accel_z_mps2 - self._k * phi
        self._last_innovation = innovation
        if abs(innovation) > self._outlier and not self._model_changed(t, innovation):
            self.counters["outlier"] += 1
            return False
        self._outlier_since = None
        self._rls_step(t, phi, innovation)
        return True

    # ------------------------------------------------------------------ internals

    def _model_changed(self, t: float, innovation: float) -> bool:
        """Track a run of same-sign outliers; True (and reopen P) once it lasts ``recovery_s``."""
        sign = math.copysign(1.0, innovation)
        if self._outlier_since is None or sign != self._outlier_sign:
            self._outlier_since, self._outlier_sign = t, sign
            return False
        if self._recovery_s <= 0.0 or t - self._outlier_since < self._recovery_s:
            return False
        self.counters["recoveries"] += 1
        self._p = max(self._p, self._p0)
        return True

    def _forgetting(self, t: float) -> float:
        tau = self._forgetting_time_s
        if self._last_update_t is None:
            return 1.0
        dt = min(max(t - self._last_update_t, 0.0), tau)
        return math.exp(-dt / tau)

    def _rls_step(self, t: float, phi: float, innovation: float) -> None:
        rho = self._forgetting(t)
        gamma = 1.0 / (rho * self._r + phi * self._p * phi)
        k_gain = self._p * phi * gamma
        k = self._k + k_gain * innovation
        self._p = min((1.0 - k_gain * phi) * self._p / rho, self._p0)
        self._saturated = not self.gain_min <= k <= self.gain_max
        self.counters["saturated"] += self._saturated
        self._k = min(max(k, self.gain_min), self.gain_max)
        self._last_update_t = t
        self._updates_since_reset += 1
        self.counters["accepted"] += 1
