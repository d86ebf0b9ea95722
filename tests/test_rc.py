"""RC channel encoding/decoding: axes, signs, channel order, clamping, round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swooper_rt.betaflight.channels import frame_valid
from swooper_rt.betaflight.rc import (
    BF_SETPOINT_SIGN_FROM_FLU,
    RcDecoder,
    RcEncoder,
    channel_indices,
)
from swooper_rt.config import FcDriverConfig, RateProfileConfig

DEFAULT_PROFILE = RateProfileConfig()
DEFAULT_FC = FcDriverConfig()


def encoder(profile: RateProfileConfig = DEFAULT_PROFILE, fc: FcDriverConfig = DEFAULT_FC):
    return RcEncoder(profile, fc)


def rad(*dps: float) -> np.ndarray:
    return np.radians(dps)


# --------------------------------------------------------------------------- axes, signs, order


def test_default_channels_by_hand() -> None:
    # ACTUAL 7/0/67: 185 deg/s <-> stick 0.5, 55 deg/s <-> 0.25; yaw reversed by default
    ch = encoder().encode(0.5, rad(185.0, -55.0, 185.0), armed=True)
    assert len(ch) == 8
    roll, pitch, throttle, yaw, aux1 = ch[:5]
    assert roll == 1750  # roll right
    assert pitch == 1375  # nose up = stick back
    assert yaw == 1250  # FLU yaw + (nose left) = stick left
    assert throttle == 1525  # 0.5 through min_check 1050 (see test_rates)
    assert aux1 == DEFAULT_FC.arm_us
    assert ch[5:] == [1000, 1000, 1000]


def test_stick_sense_per_flu_axis() -> None:
    enc = encoder()
    for axis, expected_above_mid in ((0, True), (1, True), (2, False)):
        rates = np.zeros(3)
        rates[axis] = 1.0
        ch = enc.encode(0.3, rates, armed=True)
        stick = ch[(0, 1, 3)[axis]]
        assert (stick > 1500) == expected_above_mid, (axis, ch)


def test_yaw_not_reversed_flips_only_yaw() -> None:
    straight = RateProfileConfig(yaw_reversed=False)
    rates = rad(100.0, 100.0, 100.0)
    a = encoder().encode(0.3, rates, armed=True)
    b = encoder(straight).encode(0.3, rates, armed=True)
    assert a[:3] == b[:3]
    assert a[3] - 1500 == -(b[3] - 1500)


def test_non_default_channel_map_and_arm_channel() -> None:
    fc = FcDriverConfig(channel_map="TAER", n_channels=12, arm_channel=6, arm_us=2000)
    ch = encoder(fc=fc).encode(0.5, rad(185.0, -55.0, 185.0), armed=True)
    assert len(ch) == 12
    assert ch[:4] == [1525, 1750, 1375, 1250]
    assert ch[6] == 2000
    assert ch[4] == ch[5] == 1000
    assert channel_indices("TAER") == (1, 2, 3, 0)
    assert channel_indices("aetr1234") == (0, 1, 3, 2)


@pytest.mark.parametrize("bad", ["AETT", "AET", "XETR", "AETR9"])
def test_invalid_channel_map_is_rejected(bad: str) -> None:
    with pytest.raises(ValueError, match="channel map"):
        channel_indices(bad)


def test_disarmed_frame_is_centred_with_low_throttle() -> None:
    ch = encoder().encode(0.8, rad(300.0, 300.0, 300.0), armed=False)
    assert ch[:5] == [1500, 1500, 1000, 1500, DEFAULT_FC.disarm_us]


# --------------------------------------------------------------------------- clamping and bad input


def test_commands_beyond_curve_are_clamped_and_counted() -> None:
    enc = encoder()
    ch = enc.encode(1.5, rad(1000.0, -1000.0, 0.0), armed=True)
    assert ch[0] == 2000 and ch[1] == 1000 and ch[2] == 2000
    assert enc.stats["rate_clamped_roll"] == 1
    assert enc.stats["rate_clamped_pitch"] == 1
    assert enc.stats["rate_clamped_yaw"] == 0
    assert enc.stats["throttle_clamped"] == 1
    assert enc.stats["frames"] == 1


def test_frames_are_valid_and_aux_values_outside_the_range_are_refused() -> None:
    enc = encoder()
    ch = enc.encode(0.2, rad(2000.0, -2000.0, 900.0), armed=True, aux_us={5: 2115, 6: 885})
    assert ch[5] == 2115 and ch[6] == 885 and frame_valid(ch)
    for bad in (3000, 100):
        with pytest.raises(ValueError, match=r"outside 885\.\.2115"):
            enc.encode(0.2, np.zeros(3), armed=True, aux_us={5: bad})
    assert enc.stats["rejected"] == 2


def test_hover_with_rc_rate_zero_encodes() -> None:
    """``AxisRates("ACTUAL", 0, 0, 67)`` encodes a zero rate command (no division by zero)."""
    profile = RateProfileConfig(rc_rate=(0, 0, 0))
    enc = encoder(profile)
    ch = enc.encode(0.4, np.zeros(3), armed=True)
    assert ch[0] == ch[1] == ch[3] == 1500
    dec = RcDecoder(profile, DEFAULT_FC)
    _, rates, _ = dec.decode(enc.encode(0.4, rad(100.0, -50.0, 0.0), armed=True))
    assert np.degrees(rates) == pytest.approx([100.0, -50.0, 0.0], abs=3.0)


@pytest.mark.parametrize("min_check", [886, 950, 1000])
def test_min_check_below_1000_disarms_and_arms_below_it(min_check: int) -> None:
    """Throttle low must be below min_check for Betaflight to arm: 885 µs there."""
    profile = RateProfileConfig(min_check_us=min_check)
    enc = encoder(profile)
    thr = channel_indices(DEFAULT_FC.channel_map)[3]
    assert enc.encode(0.0, np.zeros(3), armed=False)[thr] == 885 < min_check
    assert enc.encode(0.0, np.zeros(3), armed=True)[thr] == 885


def test_non_finite_command_raises_and_is_counted() -> None:
    enc = encoder()
    with pytest.raises(ValueError, match="bad command"):
        enc.encode(math.nan, np.zeros(3), armed=True)
    with pytest.raises(ValueError, match="bad command"):
        enc.encode(0.3, np.array([0.0, math.inf, 0.0]), armed=True)
    with pytest.raises(ValueError, match="AUX"):
        enc.encode(0.3, np.zeros(3), armed=True, aux_us={4: 1500})
    assert enc.stats["rejected"] == 3
    assert enc.stats["frames"] == 0


def test_decoder_rejects_short_frames_and_counts_out_of_range() -> None:
    dec = RcDecoder(DEFAULT_PROFILE, DEFAULT_FC)
    with pytest.raises(ValueError, match="expected 8"):
        dec.decode([1500] * 4)
    throttle, rates, armed = dec.decode([2200, 1500, 1000, 1500, 1900, 1000, 1000, 1000])
    assert dec.stats == {"frames": 1, "out_of_range": 1, "rejected": 1}
    assert math.degrees(rates[0]) == pytest.approx(670.0)
    assert throttle == 0.0 and armed
    assert not frame_valid([2200, 1500])


def test_decoder_arm_state_follows_nearer_value() -> None:
    dec = RcDecoder(DEFAULT_PROFILE, DEFAULT_FC)
    frame = [1500, 1500, 1000, 1500, 1000, 1000, 1000, 1000]
    for arm_us, armed in ((1000, False), (1400, False), (1500, True), (1900, True)):
        frame[4] = arm_us
        assert dec.decode(frame)[2] is armed


# --------------------------------------------------------------------------- round trip


profiles = st.builds(
    RateProfileConfig,
    rates_type=st.sampled_from(["ACTUAL", "BETAFLIGHT", "QUICK", "KISS", "RACEFLIGHT"]),
    rc_rate=st.tuples(*[st.integers(5, 200)] * 3),
    expo=st.tuples(*[st.integers(0, 100)] * 3),
    super_rate=st.tuples(*[st.integers(0, 90)] * 3),
    deadband_us=st.integers(0, 20),
    yaw_deadband_us=st.integers(0, 20),
    yaw_reversed=st.booleans(),
    thr_mid=st.integers(20, 80),
    thr_expo=st.integers(0, 100),
    thr_hover=st.integers(20, 80),
)
fc_configs = st.builds(
    FcDriverConfig,
    channel_map=st.permutations("AETR").map("".join),
    n_channels=st.just(8),
    arm_channel=st.integers(4, 7),
)


@settings(max_examples=150, deadline=None)
@given(
    profiles,
    fc_configs,
    st.floats(0.0, 1.0),
    st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    st.booleans(),
)
def test_decode_of_encode_is_identity_to_channel_quantisation(
    profile: RateProfileConfig,
    fc: FcDriverConfig,
    throttle: float,
    fractions: tuple[float, float, float],
    armed: bool,
) -> None:
    enc, dec = RcEncoder(profile, fc), RcDecoder(profile, fc)
    rates = enc.max_rates_flu() * np.asarray(fractions)
    ch = enc.encode(throttle, rates, armed=armed)
    thr_back, rates_back, armed_back = dec.decode(ch)
    assert armed_back is armed
    assert sum(enc.stats[k] for k in ("rate_clamped_roll", "rate_clamped_pitch")) == 0
    if not armed:
        assert thr_back == 0.0 and np.all(rates_back == 0.0)
        return
    curve = enc.throttle_curve
    step = max(curve.throttle_from_us(u + 1) - curve.throttle_from_us(u) for u in range(1000, 2000))
    assert abs(thr_back - throttle) <= step / 2 + 1e-12
    deadbands = (profile.deadband_us, profile.deadband_us, profile.yaw_deadband_us)
    for axis in range(3):
        # in stick units: the exact stick of the command and of the decoded setpoint
        a, sign = enc.axes[axis], BF_SETPOINT_SIGN_FROM_FLU[axis]
        x_cmd = a.stick(sign * math.degrees(rates[axis]))[0]
        x_back = a.stick(sign * math.degrees(rates_back[axis]))[0]
        half_us = 0.5 / (500 - deadbands[axis])
        assert abs(x_back - x_cmd) <= half_us + 1e-9
    again = dec.decode(enc.encode(thr_back, rates_back, armed=True))
    assert again[0] == thr_back
    np.testing.assert_allclose(again[1], rates_back, rtol=1e-9, atol=1e-12)
