"""A simulated Betaflight flight controller (pure NumPy, no pybullet).

RC channels (µs, FC channel order) -> the runtime's own :class:`RcDecoder`
(same rate curves and throttle curve the command side inverts) -> rate PID on
the gyro (P, I, D on measurement, Betaflight-like gains in SI) -> QUADX mixer
with motor idle and airmode -> first-order motor lag -> per-motor thrust (N)
and total rotor drag torque about body z (N m).

Arming follows Betaflight: the arm switch arms only while the throttle is
below min_check and the frame is level within 25 deg; an arm switch raised
while blocked latches ``ARM_SWITCH`` until it is lowered. Disarmed = motors
off. RC frames take effect ``latency_s`` after they were pushed. Battery sag
is a thrust gain falling by ``battery_sag_per_min`` per armed minute.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from swooper_rt.betaflight.channels import frame_valid
from swooper_rt.betaflight.rc import RcDecoder
from swooper_rt.config import FcDriverConfig, RateProfileConfig
from swooper_rt.hil.airframe import MOTOR_POS_SIGNS, MOTOR_SPIN_YAW, Airframe

SMALL_ANGLE_RAD = math.radians(25.0)
MIN_BATTERY_GAIN = 0.5


@dataclass(frozen=True, slots=True)
class DecodedRc:
    """What the FC makes of one RC frame (SI, body FLU)."""

    throttle: float
    """Mixer throttle in [0, 1] (0 at or below min_check)."""
    rates: np.ndarray
    """Rate setpoint (3,) rad/s, body FLU."""
    arm_switch: bool


class RcDecoding(Protocol):
    """Turns RC channels (µs, FC channel order) into a :class:`DecodedRc`."""

    def __call__(self, channels_us: Sequence[int]) -> DecodedRc: ...


def betaflight_rc_decoding(profile: RateProfileConfig, fc: FcDriverConfig) -> RcDecoding:
    """The runtime's :class:`RcDecoder` as the FC's receiver; frames with a channel outside
    885..2115 µs are rejected like Betaflight marks them bad."""
    decoder = RcDecoder(profile, fc)

    def decode(channels_us: Sequence[int]) -> DecodedRc:
        if not frame_valid(channels_us):
            raise ValueError("channel outside 885..2115 us")
        throttle, rates, armed = decoder.decode(channels_us)
        return DecodedRc(throttle, rates, armed)

    return decode


def mixer_matrix() -> tuple[tuple[float, float, float], ...]:
    """QUADX mix, one row per motor 1..4: its share of roll, pitch and yaw output (body FLU)."""
    return tuple(
        (float(sy), float(-sx), float(spin))
        for (sx, sy), spin in zip(MOTOR_POS_SIGNS, MOTOR_SPIN_YAW, strict=True)
    )


def mix_motors(
    throttle: float,
    pid: Sequence[float],
    mix: Sequence[Sequence[float]],
    airmode_active: bool,
) -> list[float]:
    """Motor demands in [0, 1] before idle mapping (Betaflight-style mixer).

    The axis mix is scaled down when its spread exceeds the motor range; with
    airmode active (or throttle above 0.5) throttle is shifted so no motor
    clips, otherwise motors simply clip at 0 and 1.
    """
    r, p, y = pid
    m = [row[0] * r + row[1] * p + row[2] * y for row in mix]
    lo, hi = min(m), max(m)
    spread = hi - lo
    if spread > 1.0:
        m = [v / spread for v in m]
        lo, hi = lo / spread, hi / spread
    if airmode_active or throttle > 0.5:
        throttle = min(max(throttle, -lo), 1.0 - hi)
    return [min(1.0, max(0.0, v + throttle)) for v in m]


class SimFc:
    """The simulated FC. Call :meth:`push_rc` with frames, :meth:`step` every physics step.

    The per-step path works on plain floats (it runs at the physics rate);
    :attr:`motor` and :attr:`iterm` are exposed as arrays.
    """

    def __init__(
        self,
        airframe: Airframe,
        decode: RcDecoding,
        *,
        latency_s: float = 0.0,
        battery_sag_per_min: float = 0.0,
        thrust_gain: float = 1.0,
    ) -> None:
        self.airframe = airframe
        self._decode = decode
        self.latency_s = latency_s
        self.battery_sag_per_min = battery_sag_per_min
        self.thrust_gain = thrust_gain
        pid = airframe.pid
        self._kp, self._ki, self._kd = pid.kp, pid.ki, pid.kd
        self._sum_limit = pid.pid_sum_limit
        self._iterm_limit = pid.iterm_limit
        self._mix = mixer_matrix()
        self._idle = airframe.motor_idle
        self._tmax = airframe.max_thrust_per_motor_n
        self._q = airframe.thrust_curve_quadratic
        self._yaw_k = tuple(airframe.torque_per_thrust_m * s for s in MOTOR_SPIN_YAW)
        self._pending: deque[tuple[float, tuple[int, ...]]] = deque()
        self.rc: DecodedRc = DecodedRc(0.0, np.zeros(3), False)
        self._setpoint = (0.0, 0.0, 0.0)
        self.rc_frames = 0
        self.rc_rejected = 0
        self.armed = False
        self.airmode_active = False
        self.arm_switch_latched = False
        self.armed_time_s = 0.0
        self._iterm = [0.0, 0.0, 0.0]
        self._motor = [0.0, 0.0, 0.0, 0.0]
        self._motor_cmd = [0.0, 0.0, 0.0, 0.0]
        self._prev_gyro: Sequence[float] | None = None
        self._alpha_dt = (0.0, 0.0)
        self.tilt = 0.0

    @property
    def motor(self) -> np.ndarray:
        """Motor outputs (4,) in [0, 1] after the lag, motors 1..4."""
        return np.array(self._motor)

    @property
    def iterm(self) -> np.ndarray:
        return np.array(self._iterm)

    # ------------------------------------------------------------------ inputs

    def push_rc(self, t: float, channels_us: Sequence[int]) -> None:
        """Queue an RC frame received at time ``t`` (s); it acts at ``t + latency_s``."""
        self._pending.append((t + self.latency_s, tuple(int(c) for c in channels_us)))

    def _apply_due_rc(self, t: float) -> None:
        while self._pending and self._pending[0][0] <= t + 1e-12:
            _, ch = self._pending.popleft()
            try:
                self.rc = self._decode(ch)
            except (ValueError, IndexError, TypeError):
                self.rc_rejected += 1
                continue
            self._setpoint = tuple(float(v) for v in self.rc.rates)
            self.rc_frames += 1

    def rebase(self, t: float) -> None:
        """Frames still pending take effect at ``t`` + latency (the clock moved under them)."""
        self._pending = deque((t + self.latency_s, ch) for _, ch in self._pending)

    def settle_motors(self, throttle: float) -> None:
        """Set the motor lag to its steady state for ``throttle`` with zero axis demand
        (scripted tests that start in flight)."""
        u = self._idle + (1.0 - self._idle) * min(max(throttle, 0.0), 1.0)
        self._motor = [u, u, u, u]

    # ------------------------------------------------------------------ state

    @property
    def battery_gain(self) -> float:
        """Thrust gain of the battery (1 fresh, falling while armed)."""
        return max(MIN_BATTERY_GAIN, 1.0 - self.battery_sag_per_min * self.armed_time_s / 60.0)

    @property
    def arming_disable_flags(self) -> tuple[str, ...]:
        """Betaflight arming-disable flag names that currently block arming."""
        flags = []
        if self.rc_frames == 0:
            flags.append("RXLOSS")
        if not self.armed and self.rc.throttle > 0.0:
            flags.append("THROTTLE")
        if not self.armed and self.tilt > SMALL_ANGLE_RAD:
            flags.append("ANGLE")
        if self.arm_switch_latched:
            flags.append("ARM_SWITCH")
        return tuple(flags)

    def _update_arming(self) -> None:
        if not self.rc.arm_switch:
            self.armed = False
            self.arm_switch_latched = False
            self.airmode_active = False
            return
        if self.armed or self.arm_switch_latched:
            return
        blocked = [f for f in self.arming_disable_flags if f != "ARM_SWITCH"]
        if blocked:
            self.arm_switch_latched = True
        else:
            self.armed = True

    # ------------------------------------------------------------------ the loop

    def step(self, t: float, dt: float, gyro: Sequence[float], tilt: float) -> list[float]:
        """Advance the FC by ``dt`` at time ``t`` with body rates ``gyro`` (rad/s, FLU)
        and tilt (rad); returns the per-motor thrust in N (motors 1..4)."""
        self.tilt = tilt
        if self._pending and self._pending[0][0] <= t + 1e-12:
            self._apply_due_rc(t)
        self._update_arming()
        prev = self._prev_gyro
        self._prev_gyro = gyro
        if not self.armed:
            self._iterm = [0.0, 0.0, 0.0]
            self._motor_cmd = [0.0, 0.0, 0.0, 0.0]
        else:
            self._motor_cmd = self._armed_motor_commands(dt, gyro, prev)
        if self._alpha_dt[1] != dt:
            self._alpha_dt = (1.0 - math.exp(-dt / self.airframe.motor_time_constant_s), dt)
        a = self._alpha_dt[0]
        q = self._q
        k = self._tmax * self.thrust_gain * self.battery_gain
        motor = [m + a * (c - m) for m, c in zip(self._motor, self._motor_cmd, strict=True)]
        self._motor = motor
        return [k * ((1.0 - q) * u + q * u * u) for u in motor]

    def _armed_motor_commands(
        self, dt: float, gyro: Sequence[float], prev: Sequence[float] | None
    ) -> list[float]:
        self.armed_time_s += dt
        throttle = self.rc.throttle
        cfg = self.airframe.pid
        if cfg.airmode and throttle >= cfg.airmode_latch_throttle:
            self.airmode_active = True
        integrate = self.airmode_active or throttle > 0.0
        lim = self._iterm_limit
        pid = [0.0, 0.0, 0.0]
        for i in range(3):
            e = self._setpoint[i] - gyro[i]
            it = min(lim, max(-lim, self._iterm[i] + self._ki[i] * e * dt)) if integrate else 0.0
            self._iterm[i] = it
            d = (gyro[i] - prev[i]) / dt if prev is not None else 0.0
            s = self._sum_limit[i]
            pid[i] = min(s, max(-s, self._kp[i] * e + it - self._kd[i] * d))
        if not self.airmode_active:
            scale = min(1.0, throttle / 0.5)
            pid = [v * scale for v in pid]
        idle = self._idle
        demand = mix_motors(throttle, pid, self._mix, self.airmode_active)
        return [idle + (1.0 - idle) * v for v in demand]

    def yaw_torque(self, thrusts: Sequence[float]) -> float:
        """Rotor drag torque about body z (N m) for per-motor thrusts (N)."""
        k = self._yaw_k
        return k[0] * thrusts[0] + k[1] * thrusts[1] + k[2] * thrusts[2] + k[3] * thrusts[3]
