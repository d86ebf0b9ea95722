"""The closed-form per-axis Kalman filter against the textbook matrix form and its own theory."""

from __future__ import annotations

import math

import numpy as np

from swooper_rt.estimation.kalman import ConstantVelocityKF

SIGMA_P = 0.002


def matrix_kf_run(
    times: np.ndarray, z: np.ndarray, q: float, r: float, var_v0: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Textbook KF (F, Q, H matrices) on one axis; returns states and gains per step."""
    x = np.array([z[0], 0.0])
    p = np.diag([r, var_v0])
    h = np.array([[1.0, 0.0]])
    states, gains = [x.copy()], [np.zeros(2)]
    for k in range(1, len(times)):
        dt = times[k] - times[k - 1]
        f = np.array([[1.0, dt], [0.0, 1.0]])
        qm = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        x = f @ x
        p = f @ p @ f.T + qm
        s = (h @ p @ h.T)[0, 0] + r
        k_gain = (p @ h.T)[:, 0] / s
        x = x + k_gain * (z[k] - x[0])
        p = (np.eye(2) - np.outer(k_gain, h)) @ p
        states.append(x.copy())
        gains.append(k_gain)
    return np.array(states), gains


def jittered_times(n: int, rate_hz: float, seed: int) -> np.ndarray:
    g = np.random.default_rng(seed)
    return np.cumsum(g.uniform(0.5, 1.5, n) / rate_hz)


def test_closed_form_equals_matrix_kalman_filter_on_irregular_steps() -> None:
    g = np.random.default_rng(10)
    times = jittered_times(400, 150.0, 11)
    z = np.column_stack([np.sin(times), 0.3 * times, g.normal(0, 0.01, times.size)])
    kf = ConstantVelocityKF(3.0, 0.01, 0.5)
    kf.reset(times[0], list(z[0]))
    est = [list(kf.p) + list(kf.v)]
    for t, zk in zip(times[1:], z[1:], strict=True):
        kf.step(t, list(zk))
        est.append(list(kf.p) + list(kf.v))
    est = np.array(est)
    for axis in range(3):
        ref, _ = matrix_kf_run(times, z[:, axis], 9.0, 1e-4, 0.25)
        assert np.allclose(est[:, axis], ref[:, 0], atol=1e-10)
        assert np.allclose(est[:, 3 + axis], ref[:, 1], atol=1e-9)


def velocity_error_std(
    times: np.ndarray, gains: list[np.ndarray], r: float, var_v0: float
) -> np.ndarray:
    """Exact error-covariance recursion of the filter on a noise-free-dynamics track.

    The truth moves at constant velocity (no process noise), the fixes carry
    white noise of variance r; with the filter's gains K the error obeys
    e+ = (I - K H) F e - K n, so C+ = A F C F^T A^T + r K K^T.
    """
    c = np.diag([r, var_v0])
    out = [math.sqrt(c[1, 1])]
    h = np.array([[1.0, 0.0]])
    for k in range(1, len(times)):
        dt = times[k] - times[k - 1]
        f = np.array([[1.0, dt], [0.0, 1.0]])
        a = np.eye(2) - np.outer(gains[k], h)
        c = a @ f @ c @ f.T @ a.T + r * np.outer(gains[k], gains[k])
        out.append(math.sqrt(c[1, 1]))
    return np.array(out)


def run_cv_track(accel_noise: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    g = np.random.default_rng(seed)
    times = jittered_times(3000, 150.0, seed + 1)
    v_true = np.array([0.7, -0.3, 0.2])
    truth = np.array([0.1, 0.2, 1.0]) + np.outer(times, v_true)
    z = truth + g.normal(0, SIGMA_P, truth.shape)
    kf = ConstantVelocityKF(accel_noise, SIGMA_P, 1.0)
    kf.reset(times[0], list(z[0]))
    vel, pos = [list(kf.v)], [list(kf.p)]
    for t, zk in zip(times[1:], z[1:], strict=True):
        kf.step(t, list(zk))
        vel.append(list(kf.v))
        pos.append(list(kf.p))
    return times, np.array(vel) - v_true, np.array(pos) - truth, kf.velocity_std()


def test_velocity_converges_with_rms_error_predicted_by_the_noise() -> None:
    for accel_noise in (8.0, 1.0, 0.3):
        times, v_err, p_err, filter_v_std = run_cv_track(accel_noise, seed=20)
        _, gains = matrix_kf_run(times, np.zeros(times.size), accel_noise**2, SIGMA_P**2, 1.0)
        predicted = velocity_error_std(times, gains, SIGMA_P**2, 1.0)
        steady = slice(1000, None)
        rms = math.sqrt(np.mean(v_err[steady] ** 2))
        expected = math.sqrt(np.mean(predicted[steady] ** 2))
        assert 0.8 * expected < rms < 1.2 * expected, (accel_noise, rms, expected)
        # the filter's own covariance is conservative: it assumes manoeuvres the truth lacks
        assert filter_v_std >= 0.9 * expected
        # a constant-velocity model tracks a ramp without bias
        bias = np.abs(p_err[steady].mean(axis=0))
        assert np.all(bias < 5 * SIGMA_P / math.sqrt(p_err[steady].shape[0] / 50))
        # and its velocity error falls well below the naive finite-difference noise
        naive = math.sqrt(2) * SIGMA_P * 150.0
        assert rms < naive


def steady_gain(accel_noise: float, dt: float) -> np.ndarray:
    """Steady-state Kalman gain of the per-axis model, by iterating the Riccati equation."""
    q, r = accel_noise**2, SIGMA_P**2
    f = np.array([[1.0, dt], [0.0, 1.0]])
    qm = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    p = np.eye(2)
    for _ in range(5000):
        pm = f @ p @ f.T + qm
        k = pm[:, 0] / (pm[0, 0] + r)
        p = pm - np.outer(k, pm[0, :])
    return k


def test_step_response_lag_matches_closed_loop_theory() -> None:
    dt, step = 1 / 150, 0.05
    for accel_noise in (8.0, 1.0):
        kf = ConstantVelocityKF(accel_noise, SIGMA_P, 1.0)
        kf.reset(0.0, [0.0, 0.0, 0.0])
        n = 0
        for n in range(1, 3000):
            kf.step(n * dt, [0.0, 0.0, 0.0])
        k = steady_gain(accel_noise, dt)
        a = (np.eye(2) - np.outer(k, [1.0, 0.0])) @ np.array([[1.0, dt], [0.0, 1.0]])
        err = np.array([-step, 0.0])
        lag = None
        for i in range(1, 400):
            kf.step((n + i) * dt, [step, 0.0, 0.0])
            err = a @ err
            assert abs((kf.p[0] - step) - err[0]) < 1e-9
            if lag is None and abs(kf.p[0] - step) < 0.1 * step:
                lag = i * dt
        eig = max(abs(np.linalg.eigvals(a)))
        assert lag is not None
        # within 90 % once the slowest closed-loop mode (plus the first-step transient) decays
        assert lag <= dt * (1 + math.ceil(math.log(0.1) / math.log(eig)) + 2)
        assert abs(kf.v[0]) < 1e-6


def test_default_noise_settles_a_step_within_a_tenth_of_a_second() -> None:
    dt = 1 / 150
    kf = ConstantVelocityKF(8.0, SIGMA_P, 1.0)
    kf.reset(0.0, [0.0, 0.0, 0.0])
    for n in range(1, 300):
        kf.step(n * dt, [0.0, 0.0, 0.0])
    for i in range(1, 16):
        kf.step((299 + i) * dt, [0.05, 0.0, 0.0])
    assert abs(kf.p[0] - 0.05) < 0.01 * 0.05


def test_prediction_does_not_mutate_and_backwards_time_is_a_zero_step() -> None:
    kf = ConstantVelocityKF(2.0, SIGMA_P, 1.0)
    kf.reset(0.0, [0.0, 0.0, 0.0])
    for n in range(1, 100):
        kf.step(n / 100, [n / 100, 0.0, 0.0])
    before = (kf.t, list(kf.p), list(kf.v), kf.P00, kf.P01, kf.P11)
    ahead = kf.predicted_position(kf.t + 0.5)
    assert abs(ahead[0] - (kf.p[0] + 0.5 * kf.v[0])) < 1e-12
    assert (kf.t, list(kf.p), list(kf.v), kf.P00, kf.P01, kf.P11) == before
    kf.predict(kf.t - 0.2)
    assert (kf.t, list(kf.p), list(kf.v), kf.P00, kf.P01, kf.P11) == before
    p00 = kf.P00
    kf.predict(kf.t + 0.1)
    assert p00 < kf.P00 and kf.t == before[0] + 0.1


def test_float_forms_equal_the_sequence_forms_exactly() -> None:
    """``predict_accel``/``update_xyz``/``predicted_position_accel`` are the tick's forms of
    ``predict``/``update``/``predicted_position``: the same arithmetic, bit for bit."""
    rng = np.random.default_rng(3)
    a, b = ConstantVelocityKF(0.5, 0.001, 0.1), ConstantVelocityKF(0.5, 0.001, 0.1)
    a.reset(0.0, [0.1, 0.2, 0.3])
    b.reset(0.0, [0.1, 0.2, 0.3])
    t = 0.0
    for _ in range(200):
        t += float(rng.uniform(0.002, 0.01))
        acc = rng.normal(0.0, 2.0, 3).tolist()
        z = rng.normal(0.0, 0.5, 3).tolist()
        assert a.predicted_position(t, acc) == b.predicted_position_accel(t, *acc)
        a.predict(t, acc)
        b.predict_accel(t, *acc)
        a.update(z)
        b.update_xyz(*z)
        assert (a.p, a.v, a.P00, a.P01, a.P11) == (b.p, b.v, b.P00, b.P01, b.P11)
