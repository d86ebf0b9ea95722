"""Collective throttle + body rates <-> Betaflight RC channels (the command-side edge).

This is the one module that knows Betaflight's command axes, signs and units.
Inside swooper-rt body rates are rad/s in body FLU (x forward, y left, z up).
Betaflight's rate setpoints are deg/s on its own axes (roll, pitch, yaw), which
the PID loop compares with its gyro (``errorRate = setpoint - gyroRate``).

How the signs were derived (Betaflight 2025.12 / 4.6 sources):

- ``flight/mixer_init.c`` quad X: a positive roll PID output raises the left
  motors (roll right), a positive pitch output raises the rear motors (nose
  down). So Betaflight roll+ = rotation about +x forward (FLU x+) and pitch+ =
  nose down = rotation about +y left (FLU y+).
- ``platform/SIMULATOR/sitl.c`` feeds the gyro as ``(x, -y, -z)`` of the FRD
  state packet, i.e. the firmware's gyro axes are FLU; FACTS 6 measured the
  same (+1, +1, +1 rad/s FRD -> +939, -939, -939 LSB). Yaw+ is therefore nose
  left (FLU z+), and ``mixer.c`` negates the yaw PID sum for the default
  (not reversed) yaw motor direction accordingly.
- ``fc/rc.c`` ``updateRcCommands``: ``rc = us - 1500`` for all three sticks,
  and yaw is multiplied by ``-1`` unless ``yaw_control_reversed`` is set
  (its default is off; ``RateProfileConfig.yaw_reversed = True`` models that
  default). Stick right (µs > 1500) therefore commands nose right = FLU z-.

Resulting stick sense (defaults), which is the ordinary mode-2 feel:

    ===========  ==================  ===============================
    channel      µs > 1500 means     FLU body rate
    ===========  ==================  ===============================
    roll (A)     roll right          omega_x > 0
    pitch (E)    stick forward       omega_y > 0  (nose down)
    yaw (R)      stick right         omega_z < 0  (nose right)
    ===========  ==================  ===============================

:data:`BF_SETPOINT_SIGN_FROM_FLU` is the single place that holds the axis signs
(Betaflight setpoint = sign * FLU rate); the yaw stick reversal comes from the
profile. Verify against SITL there, nowhere else.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Final

import numpy as np

from swooper_rt.betaflight.channels import (
    PWM_RANGE_MIN_US,
    RC_MID_US,
    RC_VALID_MAX_US,
    RC_VALID_MIN_US,
)
from swooper_rt.betaflight.rates import (
    AxisRates,
    axis_rates_from_profile,
    stick_from_us,
    us_for_rate,
)
from swooper_rt.betaflight.throttle import ThrottleCurve
from swooper_rt.config import FcDriverConfig, RateProfileConfig
from swooper_rt.vecmath import as_floats

BF_SETPOINT_SIGN_FROM_FLU: Final[tuple[float, float, float]] = (1.0, 1.0, 1.0)
"""Betaflight (roll, pitch, yaw) rate setpoint = sign * FLU body rate (x, y, z). See module doc."""

AUX_DEFAULT_US: Final = PWM_RANGE_MIN_US
"""Value of AUX channels nobody sets (switch low)."""

ROLL, PITCH, YAW, THROTTLE = 0, 1, 2, 3
"""Betaflight's internal channel order (``rcData``): R, P, Y, T."""
_LETTER_TO_AXIS: Final = {"A": ROLL, "E": PITCH, "R": YAW, "T": THROTTLE}
_AXIS_NAMES: Final = ("roll", "pitch", "yaw")


def channel_indices(channel_map: str) -> tuple[int, int, int, int]:
    """Receiver channel index of (roll, pitch, yaw, throttle) for a Betaflight ``map`` string.

    Like the firmware's ``parseRcChannels``: the position of each letter in
    the string is the channel that carries that axis ("AETR": roll 0, pitch 1,
    throttle 2, yaw 3). Trailing AUX digits ("AETR1234") are accepted.
    """
    letters = channel_map.strip().upper()
    head, tail = letters[:4], letters[4:]
    if sorted(head) != sorted("AETR") or (tail and tail != "12345678"[: len(tail)]):
        raise ValueError(
            f"channel map must be a permutation of AETR (+1234...), got {channel_map!r}"
        )
    index = [0, 0, 0, 0]
    for position, letter in enumerate(head):
        index[_LETTER_TO_AXIS[letter]] = position
    return index[ROLL], index[PITCH], index[YAW], index[THROTTLE]


class _RcMapping:
    """Profile and channel layout shared by the encoder and the decoder."""

    def __init__(self, profile: RateProfileConfig, fc: FcDriverConfig) -> None:
        self.axes: tuple[AxisRates, AxisRates, AxisRates] = axis_rates_from_profile(profile)
        self.throttle_curve = ThrottleCurve.from_profile(profile)
        self.deadbands = (profile.deadband_us, profile.deadband_us, profile.yaw_deadband_us)
        self.yaw_stick_sign = -1.0 if profile.yaw_reversed else 1.0
        roll, pitch, yaw, thr = channel_indices(fc.channel_map)
        self.rate_channels = (roll, pitch, yaw)
        self.throttle_channel = thr
        self.n_channels = fc.n_channels
        if not 4 <= fc.arm_channel < fc.n_channels:
            raise ValueError(
                f"arm_channel {fc.arm_channel} must be an AUX channel below n_channels"
                f" {fc.n_channels}"
            )
        self.arm_channel = fc.arm_channel
        self.arm_us = fc.arm_us
        self.disarm_us = fc.disarm_us

    def stick_sign(self, axis: int) -> float:
        """Sign from Betaflight's command (after reversal) to the stick on ``axis``."""
        return self.yaw_stick_sign if axis == YAW else 1.0


class RcEncoder:
    """Throttle (0..1) + body rates (rad/s, FLU) + arm state -> channel values (µs).

    ``stats`` counts encoded frames, rate commands clamped to a curve's maximum
    (per axis), throttle requests outside [0, 1] and rejected commands (non-finite, or AUX
    values outside Betaflight's valid 885..2115 µs). Every frame it returns is valid.
    """

    def __init__(self, profile: RateProfileConfig, fc: FcDriverConfig) -> None:
        self._map = _RcMapping(profile, fc)
        self.stats: dict[str, int] = {
            "frames": 0,
            "rate_clamped_roll": 0,
            "rate_clamped_pitch": 0,
            "rate_clamped_yaw": 0,
            "throttle_clamped": 0,
            "rejected": 0,
        }

    @property
    def axes(self) -> tuple[AxisRates, AxisRates, AxisRates]:
        return self._map.axes

    @property
    def throttle_curve(self) -> ThrottleCurve:
        return self._map.throttle_curve

    def max_rates_flu(self) -> np.ndarray:
        """Largest commandable body rate magnitude per FLU axis (rad/s)."""
        return np.radians([a.max_rate_dps for a in self._map.axes])

    def encode(
        self,
        throttle: float,
        rates_flu: Sequence[float] | np.ndarray,
        armed: bool,
        aux_us: Mapping[int, int] | None = None,
    ) -> list[int]:
        """``fc.n_channels`` channel values (µs) in the FC's channel order.

        ``throttle`` is the mixer throttle in [0, 1], ``rates_flu`` the body
        rates (rad/s, FLU); each stick gets the whole µs whose Betaflight rate is nearest
        the command (:func:`~swooper_rt.betaflight.rates.us_for_rate`). Disarmed frames carry
        centred sticks and throttle low (below min_check, as arming requires:
        :attr:`ThrottleCurve.low_us`). ``aux_us`` sets other AUX channels by index.
        Non-finite commands and AUX values outside 885..2115 µs raise ValueError (counted).
        """
        m = self._map
        rates = as_floats(rates_flu, 3)
        if rates is None or not math.isfinite(throttle + rates[0] + rates[1] + rates[2]):
            self.stats["rejected"] += 1
            raise ValueError(f"bad command: throttle={throttle!r}, rates_flu={rates_flu!r}")
        channels = [AUX_DEFAULT_US] * m.n_channels
        if aux_us:
            for index, value in aux_us.items():
                if not 4 <= index < m.n_channels or index == m.arm_channel:
                    self.stats["rejected"] += 1
                    raise ValueError(f"aux channel index {index} is not a free AUX channel")
                if not RC_VALID_MIN_US <= value <= RC_VALID_MAX_US:
                    self.stats["rejected"] += 1
                    raise ValueError(f"aux channel {index}: {value} µs is outside 885..2115")
                channels[index] = int(value)
        channels[m.arm_channel] = m.arm_us if armed else m.disarm_us
        if armed:
            thr_us, thr_clamped = m.throttle_curve.us_from_throttle(throttle)
            if thr_clamped:
                self.stats["throttle_clamped"] += 1
            sticks = self._sticks_us(rates)
        else:
            thr_us, sticks = m.throttle_curve.low_us, [RC_MID_US] * 3
        channels[m.throttle_channel] = thr_us
        rate_channels = m.rate_channels
        channels[rate_channels[0]] = sticks[0]
        channels[rate_channels[1]] = sticks[1]
        channels[rate_channels[2]] = sticks[2]
        self.stats["frames"] += 1
        return channels

    def _sticks_us(self, rates_flu: tuple[float, ...]) -> list[int]:
        m = self._map
        sticks = []
        for axis in range(3):
            setpoint_dps = BF_SETPOINT_SIGN_FROM_FLU[axis] * math.degrees(rates_flu[axis])
            us, clamped = us_for_rate(
                m.axes[axis], setpoint_dps, m.deadbands[axis], m.stick_sign(axis)
            )
            if clamped:
                self.stats[f"rate_clamped_{_AXIS_NAMES[axis]}"] += 1
            sticks.append(us)
        return sticks


class RcDecoder:
    """Channel values (µs) -> (mixer throttle, body rates rad/s FLU, armed), as Betaflight computes.

    Rates are the setpoints ``processRcCommand`` produces (before RC smoothing
    and feedforward), throttle is the mixer throttle ``(rcCommand - 1000)/1000``.
    Armed means the arm channel is nearer ``arm_us`` than ``disarm_us`` (the
    link configures the FC's ARM mode range around ``arm_us``). Channels outside
    885..2115 are clamped the way ``updateRcCommands`` does and counted in
    ``stats["out_of_range"]``; use :func:`frame_valid` to mimic the FC's frame check.
    """

    def __init__(self, profile: RateProfileConfig, fc: FcDriverConfig) -> None:
        self._map = _RcMapping(profile, fc)
        self.stats: dict[str, int] = {"frames": 0, "out_of_range": 0, "rejected": 0}

    def setpoints_dps(self, channels_us: Sequence[float]) -> tuple[float, float, float]:
        """Betaflight's (roll, pitch, yaw) rate setpoints (deg/s, its own axes)."""
        m = self._map
        out = []
        for axis in range(3):
            x = stick_from_us(channels_us[m.rate_channels[axis]], m.deadbands[axis])
            out.append(m.axes[axis].rate_dps(m.stick_sign(axis) * x))
        return out[0], out[1], out[2]

    def decode(self, channels_us: Sequence[float]) -> tuple[float, np.ndarray, bool]:
        """(mixer throttle in [0, 1], body rates rad/s FLU, armed) for one RC frame."""
        m = self._map
        values = [float(c) for c in channels_us]
        if len(values) < m.n_channels or not all(math.isfinite(v) for v in values):
            self.stats["rejected"] += 1
            raise ValueError(
                f"expected {m.n_channels} finite channel values, got {list(channels_us)!r}"
            )
        self.stats["out_of_range"] += sum(
            not RC_VALID_MIN_US <= v <= RC_VALID_MAX_US for v in values
        )
        throttle = m.throttle_curve.throttle_from_us(values[m.throttle_channel])
        setpoints = self.setpoints_dps(values)
        rates = np.radians([BF_SETPOINT_SIGN_FROM_FLU[i] * setpoints[i] for i in range(3)])
        arm = values[m.arm_channel]
        armed = abs(arm - m.arm_us) < abs(arm - m.disarm_us)
        self.stats["frames"] += 1
        return throttle, rates, armed
