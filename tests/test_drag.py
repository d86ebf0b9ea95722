"""Rotor drag: learned in tracked flight, a velocity through a mocap loss that does not drift."""

from __future__ import annotations

import math

import numpy as np

from swooper_rt.estimation.drag import CALM_RADPS, DragModel
from swooper_rt.estimation.inertial import InertialTracker
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import euler_zyx_to_quat
from swooper_rt.samples import ImuSample, StateEstimate

K = 0.25  # drag over mass, 1/s
OFFSET = (0.06, -0.04, 0.02)  # the accelerometer's bias, m/s^2


def estimate(t, vel=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), age=0.0, pos=(0.0, 0.0, 1.0)):
    return StateEstimate(t, pos, vel, q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, GRAVITY),
                         age, 0.0, 150.0, True)  # fmt: skip


def level_sample(rng, t, vel, gyro=(0.0, 0.0, 0.0), noise=0.1):
    """What the IMU of a level body moving at ``vel`` (m/s, body = world) reads: rotor drag
    in x and y, thrust holding the weight, the offsets and noise."""
    f = np.array([-K * vel[0], -K * vel[1], GRAVITY]) + OFFSET + rng.normal(0, noise, 3)
    return ImuSample(t, gyro, tuple(f.tolist()))


def swoops(model: DragModel, rng, seconds=6.0, rate=30.0) -> float:
    """Tracked flight back and forth along x, 1.5 m/s at most, four samples a tick."""
    t = 0.0
    while t < seconds:
        v = (1.5 * math.sin(1.2 * t), 0.1 * math.cos(0.7 * t), 0.0)
        model.learn([level_sample(rng, t + k / 120.0, v) for k in range(4)], estimate(t, v))
        t += 1.0 / rate
    return t


def test_drag_and_offsets_are_learned_from_a_swoop_along_one_axis() -> None:
    model = DragModel(0.0)
    swoops(model, np.random.default_rng(1))
    assert model.learned
    k = model.drag_per_s
    assert k is not None and abs(k - K) < 0.02
    rng = np.random.default_rng(2)
    for v in ((0.0, 0.0), (0.8, -0.3), (-1.2, 0.5)):
        # the mean over 2 s of samples: the noise (0.4 m/s a sample) averages out as it does
        # in the tracker's pull
        says = [model.velocity(level_sample(rng, 0.0, (*v, 0.0)), (0.0, 0.0, 0.0))
                for _ in range(240)]  # fmt: skip
        assert all(s is not None for s in says)
        mean = np.mean(np.array(says, dtype=float), axis=0)
        np.testing.assert_allclose(mean, v, atol=0.1)


def test_hovering_alone_teaches_nothing() -> None:
    model = DragModel(0.0)
    rng = np.random.default_rng(3)
    for i in range(300):  # 10 s of hover, a few cm/s of wobble
        v = (0.03 * rng.normal(), 0.03 * rng.normal(), 0.0)
        model.learn([level_sample(rng, i / 30 + k / 120, v) for k in range(4)], estimate(i / 30, v))
    assert not model.learned
    assert model.velocity(level_sample(rng, 10.0, (0.0, 0.0, 0.0)), OFFSET) is None


def test_until_learned_the_airframe_drag_and_the_bias_at_rest_stand_in() -> None:
    model = DragModel(K)
    rng = np.random.default_rng(4)
    says = [model.velocity(level_sample(rng, 0.0, (0.6, 0.0, 0.0), noise=0.0), OFFSET)]
    assert not model.learned and says[0] is not None
    np.testing.assert_allclose(says[0], (0.6, 0.0), atol=1e-9)


def test_a_turning_body_is_neither_learned_from_nor_read() -> None:
    model = DragModel(K)
    rng = np.random.default_rng(5)
    turning = (0.0, 2.0 * CALM_RADPS, 0.0)
    t = 0.0
    while t < 6.0:
        v = (1.5 * math.sin(1.2 * t), 0.0, 0.0)
        model.learn([level_sample(rng, t, v, gyro=turning)], estimate(t, v))
        t += 1 / 30
    assert not model.learned
    assert model.velocity(level_sample(rng, t, (1.0, 0.0, 0.0), gyro=turning), OFFSET) is None


def test_through_a_loss_drag_holds_the_velocity_a_tilt_error_would_drift() -> None:
    """Mocap lost while hovering, the tracker's attitude 15 mrad off: gravity leaks 0.15
    m/s^2 into its horizontal velocity. Without drag that is 0.6 m/s after 4 s; with the
    drag learned in the flight before, or the airframe's, the pull holds it near the leak
    over the drag gain (0.07 m/s)."""
    errors = {}
    for name, prior in (("unaided", 0.0), ("drag", 0.0), ("prior", K)):
        rng = np.random.default_rng(6)
        ins = InertialTracker(prior)
        ins.track([], estimate(0.0), grounded=False)
        if name == "drag":
            swoops(ins.drag, rng)
        assert ins.drag.learned == (name == "drag")
        ins.rest_accel_bias = ins.accel_bias = OFFSET  # as calibrated at rest
        ins.quaternion = tuple(euler_zyx_to_quat(0.0, 0.015, 0.0))  # the error at the loss
        ins.velocity = (0.0, 0.0, 0.0)
        t = 10.0
        ins.track([], estimate(t), grounded=False)
        while t < 14.0:
            imu = [level_sample(rng, t + k / 120.0, (0.0, 0.0, 0.0)) for k in range(1, 5)]
            t += 4 / 120.0
            ins.track(imu, estimate(t, age=t - 10.0), grounded=False)
        errors[name] = math.hypot(*ins.velocity[:2])
    assert errors["unaided"] > 0.5
    assert errors["drag"] < 0.15
    assert errors["prior"] < 0.15
