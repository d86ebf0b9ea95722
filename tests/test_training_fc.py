"""The training environment's vectorised FC against the twin's SimFc (they must stay in sync)."""

from __future__ import annotations

import numpy as np
import pytest

from swooper_rt.betaflight.rc import RcEncoder, channel_indices
from swooper_rt.config import CONFIG_DIR, FcDriverConfig, RateProfileConfig, load_config
from swooper_rt.hil.airframe import load_airframe
from swooper_rt.hil.simfc import SimFc, betaflight_rc_decoding
from swooper_rt.training.batchfc import BatchFc, RcTables

AIRFRAME = load_airframe(CONFIG_DIR / "airframe" / "swooper.yaml")
RT = load_config(CONFIG_DIR / "hil.yaml")


@pytest.fixture(scope="module")
def tables() -> RcTables:
    return RcTables(RT.rates, RT.drivers.fc)


def test_rc_encode_matches_runtime_encoder(tables: RcTables) -> None:
    rng = np.random.default_rng(3)
    enc = RcEncoder(RT.rates, RT.drivers.fc)
    roll, pitch, yaw, thr = channel_indices(RT.drivers.fc.channel_map)
    n = 2000
    throttle = rng.uniform(-0.1, 1.1, n)
    rates = rng.uniform(-13.0, 13.0, (n, 3))
    rates[:50] = 0.0
    got_t = tables.throttle_us(throttle)
    got_r = tables.rate_us(rates)
    ref = np.array([enc.encode(float(t), r, True) for t, r in zip(throttle, rates, strict=True)])
    np.testing.assert_array_equal(got_t, ref[:, thr])
    diff = np.abs(got_r - ref[:, [roll, pitch, yaw]])
    assert diff.max() <= 1
    assert np.mean(diff == 0) > 0.995


def test_rc_decode_is_the_runtime_decoder(tables: RcTables) -> None:
    decode = betaflight_rc_decoding(RT.rates, RT.drivers.fc)
    roll, pitch, yaw, thr = channel_indices(RT.drivers.fc.channel_map)
    rng = np.random.default_rng(4)
    for _ in range(200):
        ch = [1000] * RT.drivers.fc.n_channels
        t_us, r_us = int(rng.integers(885, 2116)), rng.integers(885, 2116, 3)
        ch[thr], ch[roll], ch[pitch], ch[yaw] = t_us, *(int(v) for v in r_us)
        ch[RT.drivers.fc.arm_channel] = RT.drivers.fc.arm_us
        ref = decode(ch)
        t, rates = tables.decode(np.array([t_us]), r_us[None, :])
        assert t[0] == pytest.approx(ref.throttle, abs=1e-12)
        np.testing.assert_allclose(rates[0], ref.rates, atol=1e-12)


def _armed_simfc(throttle: float) -> SimFc:
    fc = SimFc(AIRFRAME, betaflight_rc_decoding(RT.rates, RT.drivers.fc))
    enc = RcEncoder(RT.rates, RT.drivers.fc)
    fc.push_rc(0.0, enc.encode(0.0, np.zeros(3), True))
    fc.step(0.0, 1 / 240, [0.0, 0.0, 0.0], 0.0)
    assert fc.armed
    fc.push_rc(0.0, enc.encode(throttle, np.zeros(3), True))
    fc.step(0.0, 1 / 240, [0.0, 0.0, 0.0], 0.0)
    assert fc.airmode_active
    fc.settle_motors(throttle)
    fc._iterm = [0.0, 0.0, 0.0]
    fc._prev_gyro = None
    return fc


def test_batched_fc_steps_like_simfc(tables: RcTables) -> None:
    """Same RC frames and gyro traces: motor thrusts and body torques agree to 1e-9."""
    rng = np.random.default_rng(5)
    n, dt = 6, 1.0 / 240.0
    thr0 = 0.32
    sims = [_armed_simfc(thr0) for _ in range(n)]
    batch = BatchFc(AIRFRAME, n)
    gains = rng.uniform(0.85, 1.15, n)
    for fc, g in zip(sims, gains, strict=True):
        fc.thrust_gain = float(g)
    batch.reset(np.arange(n), np.full(n, thr0), gains)
    enc = RcEncoder(RT.rates, RT.drivers.fc)
    roll, pitch, yaw, thr = channel_indices(RT.drivers.fc.channel_map)
    gyro = np.zeros((n, 3))
    for k in range(480):
        if k % 8 == 0:
            frames = [
                enc.encode(float(rng.uniform(0.0, 1.0)), rng.uniform(-8, 8, 3), True)
                for _ in range(n)
            ]
            for fc, f in zip(sims, frames, strict=True):
                fc.push_rc(k * dt, f)
            ch = np.array(frames)
            t_set, sp = tables.decode(ch[:, thr], ch[:, [roll, pitch, yaw]])
            batch.set_rc(np.arange(n), t_set, sp)
        gyro = 0.9 * gyro + rng.normal(0.0, 0.5, (n, 3))
        ref = np.array([fc.step(k * dt, dt, list(gyro[i]), 0.0) for i, fc in enumerate(sims)])
        got = batch.step(dt, gyro)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
        torque = batch.body_torque(got)
        yaw_ref = np.array([fc.yaw_torque(list(ref[i])) for i, fc in enumerate(sims)])
        np.testing.assert_allclose(torque[:, 2], yaw_ref, atol=1e-12)
    np.testing.assert_allclose(batch.iterm, [fc.iterm for fc in sims], atol=1e-10)


def test_body_torque_signs() -> None:
    """More thrust on the left motors rolls right-side down (+x torque, FLU)."""
    batch = BatchFc(AIRFRAME, 1)
    left = np.array([[1.0, 1.0, 2.0, 2.0]])  # motors 3, 4 are on the left (+y)
    front = np.array([[1.0, 2.0, 1.0, 2.0]])  # motors 2, 4 at the front (+x)
    assert batch.body_torque(left)[0, 0] > 0
    assert batch.body_torque(front)[0, 1] < 0


def test_rate_profile_other_than_default_is_tabulated_exactly() -> None:
    prof = RateProfileConfig(rates_type="BETAFLIGHT", rc_rate=(100, 100, 100), expo=(20, 20, 0))
    fc = FcDriverConfig()
    tab = RcTables(prof, fc)
    enc = RcEncoder(prof, fc)
    roll, pitch, yaw, _ = channel_indices(fc.channel_map)
    rates = np.random.default_rng(6).uniform(-10, 10, (300, 3))
    ref = np.array([enc.encode(0.3, r, True) for r in rates])[:, [roll, pitch, yaw]]
    assert np.abs(tab.rate_us(rates) - ref).max() <= 1
