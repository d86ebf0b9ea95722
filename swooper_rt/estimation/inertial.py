"""An attitude and velocity that survive a mocap loss, from the IMU alone (pure).

While mocap is fresh the tracker follows the estimate, and learns the accelerometer's
vertical bias as the long-run mean of world-z specific force minus g (true vertical
acceleration averages ~0 in tracked flight; at rest on the ground the specific force is
exactly g, so it calibrates fast there). Without mocap it propagates the last fresh
attitude with every accepted gyro sample and the velocity with the accelerometer.
World frame z up, body FLU, SI.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import (
    quat_integrate_body_rates,
    quat_to_rotmat,
    rotmat_entries,
)
from swooper_rt.samples import ImuSample, StateEstimate
from swooper_rt.vecmath import vec3

BIAS_ALPHA_REST: Final = 0.02
"""Per-IMU-sample weight of the accelerometer-bias average at rest on the ground."""
BIAS_ALPHA: Final = 0.002
"""Per-IMU-sample weight of the accelerometer-bias average (~5 s at 100-150 Hz)."""
FRESH_S: Final = 0.05
"""Mocap younger than this resets the inertial attitude/velocity to the estimate (s)."""
IMPACT_MPS2: Final = 6.0
"""Upward world acceleration beyond this while propagating is taken as an impact (m/s^2)."""
STILL_MPS: Final = 0.05
"""Speed below which the drone counts as still for the bias calibration (m/s)."""
AIRBORNE_M: Final = 0.2
"""Height above home from which tracked flight refines the bias (m)."""
MAX_STEP_S: Final = 0.05
"""Longest propagation step between two IMU samples (s)."""


class InertialTracker:
    """See module docstring. :meth:`track` once a tick with the tick's accepted IMU
    samples; read :attr:`quaternion` (body -> world) and :attr:`velocity` (m/s, world)."""

    def __init__(self) -> None:
        self.quaternion: tuple[float, ...] | np.ndarray = (1.0, 0.0, 0.0, 0.0)
        self.velocity: tuple[float, ...] | np.ndarray = (0.0, 0.0, 0.0)
        self.bias_z = 0.0
        """Vertical accelerometer bias (m/s^2, world z): specific force minus g at rest."""
        self.impact = False
        """An upward acceleration spike (a touchdown) among the last propagated samples."""
        self._t = 0.0

    def track(
        self, imu: list[ImuSample], est: StateEstimate, grounded: bool, home_z: float
    ) -> None:
        """Follow ``est`` while mocap is fresh, else propagate with ``imu``. ``grounded``:
        the mission is on the ground (IDLE, ARMED, DISARMED); ``home_z`` (m) its home."""
        if est.valid and est.mocap_age <= FRESH_S:
            self._follow(imu, est, grounded, home_z)
        else:
            self._propagate(imu)

    def _follow(
        self, imu: list[ImuSample], est: StateEstimate, grounded: bool, home_z: float
    ) -> None:
        self.quaternion = est.quaternion_f
        self.velocity = est.velocity_f
        self._t = est.t
        vx, vy, vz = est.velocity_f
        still = math.sqrt(vx * vx + vy * vy + vz * vz) < STILL_MPS
        alpha = BIAS_ALPHA_REST if grounded and still else BIAS_ALPHA
        airborne = est.position_f[2] - home_z > AIRBORNE_M
        if imu and ((grounded and still) or airborne):
            w, x, y, z = est.quaternion_f
            r20, r21, r22 = rotmat_entries(w, x, y, z)[6:]  # world z row of R
            bias = self.bias_z
            for s in imu:
                fx, fy, fz = vec3(s.accel)
                a_z = r20 * fx + r21 * fy + r22 * fz - GRAVITY
                if abs(a_z) < 5.0:
                    bias += (a_z - bias) * alpha
            self.bias_z = bias

    def _propagate(self, imu: list[ImuSample]) -> None:
        self.impact = False
        for s in imu:
            if s.t <= self._t:
                continue
            dt = min(s.t - self._t, MAX_STEP_S)
            self._t = s.t
            self.quaternion = quat_integrate_body_rates(self.quaternion, s.gyro, dt)
            a = quat_to_rotmat(self.quaternion) @ s.accel
            a[2] -= GRAVITY + self.bias_z
            self.velocity = self.velocity + a * dt
            if a[2] > IMPACT_MPS2:
                self.impact = True
