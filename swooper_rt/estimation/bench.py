"""Micro-benchmark of the estimator's hot calls: ``python -m swooper_rt.estimation.bench``."""

from __future__ import annotations

import json
import time

import numpy as np

from swooper_rt.config import EstimationConfig
from swooper_rt.estimation.estimator import Estimator
from swooper_rt.samples import ImuSample, PoseSample

MOCAP_HZ = 150.0
CONTROL_HZ = 30.0


def _median_p99(samples_ns: list[int]) -> tuple[float, float]:
    a = np.asarray(samples_ns, dtype=float) / 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def bench(n: int = 30000, seed: int = 0) -> dict[str, float]:
    """Per-call times in microseconds (median and p99) of add_mocap, add_imu, estimate.

    Drives one estimator with a noisy 150 Hz hover-and-drift track, an IMU
    sample per pose and an estimate every fifth pose (the 30 Hz tick), timing
    each call with ``perf_counter_ns``. ``tick_us_*`` is one tick's worth of
    estimation work: five poses, five IMU samples and one estimate.
    """
    g = np.random.default_rng(seed)
    est = Estimator(EstimationConfig(), "drone", "box")
    q = np.array([0.9998, 0.01, -0.01, 0.01])
    q = q / np.linalg.norm(q)
    noise = g.normal(0.0, 0.002, (n, 3))
    poses = [
        PoseSample(
            "drone",
            k / MOCAP_HZ,
            100.0 + k / MOCAP_HZ,
            np.array([0.001 * k / MOCAP_HZ, 0.0, 1.0]) + noise[k],
            q,
        )
        for k in range(n)
    ]
    imus = [
        ImuSample(k / MOCAP_HZ, g.normal(0, 0.05, 3), np.array([0.0, 0.0, 9.81])) for k in range(n)
    ]
    per_tick = round(MOCAP_HZ / CONTROL_HZ)
    t_mocap, t_imu, t_est, t_tick = [], [], [], []
    clock = time.perf_counter_ns
    tick_ns = 0
    for k in range(n):
        a = clock()
        est.add_mocap(poses[k])
        b = clock()
        est.add_imu(imus[k])
        c = clock()
        t_mocap.append(b - a)
        t_imu.append(c - b)
        tick_ns += c - a
        if k % per_tick == per_tick - 1:
            a = clock()
            est.estimate(poses[k].t + 0.004)
            b = clock()
            t_est.append(b - a)
            t_tick.append(tick_ns + b - a)
            tick_ns = 0
    out: dict[str, float] = {}
    for name, samples in (
        ("add_mocap", t_mocap),
        ("add_imu", t_imu),
        ("estimate", t_est),
        ("tick", t_tick),
    ):
        med, p99 = _median_p99(samples)
        out[f"{name}_us_median"] = med
        out[f"{name}_us_p99"] = p99
    out["accepted_fraction"] = est.stats["drone.accepted"] / n
    return out


if __name__ == "__main__":
    print(json.dumps(bench(), indent=2))
