"""Betaflight rate curves, stick scaling and the throttle curve (fc/rc.c, FACTS 5)."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from swooper_rt.betaflight.rates import (
    AxisRates,
    axis_rates_from_profile,
    stick_from_us,
    us_for_rate,
    us_from_stick,
)
from swooper_rt.betaflight.throttle import ThrottleCurve
from swooper_rt.config import RateProfileConfig

RATES_TYPES = ("ACTUAL", "BETAFLIGHT", "QUICK", "KISS", "RACEFLIGHT")
ONE_US = 1.0 / 500.0


# --------------------------------------------------------------------------- hand-computed values


@pytest.mark.parametrize(
    ("axis", "x", "expected"),
    [
        # ACTUAL: w = 10R x + (10S - 10R) * |x| * (e x^5 + (1-e) x)
        (AxisRates("ACTUAL", 7, 0, 67), 0.5, 35.0 + 600.0 * 0.25),
        (AxisRates("ACTUAL", 7, 0, 67), 1.0, 670.0),
        (AxisRates("ACTUAL", 7, 0, 67), -0.25, -(17.5 + 600.0 * 0.0625)),
        (AxisRates("ACTUAL", 10, 50, 80), 0.5, 50.0 + 700.0 * (0.5 * 0.5**6 + 0.5 * 0.25)),
        # BETAFLIGHT: 200 r x / (1 - |x| S/100), r boosted above 2.0, expo x(e|x|^3 + 1-e)
        (AxisRates("BETAFLIGHT", 100, 0, 70), 0.5, 100.0 / 0.65),
        (AxisRates("BETAFLIGHT", 100, 0, 70), 1.0, 200.0 / 0.3),
        (AxisRates("BETAFLIGHT", 250, 0, 0), 0.1, 200.0 * (2.5 + 14.54 * 0.5) * 0.1),
        (AxisRates("BETAFLIGHT", 100, 50, 0), 0.5, 200.0 * (0.5 * 0.125 * 0.5 + 0.25)),
        # QUICK: rcRate 2R, max 10S, k = 1 - 2R/(10S); w = x 2R / (1 - curve(|x|) k)
        (AxisRates("QUICK", 20, 0, 70), 0.5, 20.0 / (1.0 - 0.5 * (1.0 - 40.0 / 700.0))),
        (AxisRates("QUICK", 20, 0, 70), 1.0, 700.0),
        (AxisRates("QUICK", 20, 50, 70), 0.5, 20.0 / (1.0 - 0.3125 * (1.0 - 40.0 / 700.0))),
        (
            AxisRates("QUICK", 20, 50, 70, quick_rc_expo=True),
            0.5,
            0.3125 * 40.0 / (1.0 - 0.5 * (1.0 - 40.0 / 700.0)),
        ),
        # KISS: 2000 (x(1-c) + c x^3) R/1000 / (1 - |x| S/100), clamped to 1998
        (AxisRates("KISS", 100, 0, 70), 0.5, 100.0 / 0.65),
        (AxisRates("KISS", 100, 50, 70), 0.5, 0.3125 * 200.0 / 0.65),
        (AxisRates("KISS", 255, 0, 90), 1.0, 1998.0),
        # RACEFLIGHT: 10 R x(1 + E/100 (x^2 - 1)) (1 + |x| S/100)
        (AxisRates("RACEFLIGHT", 100, 0, 70), 0.5, 1000.0 * 0.5 * 1.35),
        (AxisRates("RACEFLIGHT", 100, 50, 70), 0.5, 1000.0 * 0.3125 * 1.35),
        (AxisRates("RACEFLIGHT", 100, 0, 70), 1.0, 1700.0),
    ],
)
def test_curve_matches_hand_computed_value(axis: AxisRates, x: float, expected: float) -> None:
    assert axis.rate_dps(x) == pytest.approx(expected, rel=1e-12)
    assert axis.rate_dps(-x) == pytest.approx(-expected, rel=1e-12)


def test_rate_limit_caps_setpoint_and_maximum() -> None:
    axis = AxisRates("BETAFLIGHT", 100, 0, 70, rate_limit=500.0)
    assert axis.rate_dps(1.0) == 500.0
    assert axis.max_rate_dps == 500.0
    x, clamped = axis.stick(600.0)
    assert clamped
    assert x == pytest.approx(500.0 / (200.0 + 350.0))  # smallest stick reaching the limit


def test_actual_closed_form_inverse_by_hand() -> None:
    axis = AxisRates("ACTUAL", 7, 0, 67)
    assert axis.stick(185.0) == (pytest.approx(0.5), False)
    assert axis.stick(-55.0) == (pytest.approx(-0.25), False)
    assert axis.stick(670.0) == (pytest.approx(1.0), False)
    assert axis.stick(700.0) == (1.0, True)
    assert axis.stick(-1e6) == (-1.0, True)
    assert axis.stick(0.0) == (0.0, False)


def test_zero_curve_reports_any_command_as_clamped() -> None:
    axis = AxisRates("ACTUAL", 0, 0, 0)
    assert axis.max_rate_dps == 0.0
    assert axis.stick(10.0) == (0.0, True)
    assert axis.stick(0.0) == (0.0, False)


def test_non_finite_command_raises() -> None:
    with pytest.raises(ValueError, match="finite"):
        AxisRates().stick(float("nan"))


def test_profile_maps_per_axis_values() -> None:
    profile = RateProfileConfig(
        rates_type="KISS",
        rc_rate=(10, 20, 30),
        expo=(1, 2, 3),
        super_rate=(40, 50, 60),
        rate_limit=(900, 1000, 1100),
    )
    roll, pitch, yaw = axis_rates_from_profile(profile)
    assert (roll.rc_rate, pitch.expo, yaw.super_rate, yaw.rate_limit) == (10, 2, 60, 1100.0)
    assert {roll.rates_type, pitch.rates_type, yaw.rates_type} == {"KISS"}


# --------------------------------------------------------------------------- properties


@st.composite
def axis_rates(draw: st.DrawFn, with_expo: bool | None = None) -> AxisRates:
    rates_type = draw(st.sampled_from(RATES_TYPES))
    if with_expo is None:
        with_expo = draw(st.booleans())
    expo = draw(st.integers(1, 100)) if with_expo else 0
    return AxisRates(
        rates_type=rates_type,
        rc_rate=draw(st.integers(1, 255)),
        expo=expo,
        super_rate=draw(st.integers(0, 255)),
        rate_limit=float(draw(st.integers(200, 1998))),
        quick_rc_expo=draw(st.booleans()),
    )


sticks = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(axis_rates(), sticks)
def test_inverse_of_forward_is_identity_to_one_us(axis: AxisRates, x: float) -> None:
    w = axis.rate_dps(x)
    assume(abs(w) < axis.max_rate_dps * (1.0 - 1e-9))
    x_back, clamped = axis.stick(w)
    assert not clamped
    assert abs(x_back - x) < ONE_US
    assert axis.rate_dps(x_back) == pytest.approx(w, rel=1e-9, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(axis_rates(with_expo=False), sticks)
def test_closed_form_inverse_without_expo_is_exact(axis: AxisRates, x: float) -> None:
    w = axis.rate_dps(x)
    assume(abs(w) < axis.max_rate_dps * (1.0 - 1e-9))
    assert axis.stick(w)[0] == pytest.approx(x, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(axis_rates(), sticks, sticks)
def test_curves_are_monotone_and_odd(axis: AxisRates, x1: float, x2: float) -> None:
    lo, hi = sorted((x1, x2))
    assert axis.rate_dps(lo) <= axis.rate_dps(hi)
    assert axis.rate_dps(-x1) == -axis.rate_dps(x1)
    assert abs(axis.rate_dps(x1)) <= axis.max_rate_dps


@settings(max_examples=200, deadline=None)
@given(axis_rates(), st.floats(1.0 + 1e-6, 10.0))
def test_commands_beyond_maximum_are_clamped_and_flagged(axis: AxisRates, factor: float) -> None:
    assume(axis.max_rate_dps > 0.0)
    for sign in (1.0, -1.0):
        x, clamped = axis.stick(sign * factor * axis.max_rate_dps)
        assert clamped
        assert axis.rate_dps(x) == pytest.approx(sign * axis.max_rate_dps, rel=1e-9)


# --------------------------------------------------------------------------- stick scaling


@pytest.mark.parametrize("deadband", [0, 5, 30])
def test_stick_scaling_round_trips_every_whole_us(deadband: int) -> None:
    for us in range(1000, 2001):
        x = stick_from_us(us, deadband)
        assert -1.0 <= x <= 1.0
        if abs(us - 1500) <= deadband:
            assert x == 0.0
            assert us_from_stick(x, deadband) == 1500
        else:
            assert us_from_stick(x, deadband) == us


def test_stick_scaling_by_hand() -> None:
    assert stick_from_us(1750) == 0.5
    assert stick_from_us(1260, 10) == -(240 - 10) / 490
    assert stick_from_us(2115) == 1.0
    assert stick_from_us(885) == -1.0
    assert us_from_stick(2.0) == 2000
    assert us_from_stick(0.25, 20) == 1500 + 20 + 120


# --------------------------------------------------------------------------- throttle


def test_default_throttle_table_is_the_diagonal() -> None:
    assert ThrottleCurve().lookup == tuple(round(1000 + 1000 * i / 11) for i in range(12))


def test_throttle_table_hover_point_by_hand() -> None:
    # thr_hover 30 at thr_mid 50, expo 0: both segments are straight lines
    lookup = ThrottleCurve(thr_mid=50, thr_expo=0, thr_hover=30).lookup
    assert lookup[5] == round(1000 + 600 * 5 / 11)
    assert lookup[6] == round(1000 + 1000 * (0.3 + 1.4 * (6 / 11 - 0.5)))
    # expo 100: first segment is x = t/2, y = t - t^2/2
    lookup = ThrottleCurve(thr_mid=50, thr_expo=100, thr_hover=50).lookup
    t = 2 / 11
    assert lookup[1] == round(1000 + 1000 * (t - t * t / 2))
    assert lookup[11] == 2000


def test_throttle_firmware_integer_path_by_hand() -> None:
    curve = ThrottleCurve()
    # 1525: tmp = 475*1000/950 = 500 -> idx 5, rem 500 -> 1455 + 90*500/1000
    assert curve.rc_command_us(1525) == 1500
    # 1500: tmp = 473 -> scaled 5203 -> idx 5, rem 203 -> 1455 + 18
    assert curve.rc_command_us(1500) == 1473
    assert curve.throttle_from_us(1050) == 0.0
    assert curve.throttle_from_us(885) == 0.0
    assert curve.throttle_from_us(2115) == 1.0


def test_default_throttle_is_identity_through_min_check() -> None:
    curve = ThrottleCurve()
    for us in range(1050, 2001):
        expected = (us - 1050) / 950
        # truncation of tmp (< 1), table rounding (<= 0.5), interpolation truncation (< 1)
        assert abs(curve.throttle_from_us(us) - expected) < 0.0025


throttle_curves = st.builds(
    ThrottleCurve,
    thr_mid=st.integers(10, 90),
    thr_expo=st.integers(0, 100),
    thr_hover=st.integers(10, 90),
    min_check_us=st.integers(886, 1999),
)


@settings(max_examples=60, deadline=None)
@given(throttle_curves)
def test_throttle_inverse_recovers_every_distinct_channel_value(curve: ThrottleCurve) -> None:
    previous = -1.0
    for us in range(curve.low_us, 2001):
        u = curve.throttle_from_us(us)
        assert u >= previous
        if u > previous:
            assert curve.us_from_throttle(u) == (us, False)
        previous = u


@settings(max_examples=100, deadline=None)
@given(throttle_curves, st.floats(0.0, 1.0))
def test_throttle_inverse_is_nearest_channel_value(curve: ThrottleCurve, u: float) -> None:
    us, clamped = curve.us_from_throttle(u)
    assert not clamped
    assert curve.low_us <= us <= 2000
    best = min(abs(curve.throttle_from_us(v) - u) for v in range(885, 2116))
    assert abs(curve.throttle_from_us(us) - u) == pytest.approx(best, abs=1e-12)


def test_throttle_out_of_range_is_clamped_and_flagged() -> None:
    curve = ThrottleCurve()
    assert curve.us_from_throttle(-0.2) == (1000, True)
    assert curve.us_from_throttle(1.3) == (2000, True)
    assert curve.us_from_throttle(0.0) == (1000, False)
    with pytest.raises(ValueError, match="finite"):
        curve.us_from_throttle(math.inf)


@pytest.mark.parametrize("min_check", [886, 900, 999, 1000, 1001, 1050, 1500, 1999])
def test_throttle_low_is_below_min_check_for_every_flyable_min_check(min_check: int) -> None:
    """Betaflight arms only while the channel is below min_check; zero throttle is sent there,
    and every flyable min_check builds a curve (886..999 too)."""
    curve = ThrottleCurve(min_check_us=min_check)
    us, clamped = curve.us_from_throttle(0.0)
    assert us == curve.low_us < min_check and not clamped
    assert curve.throttle_from_us(us) == 0.0
    assert curve.us_from_throttle(1.0) == (2000, False)


@pytest.mark.parametrize("min_check", [750, 885, 2000, 2250])
def test_min_check_the_fc_cannot_fly_is_refused(min_check: int) -> None:
    with pytest.raises(ValueError, match="min_check_us"):
        ThrottleCurve(min_check_us=min_check)


# --------------------------------------------------------------------------- whole µs


def test_the_whole_us_nearest_the_rate_not_the_rounded_stick() -> None:
    """QUICK 1/50/45 (limit 1869): -191.6 deg/s lies between 1001 µs (-199.6) and 1002 µs
    (-160.8); rounding the stick gave 1002, a miss of 30.8 deg/s instead of 8.0."""
    axis = AxisRates("QUICK", 1, 50, 45, rate_limit=1869.0)
    assert axis.rate_dps(stick_from_us(1001)) == pytest.approx(-199.6, abs=0.05)
    assert axis.rate_dps(stick_from_us(1002)) == pytest.approx(-160.84, abs=0.05)
    assert us_from_stick(axis.stick(-191.6)[0]) == 1002
    assert us_for_rate(axis, -191.6) == (1001, False)


@st.composite
def any_axis(draw: st.DrawFn) -> AxisRates:
    """Every profile Betaflight accepts, rc_rate 0 included."""
    return AxisRates(
        rates_type=draw(st.sampled_from(RATES_TYPES)),
        rc_rate=draw(st.integers(0, 255)),
        expo=draw(st.sampled_from([0, 0, 1, 30, 50, 100])),
        super_rate=draw(st.integers(0, 255)),
        rate_limit=float(draw(st.integers(200, 1998))),
        quick_rc_expo=draw(st.booleans()),
    )


@settings(max_examples=300, deadline=None)
@given(any_axis(), st.floats(-1.3, 1.3), st.integers(0, 32), st.sampled_from([1.0, -1.0]))
def test_us_for_rate_is_the_best_whole_us(
    axis: AxisRates, fraction: float, deadband: int, sign: float
) -> None:
    """No whole µs Betaflight could be sent has a rate nearer the command (commands beyond
    the curve: nearest its maximum)."""
    command = fraction * axis.max_rate_dps
    us, clamped = us_for_rate(axis, command, deadband, sign)
    assert 1000 <= us <= 2000
    assert clamped == (abs(command) > axis.max_rate_dps * (1 + 1e-12))
    target = max(-axis.max_rate_dps, min(axis.max_rate_dps, command))

    def miss(u: int) -> float:
        return abs(axis.rate_dps(sign * stick_from_us(u, deadband)) - target)

    best = min(miss(u) for u in range(1000, 2001))
    assert miss(us) <= best + 1e-9 * max(1.0, abs(target))


@pytest.mark.parametrize("rates_type", RATES_TYPES)
def test_rc_rate_zero_inverts_without_raising(rates_type: str) -> None:
    """Betaflight accepts rc_rate 0 (validateAndFixRatesSettings). ACTUAL keeps its stick
    movement term (0 deg/s at centre, 670 at full stick); the others do not move with the
    stick: flat at 0, QUICK at the firmware's -1998 (tests/test_sitl_rates.py), and command
    nothing (the config refuses them, tests/test_config.py)."""
    axis = AxisRates(rates_type, 0, 0, 67)  # type: ignore[arg-type]
    assert axis.stick(0.0) == (0.0, False)
    assert us_for_rate(axis, 0.0) == (1500, False)
    if rates_type == "ACTUAL":
        assert axis.max_rate_dps == pytest.approx(670.0)
        x, clamped = axis.stick(167.5)
        assert x == pytest.approx(0.5) and not clamped
    else:
        assert axis.max_rate_dps == 0.0 and axis.stick(10.0) == (0.0, True)
        flat = -1998.0 if rates_type == "QUICK" else 0.0
        assert axis.rate_dps(-1.0) == axis.rate_dps(0.0) == axis.rate_dps(1.0) == flat
