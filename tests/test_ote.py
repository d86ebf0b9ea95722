"""Online throttle estimation on synthetic flight data (FACTS 7)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from swooper_rt.config import OteConfig
from swooper_rt.control.ote import (
    GRAVITY,
    ThrottleEstimator,
    throttle_for_shape,
    thrust_shape,
)

CMD_HZ = 30.0
IMU_HZ = 100.0
TRUE_DELAY_S = 0.04


def true_gain_for_hover(cfg: OteConfig, hover_throttle: float) -> float:
    return GRAVITY / thrust_shape(hover_throttle, cfg.motor_idle, cfg.thrust_curve_quadratic)


def fly(
    est: ThrottleEstimator,
    t0: float,
    t1: float,
    k_true: Callable[[float], float],
    *,
    noise: float = 1.0,
    seed: int = 0,
    outlier_rate: float = 0.0,
    command: Callable[[float], float] | None = None,
) -> list[float]:
    """Simulate hover-ish flight: commands at 30 Hz, IMU at 100 Hz, 40 ms true delay.

    Commands come from the estimator itself (thrust 1 g plus a 1 m/s^2 dither),
    as the control tick would send them, unless ``command`` is given.
    Returns the estimator's gain after every IMU sample.
    """
    rng = np.random.default_rng(seed)
    rng_outliers = np.random.default_rng(seed + 1000)
    cfg = est.cfg
    sent: list[tuple[float, float]] = []
    events = sorted(
        [(t0 + i / CMD_HZ, 0) for i in range(int((t1 - t0) * CMD_HZ) + 1)]
        + [(t0 + 0.005 + i / IMU_HZ, 1) for i in range(int((t1 - t0) * IMU_HZ))]
    )
    gains = []
    for t, kind in events:
        if kind == 0:
            if command is None:
                u = est.throttle_for(GRAVITY + math.sin(2.0 * math.pi * 0.7 * t))
            else:
                u = command(t)
            sent.append((t, u))
            est.record_command(t, u)
            continue
        active = [u for tc, u in sent if tc <= t - TRUE_DELAY_S]
        if not active:
            continue
        h = thrust_shape(active[-1], cfg.motor_idle, cfg.thrust_curve_quadratic)
        a = k_true(t) * h + noise * rng.standard_normal()
        if outlier_rate and rng_outliers.random() < outlier_rate:
            a += rng_outliers.uniform(8.0, 25.0)  # one-signed: biases an ungated fit
        est.update(t, a, in_flight=True)
        gains.append(est.gain)
    return gains


# --------------------------------------------------------------------------- model


@pytest.mark.parametrize("q", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("idle", [0.0, 0.055, 0.2])
def test_shape_inverse(q: float, idle: float) -> None:
    for u in np.linspace(0.0, 1.0, 21):
        h = thrust_shape(u, idle, q)
        assert throttle_for_shape(h, idle, q) == pytest.approx(u, abs=1e-12)


def test_initial_gain_reproduces_configured_hover_throttle() -> None:
    cfg = OteConfig(hover_throttle=0.3, motor_idle=0.0, thrust_curve_quadratic=0.0)
    est = ThrottleEstimator(cfg)
    assert est.gain == pytest.approx(GRAVITY / 0.3)
    assert est.hover_throttle == pytest.approx(0.3)
    assert est.throttle_for(2 * GRAVITY) == pytest.approx(0.6)
    assert est.throttle_for(100.0) == 1.0
    assert est.throttle_for(-5.0) == 0.0
    assert not est.valid


def test_quadratic_model_throttle_by_hand() -> None:
    cfg = OteConfig(hover_throttle=0.5, motor_idle=0.0, thrust_curve_quadratic=1.0)
    est = ThrottleEstimator(cfg)
    assert est.gain == pytest.approx(4 * GRAVITY)
    # a = 4g u^2: a = g -> 0.5, a = 2g -> sqrt(0.5)
    assert est.throttle_for(2 * GRAVITY) == pytest.approx(math.sqrt(0.5))
    assert est.thrust_for(1.0) == pytest.approx(4 * GRAVITY)


# --------------------------------------------------------------------------- convergence, tracking


@pytest.mark.parametrize("q", [0.0, 1.0])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_converges_within_two_seconds_of_hover(q: float, seed: int) -> None:
    cfg = OteConfig(hover_throttle=0.30, thrust_curve_quadratic=q)
    est = ThrottleEstimator(cfg)
    k_true = true_gain_for_hover(cfg, 0.36)  # config hover throttle 17% low
    assert abs(est.gain / k_true - 1.0) > 0.1
    fly(est, 0.0, 2.0, lambda t: k_true, seed=seed)
    assert abs(est.gain / k_true - 1.0) < 0.02
    assert est.valid
    assert est.hover_throttle == pytest.approx(0.36, abs=0.01)


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_tracks_minus_15_percent_step_within_three_seconds(seed: int) -> None:
    cfg = OteConfig()
    est = ThrottleEstimator(cfg)
    k1 = true_gain_for_hover(cfg, 0.32)

    def k_true(t: float) -> float:
        return k1 if t < 5.0 else 0.85 * k1  # a 90 g object on a 598 g drone

    fly(est, 0.0, 5.0, k_true, seed=seed)
    assert abs(est.gain / k1 - 1.0) < 0.02
    fly(est, 5.0, 8.0, k_true, seed=seed + 100)
    assert abs(est.gain / (0.85 * k1) - 1.0) < 0.02
    assert est.counters["outlier"] == 0


def test_rejects_outliers() -> None:
    cfg = OteConfig()
    k_true = true_gain_for_hover(cfg, 0.33)

    def run(gate: float, outlier_rate: float) -> tuple[ThrottleEstimator, float]:
        est = ThrottleEstimator(dataclasses.replace(cfg, outlier_mps2=gate))
        gains = np.asarray(fly(est, 0.0, 6.0, lambda t: k_true, seed=7, outlier_rate=outlier_rate))
        return est, float(np.sqrt(np.mean((gains[300:] / k_true - 1.0) ** 2)))

    _, rms_clean = run(cfg.outlier_mps2, 0.0)
    gated, rms_gated = run(cfg.outlier_mps2, 0.05)
    _, rms_ungated = run(1000.0, 0.05)
    assert gated.counters["outlier"] > 10
    assert gated.counters["recoveries"] == 0
    assert abs(gated.gain / k_true - 1.0) < 0.02
    assert rms_gated < 1.2 * rms_clean  # 5% spikes of 8..25 m/s^2 cost (almost) nothing
    assert rms_ungated > 3 * rms_gated  # the same spikes, ungated, bias the fit


def test_recovers_when_the_prior_is_far_off() -> None:
    cfg = OteConfig(hover_throttle=0.30)
    est = ThrottleEstimator(cfg)
    k_true = true_gain_for_hover(cfg, 0.18)  # innovation ~ 0.5 g, beyond the outlier gate
    assert abs(k_true * thrust_shape(0.3, cfg.motor_idle, 0.0) - GRAVITY) > cfg.outlier_mps2
    fly(est, 0.0, 3.0, lambda t: k_true, seed=8, noise=0.2)
    assert est.counters["outlier"] > 10
    assert est.counters["recoveries"] >= 1
    assert abs(est.gain / k_true - 1.0) < 0.02


@pytest.mark.parametrize("factor", [3.0, 0.3])
def test_stays_bounded_and_reports_invalid(factor: float) -> None:
    cfg = OteConfig()
    est = ThrottleEstimator(cfg)
    k_true = factor * est.gain0
    gains = fly(est, 0.0, 5.0, lambda t: k_true, seed=9)
    assert min(gains) >= est.gain_min - 1e-12
    assert max(gains) <= est.gain_max + 1e-12
    assert est.gain in (pytest.approx(est.gain_min), pytest.approx(est.gain_max))
    assert not est.valid
    assert est.state()["saturated"]


def test_delay_alignment_pairs_the_right_command() -> None:
    def square(t: float) -> float:
        return 0.25 if int(t / 0.1) % 2 == 0 else 0.45

    results = {}
    for delay in (TRUE_DELAY_S, 0.0):
        cfg = OteConfig(hover_throttle=0.35, delay_s=delay, outlier_mps2=100.0)
        est = ThrottleEstimator(cfg)
        k_true = 0.95 * est.gain0
        fly(est, 0.0, 3.0, lambda t, k=k_true: k, noise=0.0, command=square)
        results[delay] = abs(est.gain / k_true - 1.0)
    assert results[TRUE_DELAY_S] < 1e-3
    assert results[0.0] > 2e-2


# --------------------------------------------------------------------------- gating and bad input


def primed() -> ThrottleEstimator:
    est = ThrottleEstimator(OteConfig())
    est.record_command(0.0, 0.3)
    return est


def test_not_updated_on_the_ground() -> None:
    est = primed()
    g0 = est.gain
    assert not est.update(0.1, 3.0, in_flight=False)
    assert est.gain == g0
    assert est.counters["not_in_flight"] == 1


def test_not_updated_at_low_throttle_or_without_a_command() -> None:
    est = ThrottleEstimator(OteConfig(min_throttle_update=0.1))
    assert not est.update(0.1, 9.0, in_flight=True)
    assert est.counters["no_command"] == 1
    est.record_command(1.0, 0.05)
    assert not est.update(1.1, 1.0, in_flight=True)
    assert est.counters["low_throttle"] == 1
    est.record_command(2.0, 0.3)
    assert not est.update(5.0, 9.0, in_flight=True)  # command 3 s old: stale
    assert est.counters["no_command"] == 2
    assert est.update(2.1, 9.5, in_flight=True)


def test_bad_input_is_counted_and_dropped() -> None:
    est = primed()
    g0 = est.gain
    assert not est.update(0.1, math.nan, in_flight=True)
    assert not est.update(math.inf, 9.8, in_flight=True)
    est.record_command(-1.0, 0.5)  # time going backwards
    est.record_command(0.2, math.nan)
    assert est.counters["bad_input"] == 4
    assert est.gain == g0
    assert est.command_at(0.1) == 0.3
    with pytest.raises(ValueError, match="finite"):
        est.throttle_for(math.nan)


def test_state_is_a_plain_telemetry_dict() -> None:
    est = primed()
    est.update(0.1, 9.9, in_flight=True)
    s = est.state()
    assert s["accepted"] == 1
    assert s["gain"] == est.gain and s["hover_throttle"] == est.hover_throttle
    assert all(isinstance(v, int | float | bool) for v in s.values() if v is not None)


def test_reset_returns_to_the_prior() -> None:
    cfg = OteConfig()
    est = ThrottleEstimator(cfg)
    fly(est, 0.0, 2.0, lambda t: 0.9 * est.gain0, seed=10)
    assert est.gain != pytest.approx(est.gain0, rel=1e-3)
    est.reset()
    assert est.gain == est.gain0 and not est.valid
    assert dataclasses.asdict(cfg) == dataclasses.asdict(est.cfg)
