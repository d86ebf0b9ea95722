"""The blind descent: down to the ground without mocap, on the IMU alone (pure).

Flown at BLIND_DESCENT on the inertial attitude and velocity of
:class:`~swooper_rt.estimation.inertial.InertialTracker`. It **brakes first**: height held
and the horizontal inertial speed braked at ``BRAKE_GAIN`` (tilt up to ``MAX_TILT_DEG``)
until it is below ``BRAKED_MPS`` (at most ``BRAKE_MAX_S``), since a drone losing mocap
mid-swoop is low and fast next to the table and sinking while it braked put it on the
table's edge; then a soft hold while it sinks at ``safety.blind_descent_mps``. A PI loop on
vertical speed (the integral absorbs a thrust model still wrong by tens of percent, e.g.
OTE not yet converged at take-off). It is over on touchdown (an impact spike, or resting:
not moving vertically for 1 s of descent) or at ``safety.blind_descent_max_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from swooper_rt.config import SafetyConfig
from swooper_rt.control.fallback import attitude_error, desired_rotation, limit_tilt
from swooper_rt.estimation.inertial import InertialTracker
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import quat_to_euler_zyx, quat_to_rotmat
from swooper_rt.samples import CtbrCommand

BRAKE_GAIN: Final = 2.5
"""1/s: horizontal braking, acceleration = -gain * inertial velocity."""
HOLD_GAIN: Final = 1.0
"""1/s: the same once braked (descending): the inertial velocity drifts (~0.1-0.2 m/s per
s), and a stiff loop would fly that drift."""
BRAKE_MAX_MPS2: Final = 4.0
"""Largest horizontal braking acceleration commanded (m/s^2)."""
MAX_TILT_DEG: Final = 25.0
"""Tilt limit of the thrust vector (deg)."""
BRAKED_MPS: Final = 0.15
"""The height is held until the inertial horizontal speed is below this (m/s), or for at
most ``BRAKE_MAX_S``."""
BRAKE_MAX_S: Final = 1.5
IMPACT_GRACE_S: Final = 0.3
"""An impact spike this early in the descent is the braking, not a touchdown (s)."""


@dataclass(frozen=True, slots=True)
class BlindStep:
    """One tick of the descent: the command, and why the descent is over (None: going on)."""

    command: CtbrCommand
    over: str | None = None


class BlindDescent:
    """See module docstring. :meth:`step` each tick of BLIND_DESCENT; :meth:`reset` once
    the descent is not flown (the next step starts a new one)."""

    def __init__(self, cfg: SafetyConfig, rate_hz: float) -> None:
        self.cfg = cfg
        self.dt = 1.0 / rate_hz
        self._start: float | None = None
        self._rest = 0.0
        self._iz = 0.0
        self._braked = False
        self._descent_t = 0.0

    @property
    def active(self) -> bool:
        return self._start is not None

    def reset(self) -> None:
        self._start = None

    def step(self, t: float, ins: InertialTracker, gripper: float) -> BlindStep:
        """The command at ``t`` (s) from the inertial state ``ins``, holding ``gripper``."""
        cfg, dt = self.cfg, self.dt
        if self._start is None:
            self._start = self._descent_t = t
            self._rest = 0.0
            self._iz = 0.0
            self._braked = False
        v = ins.velocity
        if not self._braked:
            slow = float(np.hypot(v[0], v[1])) < BRAKED_MPS
            self._braked = slow or t - self._start > BRAKE_MAX_S
            self._descent_t = t
        v_err = (-cfg.blind_descent_mps if self._braked else 0.0) - float(v[2])
        self._iz = float(np.clip(self._iz + 1.5 * v_err * dt, -4.0, 4.0))
        gain = HOLD_GAIN if self._braked else BRAKE_GAIN
        acc = np.array([-gain * v[0], -gain * v[1], GRAVITY + 2.0 * v_err + self._iz])
        acc[:2] = np.clip(acc[:2], -BRAKE_MAX_MPS2, BRAKE_MAX_MPS2)
        acc[2] = float(np.clip(acc[2], 0.4 * GRAVITY, 1.2 * GRAVITY))
        acc = limit_tilt(acc, math.radians(MAX_TILT_DEG))
        r = quat_to_rotmat(ins.quaternion)
        thrust = float(acc @ r[:, 2])
        _, _, yaw = quat_to_euler_zyx(ins.quaternion)
        e_r = attitude_error(r, desired_rotation(acc / np.linalg.norm(acc), yaw))
        rates = np.clip(-6.0 * e_r, -3.0, 3.0)
        rates = np.where(np.isfinite(rates), rates, 0.0)
        descending_s = t - self._descent_t if self._braked else 0.0
        resting = abs(float(v[2])) < 0.08 and descending_s > 1.0
        self._rest = self._rest + dt if resting else 0.0
        touchdown = (ins.impact and t - self._start > IMPACT_GRACE_S) or self._rest > 1.0
        # no early time limit: dead reckoning from a stale estimate cannot tell the height
        # well enough to cut the motors in the air; touchdown detection ends the descent
        timed_out = t - self._start > cfg.blind_descent_max_s
        over = "touchdown" if touchdown else "time limit" if timed_out else None
        return BlindStep(CtbrCommand(thrust, rates, gripper), over)
