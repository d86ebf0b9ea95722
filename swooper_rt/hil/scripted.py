"""Scripted inputs for the twin without the runtime: RC frames from SI commands, kinematic holds.

Used by the twin's physics tests and handy for experiments: they drive a
:class:`~swooper_rt.hil.twin.Twin` directly, step by step, through the same
:class:`~swooper_rt.betaflight.rc.RcEncoder` the runtime uses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from swooper_rt.betaflight.rc import RcEncoder
from swooper_rt.hil.twin import Twin


class ScriptedPilot:
    """Sends CTBR commands (mixer throttle, body rates rad/s FLU) to a twin as RC frames."""

    def __init__(self, twin: Twin) -> None:
        self.twin = twin
        self.encoder = RcEncoder(twin.cfg.rates, twin.cfg.drivers.fc)

    def send(
        self, throttle: float, rates: Sequence[float] = (0.0, 0.0, 0.0), armed: bool = True
    ) -> None:
        self.twin.push_rc(self.encoder.encode(throttle, np.asarray(rates, dtype=float), armed))

    def arm(self) -> None:
        """Arm with throttle low (and wait for the command latency to pass)."""
        self.send(0.0, armed=False)
        self.run(0.02)
        self.send(0.0, armed=True)
        self.run(self.twin.fc.latency_s + 3 * self.twin.dt)
        if not self.twin.fc.armed:
            raise RuntimeError(f"twin FC refused to arm: {self.twin.fc.arming_disable_flags}")

    def run(self, duration: float) -> None:
        """Advance the twin's time by ``duration`` seconds."""
        self.twin.step_to(self.twin.t + duration)

    def start_in_hover(self, position: Sequence[float], yaw: float = 0.0) -> float:
        """Armed, motors spun up to hover, drone at rest at ``position``; returns hover throttle."""
        self.arm()
        h = self.twin.hover_throttle()
        self.send(h)
        self.run(self.twin.fc.latency_s + 3 * self.twin.dt)
        self.twin.fc.settle_motors(h)
        self.twin.place_drone(position, yaw)
        return h

    def hold(self, position: Sequence[float], yaw: float, duration: float) -> None:
        """Keep the drone kinematically at a pose (teleported every step) for ``duration``."""
        n = round(duration / self.twin.dt)
        for _ in range(n):
            self.twin.place_drone(position, yaw)
            self.twin.step_to(self.twin.physics_time + self.twin.dt + 1e-9)
