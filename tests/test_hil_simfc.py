"""The simulated Betaflight (pure NumPy): decoding, arming, mixer, latency, battery sag."""

from __future__ import annotations

import numpy as np
import pytest

from swooper_rt.betaflight.rc import RcEncoder
from swooper_rt.config import CONFIG_DIR, FcDriverConfig, RateProfileConfig
from swooper_rt.hil.airframe import MOTOR_POS_SIGNS, MOTOR_SPIN_YAW, load_airframe
from swooper_rt.hil.simfc import SimFc, betaflight_rc_decoding, mix_motors, mixer_matrix

pytestmark = pytest.mark.hil

DT = 1.0 / 240.0
LEVEL = np.zeros(3)


@pytest.fixture
def airframe():
    return load_airframe(CONFIG_DIR / "airframe" / "swooper.yaml")


@pytest.fixture
def encoder() -> RcEncoder:
    return RcEncoder(RateProfileConfig(), FcDriverConfig())


def make_fc(airframe, **kw) -> SimFc:
    return SimFc(airframe, betaflight_rc_decoding(RateProfileConfig(), FcDriverConfig()), **kw)


def run(
    fc: SimFc, t0: float, seconds: float, gyro=LEVEL, tilt: float = 0.0
) -> tuple[float, np.ndarray]:
    t, thrust = t0, [0.0] * 4
    for _ in range(round(seconds / DT)):
        thrust = fc.step(t, DT, gyro, tilt)
        t += DT
    return t, np.array(thrust)


def test_mixer_signs_follow_body_flu() -> None:
    mix = mixer_matrix()
    left = [i for i, (_, sy) in enumerate(MOTOR_POS_SIGNS) if sy > 0]
    rear = [i for i, (sx, _) in enumerate(MOTOR_POS_SIGNS) if sx < 0]
    cw = [i for i, s in enumerate(MOTOR_SPIN_YAW) if s > 0]
    for axis, group in ((0, left), (1, rear), (2, cw)):
        out = mix_motors(0.5, np.eye(3)[axis] * 0.1, mix, True)
        assert all(out[i] == pytest.approx(0.6) for i in group)
        assert all(out[i] == pytest.approx(0.4) for i in set(range(4)) - set(group))


def test_airmode_keeps_the_differential_at_zero_throttle() -> None:
    mix = mixer_matrix()
    with_air = np.array(mix_motors(0.0, [0.1, 0.0, 0.0], mix, True))
    without = np.array(mix_motors(0.0, [0.1, 0.0, 0.0], mix, False))
    assert with_air.max() - with_air.min() == pytest.approx(0.2)
    assert without.max() - without.min() == pytest.approx(0.1)


def test_arms_only_with_low_throttle_and_latches_arm_switch(airframe, encoder) -> None:
    fc = make_fc(airframe)
    assert "RXLOSS" in fc.arming_disable_flags
    fc.push_rc(0.0, encoder.encode(0.5, LEVEL, True))
    t, thrust = run(fc, 0.0, 0.1)
    assert not fc.armed and "ARM_SWITCH" in fc.arming_disable_flags
    assert np.all(thrust == 0.0)
    fc.push_rc(t, encoder.encode(0.0, LEVEL, True))
    t, _ = run(fc, t, 0.05)
    assert not fc.armed, "switch must be lowered before a latched ARM_SWITCH clears"
    fc.push_rc(t, encoder.encode(0.0, LEVEL, False))
    t, _ = run(fc, t, 0.05)
    fc.push_rc(t, encoder.encode(0.0, LEVEL, True))
    t, thrust = run(fc, t, 0.5)
    assert fc.armed and fc.arming_disable_flags == ()
    idle = airframe.max_thrust_per_motor_n * airframe.motor_idle
    assert thrust == pytest.approx(np.full(4, idle), rel=1e-3)


def test_tilted_frame_refuses_to_arm(airframe, encoder) -> None:
    fc = make_fc(airframe)
    fc.push_rc(0.0, encoder.encode(0.0, LEVEL, True))
    run(fc, 0.0, 0.05, tilt=np.radians(40))
    assert not fc.armed and "ANGLE" in fc.arming_disable_flags


def test_command_latency_delays_the_frame(airframe, encoder) -> None:
    fc = make_fc(airframe, latency_s=0.03)
    fc.push_rc(0.0, encoder.encode(0.0, LEVEL, True))
    t = 0.0
    while not fc.armed:
        fc.step(t, DT, LEVEL, 0.0)
        t += DT
    assert t - DT == pytest.approx(0.03, abs=DT)


def test_motor_lag_reaches_63_percent_after_one_time_constant(airframe, encoder) -> None:
    fc = make_fc(airframe)
    fc.push_rc(0.0, encoder.encode(0.0, LEVEL, True))
    t, _ = run(fc, 0.0, 0.5)
    thr = 0.6
    fc.push_rc(t, encoder.encode(thr, LEVEL, True))
    start = fc.motor.copy()
    target = airframe.motor_idle + (
        1 - airframe.motor_idle
    ) * encoder.throttle_curve.throttle_from_us(encoder.throttle_curve.us_from_throttle(thr)[0])
    run(fc, t, airframe.motor_time_constant_s)
    frac = (fc.motor - start) / (target - start)
    assert frac == pytest.approx(np.full(4, 1 - np.exp(-1)), abs=0.03)


def test_battery_sag_lowers_thrust_gain_while_armed(airframe, encoder) -> None:
    fc = make_fc(airframe, battery_sag_per_min=0.05)
    fc.push_rc(0.0, encoder.encode(0.0, LEVEL, True))
    run(fc, 0.0, 30.0)
    assert fc.battery_gain == pytest.approx(1 - 0.05 * 30 / 60, abs=1e-3)


def test_bad_frames_are_counted_and_dropped(airframe, encoder) -> None:
    fc = make_fc(airframe)
    fc.push_rc(0.0, encoder.encode(0.0, LEVEL, True))
    run(fc, 0.0, 0.05)
    good = fc.rc
    bad = list(encoder.encode(0.5, LEVEL, True))
    bad[0] = 3000
    fc.push_rc(0.05, bad)
    fc.push_rc(0.05, [1500, 1500])
    run(fc, 0.05, 0.05)
    assert fc.rc_rejected == 2
    assert fc.rc is good and fc.armed
