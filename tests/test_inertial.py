"""The inertial tracker: biases learned at rest, dead reckoning through a mocap loss."""

from __future__ import annotations

import math

import numpy as np

from swooper_rt.estimation.inertial import IMPACT_MPS2, InertialTracker
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import euler_zyx_to_quat, quat_to_rotmat
from swooper_rt.samples import ImuSample, StateEstimate

GYRO_BIAS = (0.008, -0.01, 0.006)
ACCEL_BIAS = (0.08, -0.05, 0.03)


def estimate(t, pos=(0.0, 0.0, 0.15), vel=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), age=0.0):
    return StateEstimate(t, pos, vel, q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, GRAVITY),
                         age, 0.0, 150.0, True)  # fmt: skip


def biased_sample(rng, t, q, omega=(0.0, 0.0, 0.0), accel_world=(0.0, 0.0, 0.0)):
    """An IMU sample of a body at attitude ``q`` turning at ``omega`` (body) and accelerating
    at ``accel_world``, with the biases above and a little noise."""
    r = quat_to_rotmat(np.array(q))
    f = r.T @ (np.array(accel_world) + np.array([0.0, 0.0, GRAVITY]))
    gyro = np.array(omega) + GYRO_BIAS + rng.normal(0, 0.01, 3)
    accel = f + ACCEL_BIAS + rng.normal(0, 0.05, 3)
    return ImuSample(t, tuple(gyro.tolist()), tuple(accel.tolist()))


def calibrated(rng, q=(1.0, 0.0, 0.0, 0.0), seconds=1.0) -> tuple[InertialTracker, float]:
    """A tracker after ``seconds`` at rest on the ground at attitude ``q``, 30 Hz ticks of
    four 120 Hz IMU samples."""
    ins = InertialTracker()
    t = 0.0
    while t < seconds:
        imu = [biased_sample(rng, t + k / 120.0, q) for k in range(4)]
        t += 4 / 120.0
        ins.track(imu, estimate(t, q=q), grounded=True)
    return ins, t


def test_biases_are_learned_at_rest_on_the_ground_at_any_attitude() -> None:
    rng = np.random.default_rng(1)
    q = euler_zyx_to_quat(0.05, -0.04, 1.2)  # a slightly tilted floor
    ins, _ = calibrated(rng, q, seconds=3.0)  # 360 samples: the means within 4 sigma
    np.testing.assert_allclose(ins.gyro_bias, GYRO_BIAS, atol=0.002)
    np.testing.assert_allclose(ins.accel_bias, ACCEL_BIAS, atol=0.01)


def test_a_sample_that_is_not_at_rest_does_not_calibrate() -> None:
    rng = np.random.default_rng(2)
    ins = InertialTracker()
    spin = [biased_sample(rng, k / 120.0, (1.0, 0.0, 0.0, 0.0), omega=(0.0, 0.0, 2.0))
            for k in range(4)]  # fmt: skip
    ins.track(spin, estimate(0.04), grounded=True)
    assert ins.gyro_bias == (0.0, 0.0, 0.0)


def dead_reckon(ins: InertialTracker, rng, t0: float, seconds: float, vel) -> np.ndarray:
    """Hold level at constant ``vel`` (m/s, world) with mocap lost; the tracker's velocity
    error at the end (m/s)."""
    t = t0
    while t < t0 + seconds:
        imu = [biased_sample(rng, t + k / 120.0, (1.0, 0.0, 0.0, 0.0)) for k in range(4)]
        t += 4 / 120.0
        ins.track(imu, estimate(t, vel=vel, age=t - t0 + 0.5), grounded=False)
    return np.array(ins.velocity) - vel


def test_dead_reckoning_after_calibration_drifts_a_fifth_of_uncalibrated() -> None:
    vel = (0.0, 0.0, 0.0)  # hovering as mocap is lost
    rng = np.random.default_rng(3)
    ins, t = calibrated(rng, seconds=3.0)
    ins.track([], estimate(t, vel=vel), grounded=False)  # tracked flight, then the loss
    err = dead_reckon(ins, rng, t, 3.0, vel)
    raw = InertialTracker()  # never at rest: no bias learned
    raw.track([], estimate(t, vel=vel), grounded=False)
    err_raw = dead_reckon(raw, np.random.default_rng(3), t, 3.0, vel)
    assert np.linalg.norm(err_raw[:2]) > 0.3  # gyro bias tilts gravity into the horizontal
    assert np.linalg.norm(err[:2]) < 0.2 * np.linalg.norm(err_raw[:2])
    assert abs(err[2]) < 0.05


def test_tracked_flight_pulls_softly_toward_the_estimate() -> None:
    """A mocap attitude off by 20 mrad for one tick moves the tracker by the pull's share of
    it, not all the way: a lagging mocap attitude in a turn is averaged out."""
    rng = np.random.default_rng(4)
    ins, t = calibrated(rng)
    ins.track([], estimate(t), grounded=False)
    tilted = tuple(euler_zyx_to_quat(0.02, 0.0, 0.0))
    imu = [biased_sample(rng, t + k / 120.0, (1.0, 0.0, 0.0, 0.0)) for k in range(4)]
    ins.track(imu, estimate(t + 1 / 30, q=tilted), grounded=False)
    w, x, _, _ = ins.quaternion
    roll = 2.0 * math.atan2(x, w)
    assert 0.0 < roll < 0.002


def test_an_upward_spike_is_an_impact() -> None:
    rng = np.random.default_rng(5)
    ins, t = calibrated(rng)
    hit = biased_sample(rng, t + 0.01, (1.0, 0.0, 0.0, 0.0), accel_world=(0, 0, IMPACT_MPS2 + 5))
    ins.track([hit], estimate(t + 0.01, age=1.0), grounded=False)
    assert ins.impact
    ins.track([biased_sample(rng, t + 0.02, (1.0, 0.0, 0.0, 0.0))], estimate(t + 0.02, age=1.0),
              grounded=False)  # fmt: skip
    assert not ins.impact
