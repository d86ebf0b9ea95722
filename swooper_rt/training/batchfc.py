"""The twin's simulated Betaflight, vectorised over N drones (training only).

Same chain and equations as :class:`swooper_rt.hil.simfc.SimFc` (which stays
the reference; ``tests/test_training_fc.py`` steps both side by side):

- command side: mixer throttle and FLU body rates -> whole-µs RC channels the
  way :class:`~swooper_rt.betaflight.rc.RcEncoder` computes them (same rate-curve
  inverse, same throttle curve, µs quantisation kept);
- FC side: µs -> mixer throttle and rate setpoints by tables built from the
  runtime's own :class:`~swooper_rt.betaflight.rc.RcDecoder` at every whole µs
  (exact, not an approximation);
- rate PID (P, I with limit, D on the gyro, sum limit), QUADX mixer with
  airmode and the spread scaling, motor idle, first-order motor lag, thrust
  per motor (N) and rotor drag torque.

Arrays are (N, ...) float64; the drones are always armed (training episodes
start in flight).
"""

from __future__ import annotations

import math

import numpy as np

from swooper_rt.betaflight.channels import (
    PWM_RANGE_MAX_US,
    PWM_RANGE_MIN_US,
    RC_HALF_RANGE_US,
    RC_MID_US,
    RC_VALID_MAX_US,
    RC_VALID_MIN_US,
)
from swooper_rt.betaflight.rates import axis_rates_from_profile
from swooper_rt.betaflight.rc import BF_SETPOINT_SIGN_FROM_FLU, RcDecoder, channel_indices
from swooper_rt.betaflight.throttle import ThrottleCurve
from swooper_rt.config import FcDriverConfig, RateProfileConfig
from swooper_rt.hil.airframe import MOTOR_POS_SIGNS, MOTOR_SPIN_YAW, Airframe
from swooper_rt.hil.simfc import mixer_matrix

_STICK_SAMPLES = 20001


class RcTables:
    """Vectorised RC encode (command side) and decode (FC side) of one rate profile."""

    def __init__(self, profile: RateProfileConfig, fc: FcDriverConfig) -> None:
        self.us = np.arange(RC_VALID_MIN_US, RC_VALID_MAX_US + 1)
        decoder = RcDecoder(profile, fc)
        roll, pitch, yaw, thr = channel_indices(fc.channel_map)
        thr_tab = np.empty(len(self.us))
        rate_tab = np.empty((len(self.us), 3))
        for i, u in enumerate(self.us):
            frame = [PWM_RANGE_MIN_US] * fc.n_channels
            frame[roll] = frame[pitch] = frame[yaw] = frame[thr] = int(u)
            frame[fc.arm_channel] = fc.arm_us
            throttle, rates, _ = decoder.decode(frame)
            thr_tab[i] = throttle
            rate_tab[i] = rates
        self.throttle_of_us = thr_tab
        """Mixer throttle for each whole µs of :attr:`us`."""
        self.rate_of_us = rate_tab
        """FLU body-rate setpoint (rad/s) per axis for each whole µs of :attr:`us`."""
        curve = ThrottleCurve.from_profile(profile)
        self._thr_low_us = curve.low_us
        span = np.arange(curve.low_us, PWM_RANGE_MAX_US + 1)
        self._thr_table = np.maximum.accumulate([curve.throttle_from_us(u) for u in span])
        axes = axis_rates_from_profile(profile)
        xs = np.linspace(0.0, 1.0, _STICK_SAMPLES)
        self._stick_x = xs
        self._stick_w = [np.array([a.rate_dps(x) for x in xs]) for a in axes]
        self._max_dps = np.array([a.max_rate_dps for a in axes])
        self._stick_sign = np.array([1.0, 1.0, -1.0 if profile.yaw_reversed else 1.0])
        self._deadband = np.array(
            [profile.deadband_us, profile.deadband_us, profile.yaw_deadband_us], dtype=float
        )

    def throttle_us(self, throttle: np.ndarray) -> np.ndarray:
        """Throttle channel (whole µs) nearest each mixer throttle, like ``us_from_throttle``."""
        table = self._thr_table
        u = np.clip(throttle, 0.0, 1.0)
        i = np.searchsorted(table, u, side="left")
        i = np.minimum(i, len(table) - 1)
        prev = np.maximum(i - 1, 0)
        back = (i > 0) & (u - table[prev] <= table[i] - u)
        i = np.where(back, prev, i)
        i = np.searchsorted(table, table[i], side="left")
        return self._thr_low_us + i

    def rate_us(self, rates_flu: np.ndarray) -> np.ndarray:
        """Roll, pitch, yaw stick channels (whole µs, (N, 3)) for FLU body rates (rad/s): the
        µs whose Betaflight rate is nearest the command, like ``us_for_rate`` (the rounded
        stick's µs or its other neighbour, kept on a tie)."""
        w = np.degrees(rates_flu) * np.asarray(BF_SETPOINT_SIGN_FROM_FLU)
        out = np.empty(w.shape, dtype=np.int64)
        rate_of_us = np.degrees(self.rate_of_us) * np.asarray(BF_SETPOINT_SIGN_FROM_FLU)
        for axis in range(3):
            mag = np.minimum(np.abs(w[:, axis]), self._max_dps[axis])
            x = np.interp(mag, self._stick_w[axis], self._stick_x)
            x = np.sign(w[:, axis]) * x * self._stick_sign[axis]
            db = self._deadband[axis]
            offset = x * (RC_HALF_RANGE_US - db)
            offset = offset + np.sign(offset) * db
            exact = RC_MID_US + offset
            rounded = np.floor(exact + 0.5).astype(np.int64)
            other = np.where(exact > rounded, rounded + 1, rounded - 1)
            other = np.clip(other, PWM_RANGE_MIN_US, PWM_RANGE_MAX_US)
            target = np.sign(w[:, axis]) * mag
            table = rate_of_us[:, axis]
            miss_r = np.abs(table[rounded - RC_VALID_MIN_US] - target)
            miss_o = np.abs(table[other - RC_VALID_MIN_US] - target)
            out[:, axis] = np.where(miss_o < miss_r, other, rounded)
        return out

    def decode(self, thr_us: np.ndarray, rate_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mixer throttle (N,), FLU rate setpoints (N, 3) rad/s) the FC makes of the channels."""
        ti = np.clip(thr_us, RC_VALID_MIN_US, RC_VALID_MAX_US) - RC_VALID_MIN_US
        ri = np.clip(rate_us, RC_VALID_MIN_US, RC_VALID_MAX_US) - RC_VALID_MIN_US
        rates = np.stack([self.rate_of_us[ri[:, a], a] for a in range(3)], axis=1)
        return self.throttle_of_us[ti], rates


class BatchFc:
    """Rate PID, mixer and motors of N simulated Betaflight FCs (see module doc)."""

    def __init__(self, airframe: Airframe, n: int) -> None:
        self.airframe = airframe
        self.n = n
        pid = airframe.pid
        self.kp = np.asarray(pid.kp)
        self.ki = np.asarray(pid.ki)
        self.kd = np.asarray(pid.kd)
        self.sum_limit = np.asarray(pid.pid_sum_limit)
        self.iterm_limit = pid.iterm_limit
        self.mix = np.asarray(mixer_matrix())  # (4, 3)
        self.idle = airframe.motor_idle
        self.q = airframe.thrust_curve_quadratic
        off = airframe.motor_offset_m
        signs = np.asarray(MOTOR_POS_SIGNS, dtype=float)
        self.motor_xy = signs * off  # (4, 2) body FLU
        self.yaw_k = airframe.torque_per_thrust_m * np.asarray(MOTOR_SPIN_YAW)
        self.tmax = airframe.max_thrust_per_motor_n
        self.thrust_gain = np.ones(n)
        self.iterm = np.zeros((n, 3))
        self.motor = np.zeros((n, 4))
        self.prev_gyro = np.zeros((n, 3))
        self.has_prev = np.zeros(n, dtype=bool)
        self.airmode_active = np.zeros(n, dtype=bool)
        self.throttle = np.zeros(n)
        self.setpoint = np.zeros((n, 3))

    def reset(self, idx: np.ndarray, throttle: np.ndarray, thrust_gain: np.ndarray) -> None:
        """Drones ``idx`` in steady flight at mixer ``throttle`` (motors settled, airmode on)."""
        u = self.idle + (1.0 - self.idle) * np.clip(throttle, 0.0, 1.0)
        self.motor[idx] = u[:, None]
        self.iterm[idx] = 0.0
        self.has_prev[idx] = False
        self.airmode_active[idx] = self.airframe.pid.airmode
        self.throttle[idx] = throttle
        self.setpoint[idx] = 0.0
        self.thrust_gain[idx] = thrust_gain

    def set_rc(self, idx: np.ndarray, throttle: np.ndarray, setpoint: np.ndarray) -> None:
        """A decoded RC frame takes effect for drones ``idx``."""
        self.throttle[idx] = throttle
        self.setpoint[idx] = setpoint

    def step(self, dt: float, gyro: np.ndarray) -> np.ndarray:
        """Advance all FCs by ``dt`` with body rates ``gyro`` (N, 3) rad/s; thrusts (N, 4) N."""
        cfg = self.airframe.pid
        thr = self.throttle
        if cfg.airmode:
            self.airmode_active |= thr >= cfg.airmode_latch_throttle
        integrate = (self.airmode_active | (thr > 0.0))[:, None]
        e = self.setpoint - gyro
        lim = self.iterm_limit
        self.iterm = np.where(integrate, np.clip(self.iterm + self.ki * e * dt, -lim, lim), 0.0)
        d = np.where(self.has_prev[:, None], (gyro - self.prev_gyro) / dt, 0.0)
        self.prev_gyro = gyro.copy()
        self.has_prev[:] = True
        pid = np.clip(self.kp * e + self.iterm - self.kd * d, -self.sum_limit, self.sum_limit)
        scale = np.where(self.airmode_active, 1.0, np.minimum(1.0, thr / 0.5))
        pid = pid * scale[:, None]
        demand = mix_motors_batch(thr, pid, self.mix, self.airmode_active)
        cmd = self.idle + (1.0 - self.idle) * demand
        alpha = 1.0 - math.exp(-dt / self.airframe.motor_time_constant_s)
        self.motor = self.motor + alpha * (cmd - self.motor)
        u = self.motor
        k = (self.tmax * self.thrust_gain)[:, None]
        return k * ((1.0 - self.q) * u + self.q * u * u)

    def body_torque(self, thrusts: np.ndarray) -> np.ndarray:
        """Torque on the body (N, 3) N m, FLU, from per-motor thrusts (N, 4) N."""
        tx = thrusts @ self.motor_xy[:, 1]
        ty = -(thrusts @ self.motor_xy[:, 0])
        tz = thrusts @ self.yaw_k
        return np.stack([tx, ty, tz], axis=1)


def mix_motors_batch(
    throttle: np.ndarray, pid: np.ndarray, mix: np.ndarray, airmode_active: np.ndarray
) -> np.ndarray:
    """:func:`swooper_rt.hil.simfc.mix_motors` for N drones: demands (N, 4) in [0, 1]."""
    m = pid @ mix.T
    lo, hi = m.min(axis=1), m.max(axis=1)
    spread = hi - lo
    shrink = np.where(spread > 1.0, spread, 1.0)
    m = m / shrink[:, None]
    lo, hi = lo / shrink, hi / shrink
    shifted = np.minimum(np.maximum(throttle, -lo), 1.0 - hi)
    thr = np.where(airmode_active | (throttle > 0.5), shifted, throttle)
    return np.clip(m + thr[:, None], 0.0, 1.0)
