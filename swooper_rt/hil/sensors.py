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

from swooper_rt.hil.scenario import DropoutWindow


@dataclass
class MocapModel:
    """Noise, latency and dropouts of the motion-capture system."""

    rng: np.random.Generator
    rate_hz: float
    noise_m: float
    rot_noise_rad: float
    latency_s: float
    dropouts: Sequence[DropoutWindow] = ()
    start_time: float = 0.0
    """Runtime clock time of sample 0; dropout windows count from it."""

    def sample_time(self, k: int) -> float:
        """Time at which sample ``k`` is valid (s, runtime clock)."""
        return self.start_time + k / self.rate_hz

    def delivery_time(self, k: int) -> float:
        """Time at which sample ``k`` reaches the receiver (s, runtime clock)."""
        return self.sample_time(k) + self.latency_s

    def first_sample_delivered_after(self, t: float) -> int:
        """Index of the first sample whose delivery time is at or after ``t``."""
        return max(0, math.ceil((t - self.latency_s - self.start_time) * self.rate_hz - 1e-9))

    def dropped(self, body: str, t: float) -> bool:
        """Whether a sample of ``body`` valid at ``t`` (runtime clock) falls in a dropout."""
        return any(w.covers(body, t - self.start_time) for w in self.dropouts)

    def measure(
        self, position: Sequence[float], quat: Sequence[float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """A noisy (position (3,) m, quaternion (w, x, y, z)) of a true pose."""
        n = self.rng.normal(0.0, 1.0, 6).tolist()
        s = self.noise_m
        pos = np.array([position[0] + s * n[0], position[1] + s * n[1], position[2] + s * n[2]])
        r = self.rot_noise_rad
        return pos, perturb_quat(quat, r * n[3], r * n[4], r * n[5])


def perturb_quat(q: Sequence[float], rx: float, ry: float, rz: float) -> np.ndarray:
    """q * exp(r / 2): a (w, x, y, z) quaternion turned by the small body rotation vector r (rad),
    normalised with w >= 0."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        bw, bx, by, bz = 1.0, 0.0, 0.0, 0.0
    else:
        k = math.sin(angle / 2.0) / angle
        bw, bx, by, bz = math.cos(angle / 2.0), rx * k, ry * k, rz * k
    aw, ax, ay, az = q
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        norm = -norm
    return np.array([w / norm, x / norm, y / norm, z / norm])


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
