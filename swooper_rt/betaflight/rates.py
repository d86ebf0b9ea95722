"""Betaflight rate curves (``src/main/fc/rc.c``), forward and inverse, and stick scaling.

Betaflight turns a stick deflection ``x`` in [-1, 1] into a rate setpoint in
deg/s with one of five curves (ACTUAL, BETAFLIGHT, QUICK, KISS, RACEFLIGHT),
then clamps it to ``+-rate_limit``. Every curve is odd and strictly increasing
in ``x`` (for a non-zero rate), so the inverse is unique: closed form when the
expo is 0, bisection otherwise. The inverse clamps commands beyond the curve's
maximum and says so.

Stick scaling (``updateRcCommands`` / ``processRcCommand``)::

    rc = clamp(us - 1500, -500, 500);  rc = deadband(rc, db);  x = rc / (500 - db)

Units: microseconds on the channel, deg/s for setpoints. Which Betaflight axis
and sign a body rate maps to is not decided here but in :mod:`swooper_rt.betaflight.rc`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Final, Literal

from swooper_rt.betaflight.channels import (
    PWM_RANGE_MAX_US,
    PWM_RANGE_MIN_US,
    RC_HALF_RANGE_US,
    RC_MID_US,
)
from swooper_rt.vecmath import clamp

if TYPE_CHECKING:
    from swooper_rt.config import RateProfileConfig

RatesType = Literal["BETAFLIGHT", "RACEFLIGHT", "KISS", "ACTUAL", "QUICK"]

SETPOINT_RATE_LIMIT_DPS: Final = 1998.0
"""Hard setpoint limit inside the KISS and QUICK curves (``SETPOINT_RATE_LIMIT_MAX``)."""
RC_RATE_INCREMENTAL: Final = 14.54
SUPER_FACTOR_MIN: Final = 0.01
"""Lower clamp of the ``1 - a*S`` denominator in the BETAFLIGHT, KISS and QUICK curves."""
_BISECTION_STEPS: Final = 45


# --------------------------------------------------------------------------- curves


def actual_rate_dps(x: float, rc_rate: float, expo: float, super_rate: float) -> float:
    """ACTUAL rates: centre sensitivity ``10*rc_rate`` deg/s, maximum ``10*super_rate`` deg/s."""
    a = abs(x)
    e = expo / 100.0
    centre = 10.0 * rc_rate
    stick_movement = max(0.0, 10.0 * super_rate - centre)
    return x * centre + stick_movement * a * (x**5 * e + x * (1.0 - e))


def betaflight_rate_dps(x: float, rc_rate: float, expo: float, super_rate: float) -> float:
    """BETAFLIGHT rates: RC rate (with the incremental boost above 2.0), expo, super rate."""
    a = abs(x)
    if expo:
        e = expo / 100.0
        x = x * a**3 * e + x * (1.0 - e)
    r = rc_rate / 100.0
    if r > 2.0:
        r += RC_RATE_INCREMENTAL * (r - 2.0)
    w = 200.0 * r * x
    if super_rate:
        w /= clamp(1.0 - a * super_rate / 100.0, SUPER_FACTOR_MIN, 1.0)
    return w


def raceflight_rate_dps(x: float, rc_rate: float, expo: float, super_rate: float) -> float:
    """RACEFLIGHT rates: ``10*rc_rate`` deg/s at full stick before the acro+ factor."""
    a = abs(x)
    x = (1.0 + 0.01 * expo * (x * x - 1.0)) * x
    return 10.0 * rc_rate * x * (1.0 + a * super_rate * 0.01)


def kiss_rate_dps(x: float, rc_rate: float, expo: float, super_rate: float) -> float:
    """KISS rates: RC rate, RC curve (expo) and rate, clamped to +-1998 deg/s."""
    a = abs(x)
    curve = expo / 100.0
    use_rates = 1.0 / clamp(1.0 - a * super_rate / 100.0, SUPER_FACTOR_MIN, 1.0)
    command = (x**3 * curve + x * (1.0 - curve)) * (rc_rate / 1000.0)
    w = 2000.0 * use_rates * command
    return clamp(w, -SETPOINT_RATE_LIMIT_DPS, SETPOINT_RATE_LIMIT_DPS)


def quick_rate_dps(
    x: float, rc_rate: float, expo: float, super_rate: float, rc_expo: bool = False
) -> float:
    """QUICK rates: centre ``2*rc_rate`` deg/s, maximum ``10*super_rate`` deg/s.

    ``rc_expo`` is Betaflight's ``quickrates_rc_expo`` (expo applied to the
    stick instead of the super factor). With ``rc_rate`` 0 the firmware divides by zero
    (its super factor is NaN) and its clamp turns that into -1998 deg/s at every stick,
    centre included (measured on 4.6 SITL, tests/test_sitl_rates.py); the config refuses
    such a profile (:func:`profile_problems`).
    """
    centre = 2.0 * rc_rate
    if centre <= 0.0:
        return -SETPOINT_RATE_LIMIT_DPS
    a = abs(x)
    max_dps = max(super_rate * 10.0, centre)
    e = expo / 100.0
    k = (max_dps / centre - 1.0) / (max_dps / centre)
    if rc_expo:
        curve = x**3 * e + x * (1.0 - e)
        w = curve * centre / clamp(1.0 - a * k, SUPER_FACTOR_MIN, 1.0)
    else:
        curve = a**3 * e + a * (1.0 - e)
        w = x * centre / clamp(1.0 - curve * k, SUPER_FACTOR_MIN, 1.0)
    return clamp(w, -SETPOINT_RATE_LIMIT_DPS, SETPOINT_RATE_LIMIT_DPS)


# --------------------------------------------------------------------------- closed-form inverses


def _invert_super(w: float, k_lin: float, s: float) -> float:
    """Stick ``a >= 0`` with ``k_lin*a / clamp(1 - a*s, 0.01, 1) = w`` (w >= 0, k_lin > 0)."""
    if s <= 0.0:
        return w / k_lin
    a = w / (k_lin + w * s)
    if 1.0 - a * s >= SUPER_FACTOR_MIN:
        return a
    return w * SUPER_FACTOR_MIN / k_lin


def _invert_quadratic(w: float, c: float, m: float) -> float:
    """Root ``a >= 0`` of ``c*a + m*a^2 = w`` (w >= 0, c >= 0, m >= 0, c + m > 0; ``c`` is 0
    for an ACTUAL profile with rc_rate 0, which Betaflight accepts)."""
    if w <= 0.0:
        return 0.0
    if m <= 0.0:
        return w / c
    return 2.0 * w / (c + math.sqrt(c * c + 4.0 * m * w))


# --------------------------------------------------------------------------- one axis


@dataclass(frozen=True)
class AxisRates:
    """One axis of a Betaflight rate profile (RC_TUNING bytes), forward and inverse.

    ``rc_rate``, ``expo`` and ``super_rate`` are the raw profile values
    (``rcRates``, ``rcExpo``, ``rates``); ``rate_limit`` is in deg/s.
    """

    rates_type: RatesType = "ACTUAL"
    rc_rate: float = 7
    expo: float = 0
    super_rate: float = 67
    rate_limit: float = SETPOINT_RATE_LIMIT_DPS
    quick_rc_expo: bool = False
    _w_max: float = field(default=0.0, init=False, repr=False, compare=False)
    _closed: tuple[bool, float, float] | None = field(
        default=None, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if self.rates_type not in _CURVES:
            raise ValueError(f"unknown rates_type {self.rates_type!r}")
        values = (self.rc_rate, self.expo, self.super_rate, self.rate_limit)
        if not all(math.isfinite(v) and v >= 0 for v in values):
            raise ValueError(f"rate profile values must be finite and >= 0, got {values}")
        if self.expo > 100:
            raise ValueError(f"expo must be in [0, 100], got {self.expo}")
        # the inverse runs every control tick: its constants are fixed per profile. A curve
        # that does not move with the stick (rc_rate 0 outside ACTUAL) commands nothing.
        flat = self.curve_dps(1.0) == self.curve_dps(0.0)
        w_max = 0.0 if flat else min(abs(self.curve_dps(1.0)), self.rate_limit)
        object.__setattr__(self, "_w_max", w_max)
        object.__setattr__(self, "_closed", self._closed_form_constants())

    def curve_dps(self, x: float) -> float:
        """The curve alone (no rate limit) at stick ``x`` in [-1, 1] (deg/s)."""
        if self.rates_type == "QUICK":
            return quick_rate_dps(
                x, self.rc_rate, self.expo, self.super_rate, rc_expo=self.quick_rc_expo
            )
        return _CURVES[self.rates_type](x, self.rc_rate, self.expo, self.super_rate)

    def rate_dps(self, x: float) -> float:
        """Betaflight's rate setpoint (deg/s) for stick ``x`` (clamped to [-1, 1])."""
        w = self.curve_dps(clamp(x, -1.0, 1.0))
        return clamp(w, -self.rate_limit, self.rate_limit)

    @property
    def max_rate_dps(self) -> float:
        """The largest setpoint magnitude this axis can command (deg/s)."""
        return self._w_max

    def stick(self, rate_dps: float) -> tuple[float, bool]:
        """Stick ``x`` in [-1, 1] whose setpoint is ``rate_dps``, and whether it was clamped.

        A command beyond :attr:`max_rate_dps` gets the smallest stick that
        reaches the maximum, and the flag ``True``. Non-finite input raises.
        """
        if not math.isfinite(rate_dps):
            raise ValueError(f"rate command must be finite, got {rate_dps}")
        w_max = self._w_max
        w = abs(rate_dps)
        clamped = w > w_max * (1.0 + 1e-12)
        if w_max <= 0.0:
            return 0.0, w > 0.0
        w = min(w, w_max)
        a = clamp(self._stick_abs(w), 0.0, 1.0)
        return math.copysign(a, rate_dps) if a else 0.0, clamped

    def _stick_abs(self, w: float) -> float:
        closed = self._closed_form_abs(w)
        if closed is not None:
            return closed
        lo, hi = 0.0, 1.0
        for _ in range(_BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            if self.rate_dps(mid) < w:
                lo = mid
            else:
                hi = mid
        return hi

    def _closed_form_abs(self, w: float) -> float | None:
        """Exact inverse for ``expo == 0`` (``w`` within the curve's range), else None."""
        closed = self._closed
        if closed is None:
            return None
        quadratic, a, b = closed
        return _invert_quadratic(w, a, b) if quadratic else _invert_super(w, a, b)

    def _closed_form_constants(self) -> tuple[bool, float, float] | None:
        """(quadratic?, and the two constants of :func:`_invert_quadratic` or
        :func:`_invert_super`) of the exact inverse for ``expo == 0``, else None."""
        if self.expo != 0:
            return None
        r, s = float(self.rc_rate), float(self.super_rate)
        if self.rates_type == "ACTUAL":
            c = 10.0 * r
            return True, c, max(0.0, 10.0 * s - c)
        if self.rates_type == "RACEFLIGHT":
            return True, 10.0 * r, 0.1 * r * s
        if self.rates_type == "BETAFLIGHT":
            rr = r / 100.0
            if rr > 2.0:
                rr += RC_RATE_INCREMENTAL * (rr - 2.0)
            return False, 200.0 * rr, s / 100.0
        if self.rates_type == "KISS":
            return False, 2.0 * r, s / 100.0
        centre = 2.0 * r
        max_dps = max(10.0 * s, centre)
        return False, centre, 1.0 - centre / max_dps if max_dps > 0.0 else 0.0


_CURVES: dict[str, Callable[[float, float, float, float], float]] = {
    "ACTUAL": actual_rate_dps,
    "BETAFLIGHT": betaflight_rate_dps,
    "QUICK": quick_rate_dps,
    "KISS": kiss_rate_dps,
    "RACEFLIGHT": raceflight_rate_dps,
}


RATES_SETTING_LIMITS: Final = {
    "BETAFLIGHT": (255, 100, 100),
    "RACEFLIGHT": (200, 255, 100),
    "KISS": (255, 99, 100),
    "ACTUAL": (200, 200, 100),
    "QUICK": (255, 200, 100),
}
"""Betaflight's ``ratesSettingLimits`` (``fc/controlrate_profile.c``): the largest rc_rate,
super rate and expo per rates type; ``validateAndFixRatesSettings`` clamps to 0..these."""
_AXES: Final = ("roll", "pitch", "yaw")


def profile_problems(profile: RateProfileConfig) -> list[tuple[str, str]]:
    """(config key, reason) for each value of a rate profile the FC would not fly as
    configured: beyond Betaflight's per-type limits (it clamps them at boot, so the FC's
    profile would differ from the config's), or a curve that does not move with the stick."""
    limits = RATES_SETTING_LIMITS[profile.rates_type]
    out: list[tuple[str, str]] = []
    for i in range(3):
        for key, value, limit in zip(
            ("rc_rate", "super_rate", "expo"),
            (profile.rc_rate[i], profile.super_rate[i], profile.expo[i]),
            limits,
            strict=True,
        ):
            if value > limit:
                out.append(
                    (
                        f"rates.{key}[{i}]",
                        f"{value:g} is above Betaflight's {profile.rates_type} limit {limit}",
                    )
                )
    for i, axis_rates in enumerate(axis_rates_from_profile(profile)):
        if axis_rates.max_rate_dps > 0.0:
            continue
        why = (
            "the firmware's QUICK curve divides by zero and commands -1998 deg/s at every stick"
            if profile.rates_type == "QUICK"
            else "the curve is 0 deg/s at every stick"
        )
        out.append((f"rates.rc_rate[{i}]", f"{_AXES[i]} cannot be flown: {why}"))
    return out


def axis_rates_from_profile(
    profile: RateProfileConfig,
) -> tuple[AxisRates, AxisRates, AxisRates]:
    """The roll, pitch and yaw curves of a rate profile (Betaflight axis order)."""
    return tuple(  # type: ignore[return-value]
        AxisRates(
            rates_type=profile.rates_type,
            rc_rate=profile.rc_rate[i],
            expo=profile.expo[i],
            super_rate=profile.super_rate[i],
            rate_limit=float(profile.rate_limit[i]),
            quick_rc_expo=profile.quick_rates_rc_expo,
        )
        for i in range(3)
    )


# --------------------------------------------------------------------------- stick scaling


def stick_from_us(us: float, deadband_us: float = 0.0) -> float:
    """Normalised stick in [-1, 1] Betaflight computes from a channel value (µs)."""
    rc = clamp(us - RC_MID_US, -RC_HALF_RANGE_US, RC_HALF_RANGE_US)
    if abs(rc) < deadband_us:
        return 0.0
    rc = rc - deadband_us if rc >= 0 else rc + deadband_us
    return rc / (RC_HALF_RANGE_US - deadband_us)


def _stick_offset_us(x: float, deadband_us: float) -> float:
    """Channel offset from centre (µs, continuous) whose stick is ``x`` (clamped to [-1, 1])."""
    offset = clamp(x, -1.0, 1.0) * (RC_HALF_RANGE_US - deadband_us)
    if offset > 0.0:
        offset += deadband_us
    elif offset < 0.0:
        offset -= deadband_us
    return offset


def us_from_stick(x: float, deadband_us: float = 0.0) -> int:
    """Channel value (whole µs, 1000..2000) whose stick is nearest ``x`` (clamped to [-1, 1])."""
    if not math.isfinite(x):
        raise ValueError(f"stick must be finite, got {x}")
    return math.floor(RC_MID_US + _stick_offset_us(x, deadband_us) + 0.5)


def us_for_rate(
    axis: AxisRates, rate_dps: float, deadband_us: float = 0.0, stick_sign: float = 1.0
) -> tuple[int, bool]:
    """The whole-µs channel value whose Betaflight rate setpoint is nearest ``rate_dps``, and
    whether the command was beyond the curve's maximum (then the nearest is the maximum).

    ``stick_sign`` is the sign from Betaflight's command to the stick (-1 on a reversed yaw).
    The curve is monotone in µs, so the best whole µs is one of the two neighbours of the
    continuous inverse; rounding the stick instead is up to 0.8 µs-steps worse where the
    curve bends hard (the rate limit, the 0.01 floor of the super-factor denominator;
    FACTS section 5). On a tie the rounded stick's µs is kept.
    """
    x, clamped = axis.stick(rate_dps)
    exact = RC_MID_US + _stick_offset_us(stick_sign * x, deadband_us)
    rounded = math.floor(exact + 0.5)
    other = rounded + 1 if exact > rounded else rounded - 1
    if not PWM_RANGE_MIN_US <= other <= PWM_RANGE_MAX_US or rounded == exact:
        return rounded, clamped
    target = clamp(rate_dps, -axis.max_rate_dps, axis.max_rate_dps)

    def miss(us: int) -> float:
        return abs(axis.rate_dps(stick_sign * stick_from_us(us, deadband_us)) - target)

    return (other if miss(other) < miss(rounded) else rounded), clamped
