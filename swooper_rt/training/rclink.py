"""The runtime's command path for N training drones, from a decoded action to the FC.

Collective thrust (m/s^2) goes through the runtime's thrust-gain estimate (the drone's
true gain times a hand-over error) and the airframe's thrust curve to a throttle, body
rates (rad/s) through the inverse rate curves, both as whole µs (:class:`RcTables`, the
runtime encoder's tables); each frame is delivered to the batched FC after the command
latency plus jitter (s), the newest due frame winning, as on a serial link.
"""

from __future__ import annotations

import numpy as np

from swooper_rt.hil.airframe import Airframe
from swooper_rt.training.batchfc import BatchFc, RcTables

CMD_SLOTS = 4
"""RC frames in flight at once (latency up to ~3 policy periods)."""


def throttle_for_thrust(shape: np.ndarray, airframe: Airframe) -> np.ndarray:
    """Throttle (0..1) whose motor output gives ``shape`` (N,), the wanted fraction of full
    thrust: the inverse of the airframe's quadratic thrust curve, then motor idle."""
    q, idle = airframe.thrust_curve_quadratic, airframe.motor_idle
    if q > 0.0:
        b = 1.0 - q
        hs = np.maximum(shape, 0.0)
        m = np.where(shape > 0.0, 2.0 * hs / (b + np.sqrt(b * b + 4.0 * q * hs)), 0.0)
    else:
        m = shape
    return np.clip((m - idle) / (1.0 - idle), 0.0, 1.0)


class RcLink:
    """RC frames (µs) of N drones in flight to their FC (see module doc)."""

    def __init__(self, airframe: Airframe, tables: RcTables, n: int) -> None:
        self.airframe = airframe
        self.tables = tables
        self.k_est = np.ones(n)
        """The runtime's estimate (m/s^2 at full motor output) per drone."""
        self.latency = np.zeros(n)
        """Command latency (s) per drone."""
        self.thr = np.full((n, CMD_SLOTS), 1000, dtype=np.int64)
        self.rate = np.full((n, CMD_SLOTS, 3), 1500, dtype=np.int64)
        self.due = np.full((n, CMD_SLOTS), np.inf)
        """Delivery time (s) of each slot; slot 0 the newest frame, inf an empty slot."""

    def reset(self, idx: np.ndarray, k_est: np.ndarray, latency: np.ndarray) -> None:
        """New episodes ``idx``: their gain estimate and latency, nothing in flight."""
        self.k_est[idx] = k_est
        self.latency[idx] = latency
        self.due[idx] = np.inf

    def send(self, t: np.ndarray, thrust: np.ndarray, rates: np.ndarray, jitter) -> None:
        """Encode ``thrust`` (N,) m/s^2 and body ``rates`` (N, 3) rad/s FLU at times ``t``
        (N,) s; each frame is due ``latency + jitter`` later, never before the one sent
        before it."""
        throttle = throttle_for_thrust(thrust / self.k_est, self.airframe)
        thr_us = self.tables.throttle_us(throttle)
        rate_us = self.tables.rate_us(rates)
        due = t + self.latency + jitter
        due = np.maximum(due, np.max(np.where(np.isfinite(self.due), self.due, -1), 1))
        self.thr = np.roll(self.thr, 1, axis=1)
        self.rate = np.roll(self.rate, 1, axis=1)
        self.due = np.roll(self.due, 1, axis=1)
        self.thr[:, 0], self.rate[:, 0], self.due[:, 0] = thr_us, rate_us, due

    def deliver(self, t: np.ndarray, fc: BatchFc) -> None:
        """Hand the newest frame due by ``t`` (N,) s to the FC; older ones are dropped."""
        due = self.due <= t[:, None] + 1e-9
        if not due.any():
            return
        newest = np.argmax(due, axis=1)  # slot 0 is the newest
        rows = np.flatnonzero(due.any(axis=1))
        slot = newest[rows]
        thr, sp = self.tables.decode(self.thr[rows, slot], self.rate[rows, slot])
        fc.set_rc(rows, thr, sp)
        keep = np.arange(CMD_SLOTS)[None, :] < slot[:, None]
        self.due[rows] = np.where(keep, self.due[rows], np.inf)
