"""Betaflight throttle channel <-> mixer throttle (``src/main/fc/rc.c``, 2025.12 / 4.6).

Forward, as the firmware computes it in integer arithmetic::

    tmp = (clamp(us, min_check, 2000) - min_check) * 1000 // (2000 - min_check)
    rcCommand = lookup(tmp)          # 12-point table, linearly interpolated
    mixer throttle = (rcCommand - 1000) / 1000        in [0, 1]

The table samples two quadratic Bezier segments through (0, 0),
(thr_mid, thr_hover) and (1, 1), whose control points move with thr_expo; at
the defaults (thr_mid 50, thr_hover 50, thr_expo 0) it is the identity to
within the table's 1 µs rounding. Betaflight 4.5 used a different mid/expo
table that is also the identity at its defaults; this module follows the
firmware the SITL builds (4.6).

Betaflight reads the throttle as low (``calculateThrottleStatus``, the arming check) while
the channel is below ``min_check``. The inverse picks the whole-µs channel value from
:attr:`ThrottleCurve.low_us` to 2000 whose throttle is nearest the request (the lowest such
value on ties, so zero throttle is sent throttle-low, where Betaflight allows arming).

``min_check``: Betaflight's CLI takes 750..2250; the curve flies 886..1999. At 885 or
below no valid channel value (885..2115) is below it, so the FC never sees throttle low and
never arms; at 2000 and above the throttle stays 0 whatever the channel (at exactly 2000
the firmware divides by zero). The config refuses both ends with that reason.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from swooper_rt.betaflight.channels import (
    PWM_RANGE_MAX_US,
    PWM_RANGE_MIN_US,
    PWM_RANGE_US,
    RC_VALID_MIN_US,
)
from swooper_rt.config import RateProfileConfig

THROTTLE_LOOKUP_LENGTH: Final = 12
MIN_CHECK_FLYABLE_US: Final = (RC_VALID_MIN_US + 1, PWM_RANGE_MAX_US - 1)
"""``min_check`` values the FC can arm and fly with (module doc)."""


def quadratic_bezier_y(
    x: float, p0x: float, p1x: float, p2x: float, p0y: float, p1y: float, p2y: float
) -> float:
    """y of the quadratic Bezier at abscissa ``x`` (Betaflight's ``quadraticBezier``)."""
    a = p0x - 2.0 * p1x + p2x
    b = 2.0 * p1x - 2.0 * p0x
    c = p0x - x
    t = 0.0
    if abs(a) < 1e-6:
        if abs(b) > 1e-6:
            t = -c / b
    else:
        disc = b * b - 4.0 * a * c
        if disc >= 0.0:
            sq = math.sqrt(disc)
            t1 = (-b + sq) / (2.0 * a)
            t2 = (-b - sq) / (2.0 * a)
            t = t1 if 0.0 <= t1 <= 1.0 else t2
    t = min(max(t, 0.0), 1.0)
    return (1.0 - t) ** 2 * p0y + 2.0 * (1.0 - t) * t * p1y + t * t * p2y


def throttle_lookup_table(thr_mid: int, thr_expo: int, thr_hover: int) -> tuple[int, ...]:
    """Betaflight's ``lookupThrottleRC`` (µs, 1000..2000) for the profile's curve bytes."""
    mid, expo, hover = thr_mid / 100.0, thr_expo / 100.0, thr_hover / 100.0
    cp1x, cp1y = mid * 0.5, hover * 0.5 * (1.0 + expo)
    cp2x, cp2y = (1.0 + mid) * 0.5, 1.0 + (hover - 1.0) * 0.5 * (1.0 + expo)
    table = []
    for i in range(THROTTLE_LOOKUP_LENGTH):
        x = i / (THROTTLE_LOOKUP_LENGTH - 1)
        if x <= mid:
            y = quadratic_bezier_y(x, 0.0, cp1x, mid, 0.0, cp1y, hover)
        else:
            y = quadratic_bezier_y(x, mid, cp2x, 1.0, hover, cp2y, 1.0)
        table.append(round(PWM_RANGE_MIN_US + y * PWM_RANGE_US))
    return tuple(table)


def _c_div(a: int, b: int) -> int:
    """C integer division (truncates toward zero)."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


@dataclass(frozen=True)
class ThrottleCurve:
    """The throttle path of one rate profile: channel µs <-> mixer throttle in [0, 1]."""

    thr_mid: int = 50
    thr_expo: int = 0
    thr_hover: int = 50
    min_check_us: int = 1050
    lookup: tuple[int, ...] = field(init=False, repr=False)
    _table: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not MIN_CHECK_FLYABLE_US[0] <= self.min_check_us <= MIN_CHECK_FLYABLE_US[1]:
            lo, hi = MIN_CHECK_FLYABLE_US
            raise ValueError(f"min_check_us must be in [{lo}, {hi}], got {self.min_check_us}")
        lookup = throttle_lookup_table(self.thr_mid, self.thr_expo, self.thr_hover)
        object.__setattr__(self, "lookup", lookup)
        us = range(self.low_us, PWM_RANGE_MAX_US + 1)
        table = np.array([self.throttle_from_us(u) for u in us])
        object.__setattr__(self, "_table", np.maximum.accumulate(table).tolist())

    @property
    def low_us(self) -> int:
        """The throttle-low channel value: 1000 µs, or 885 (the lowest valid value) when
        ``min_check`` is 1000 or below."""
        return PWM_RANGE_MIN_US if self.min_check_us > PWM_RANGE_MIN_US else RC_VALID_MIN_US

    @classmethod
    def from_profile(cls, profile: RateProfileConfig) -> ThrottleCurve:
        return cls(profile.thr_mid, profile.thr_expo, profile.thr_hover, profile.min_check_us)

    def rc_command_us(self, us: float) -> int:
        """Betaflight's ``rcCommand[THROTTLE]`` (µs, 1000..2000) for a throttle channel value."""
        raw = min(max(int(us), self.min_check_us), PWM_RANGE_MAX_US)
        tmp = (raw - self.min_check_us) * PWM_RANGE_MIN_US // (PWM_RANGE_MAX_US - self.min_check_us)
        steps = THROTTLE_LOOKUP_LENGTH - 1
        idx, rem = divmod(tmp * steps, PWM_RANGE_US)
        if idx >= steps:
            return self.lookup[steps]
        lo, hi = self.lookup[idx], self.lookup[idx + 1]
        return _c_div((hi - lo) * rem, PWM_RANGE_US) + lo

    def throttle_from_us(self, us: float) -> float:
        """Mixer throttle in [0, 1] for a throttle channel value (µs)."""
        return (self.rc_command_us(us) - PWM_RANGE_MIN_US) / PWM_RANGE_US

    def us_from_throttle(self, throttle: float) -> tuple[int, bool]:
        """Channel value (µs, :attr:`low_us`..2000) nearest to ``throttle``, and whether it was
        clamped.

        ``throttle`` outside [0, 1] is clamped (flag True); non-finite raises.
        """
        if not math.isfinite(throttle):
            raise ValueError(f"throttle must be finite, got {throttle}")
        clamped = not 0.0 <= throttle <= 1.0
        u = min(max(throttle, 0.0), 1.0)
        table = self._table
        i = bisect_left(table, u)
        if i >= len(table):
            i = len(table) - 1
        elif i > 0 and u - table[i - 1] <= table[i] - u:
            i -= 1
        i = bisect_left(table, table[i])
        return self.low_us + i, clamped
