"""Simulated sensors of the twin: motion capture and the flight controller's IMU.

All randomness comes from ``numpy.random.Generator`` objects handed in by the
twin (spawned from the run's seed), so the same seed gives the same run.

- Mocap: poses of the drone and the object at ``rate_hz`` (sample k valid at
  k / rate_hz), Gaussian position noise (m) and small-rotation orientation
  noise (rad), delivered ``latency_s`` after they were valid, nothing during
  dropout windows.
- IMU: gyro (rad/s, body FLU) and specific force (m/s^2, body FLU: true
  acceleration minus gravity, rotated into the body; +g on z in hover), each
  with a constant per-run bias and white noise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swooper_rt.estimation.rotations import quat_multiply, quat_normalize
from swooper_rt.hil.scenario import DropoutWindow


def small_rotation_quat(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation vector (rad)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = rotvec / angle
    s = math.sin(angle / 2.0)
    return np.array([math.cos(angle / 2.0), axis[0] * s, axis[1] * s, axis[2] * s])


def specific_force_body(
    accel_world: np.ndarray, r_body_to_world: np.ndarray, g: float
) -> np.ndarray:
    """What an accelerometer reads (m/s^2, body): R^T (a - g_vec) with g_vec = (0, 0, -g)."""
    return r_body_to_world.T @ (accel_world + np.array([0.0, 0.0, g]))


@dataclass
class MocapModel:
    """Noise, latency and dropouts of the motion-capture system."""

    rng: np.random.Generator
    rate_hz: float
    noise_m: float
    rot_noise_rad: float
    latency_s: float
    dropouts: Sequence[DropoutWindow] = ()

    def sample_time(self, k: int) -> float:
        """Time at which sample ``k`` is valid (s)."""
        return k / self.rate_hz

    def delivery_time(self, k: int) -> float:
        """Time at which sample ``k`` reaches the receiver (s)."""
        return k / self.rate_hz + self.latency_s

    def dropped(self, body: str, t: float) -> bool:
        return any(w.covers(body, t) for w in self.dropouts)

    def measure(self, position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A noisy (position (3,) m, quaternion (w, x, y, z)) of a true pose."""
        pos = position + self.rng.normal(0.0, self.noise_m, 3) if self.noise_m > 0 else position
        if self.rot_noise_rad > 0:
            quat = quat_normalize(
                quat_multiply(
                    quat, small_rotation_quat(self.rng.normal(0.0, self.rot_noise_rad, 3))
                )
            )
        return np.array(pos, dtype=float), np.array(quat, dtype=float)


@dataclass
class ImuModel:
    """Gyro and accelerometer bias and noise (body FLU)."""

    rng: np.random.Generator
    gyro_noise: float
    accel_noise: float
    gyro_bias_sigma: float
    accel_bias_sigma: float

    def __post_init__(self) -> None:
        self.gyro_bias = self.rng.normal(0.0, self.gyro_bias_sigma, 3)
        self.accel_bias = self.rng.normal(0.0, self.accel_bias_sigma, 3)

    def measure(
        self, gyro: np.ndarray, specific_force: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(gyro rad/s, specific force m/s^2), both body FLU, with bias and noise."""
        n = self.rng.normal(0.0, 1.0, 6)
        return (
            gyro + self.gyro_bias + self.gyro_noise * n[:3],
            specific_force + self.accel_bias + self.accel_noise * n[3:],
        )
