"""Estimator: gates and their counters, re-initialisation, ages, rates, omega, object pose."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from swooper_rt.config import EstimationConfig
from swooper_rt.estimation.estimator import Estimator
from swooper_rt.rotations import euler_zyx_to_quat, quat_integrate_body_rates
from swooper_rt.samples import ImuSample, PoseSample

DT = 1 / 150
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def pose(t: float, p, q=LEVEL, body: str = "drone", ts: float | None = None) -> PoseSample:
    return PoseSample(
        body, t, t + 1000.0 if ts is None else ts, np.asarray(p, float), np.asarray(q, float)
    )


def imu(t: float, gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 9.81)) -> ImuSample:
    return ImuSample(t, np.asarray(gyro, float), np.asarray(accel, float))


def hovering(n: int = 150, cfg: EstimationConfig | None = None, at=(0.0, 0.0, 1.0)) -> Estimator:
    est = Estimator(cfg or EstimationConfig(), "drone", "box")
    for k in range(n):
        assert est.add_mocap(pose(k * DT, at))
    return est


def rejected(est: Estimator, source: str = "drone") -> dict[str, int]:
    prefix = f"{source}.rejected."
    return {k[len(prefix) :]: v for k, v in est.stats.items() if k.startswith(prefix) and v}


def test_clean_track_is_all_accepted_and_velocity_follows_truth() -> None:
    est = Estimator(EstimationConfig(), "drone", "box")
    g = np.random.default_rng(0)
    v = np.array([0.5, -0.2, 0.1])
    for k in range(600):
        t = k * DT
        assert est.add_mocap(pose(t, [0, 0, 1] + v * t + g.normal(0, 0.002, 3)))
        assert est.add_imu(imu(t))
    s = est.estimate(600 * DT)
    assert est.stats["drone.accepted"] == 600 and est.stats["imu.accepted"] == 600
    assert rejected(est) == {} and rejected(est, "imu") == {}
    assert np.linalg.norm(s.velocity - v) < 0.15
    assert np.linalg.norm(s.position - ([0, 0, 1] + v * 600 * DT)) < 0.01
    assert s.valid


@pytest.mark.parametrize(
    ("position", "quaternion", "reason"),
    [
        ([0.0, math.nan, 1.0], LEVEL, "non_finite"),
        ([0.0, 0.0, math.inf], LEVEL, "non_finite"),
        ([0.0, 0.0, 1.0], [math.nan, 0, 0, 0], "non_finite"),
        ([0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], "zero_quaternion"),
        ([0.0, 0.0, 1.0], [1.05, 0.0, 0.0, 0.0], "non_unit_quaternion"),
        ([0.0, 0.0], LEVEL, "malformed"),
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], "malformed"),
        (["a", 0.0, 1.0], LEVEL, "malformed"),
    ],
)
def test_static_gates_reject_and_count(position, quaternion, reason) -> None:
    est = hovering(10)
    sample = PoseSample(
        "drone",
        10 * DT,
        10 * DT + 1000,
        np.asarray(position, dtype=object),
        np.asarray(quaternion, dtype=object),
    )
    assert not est.add_mocap(sample)
    assert rejected(est) == {reason: 1}
    assert est.add_mocap(pose(11 * DT, [0, 0, 1]))


def test_nearly_unit_quaternion_is_normalised_and_sign_canonical() -> None:
    est = hovering(10)
    q = -1.005 * np.array(euler_zyx_to_quat(0.1, 0.2, 0.3))
    assert est.add_mocap(pose(10 * DT, [0, 0, 1], q))
    s = est.estimate(10 * DT)
    assert abs(np.linalg.norm(s.quaternion) - 1) < 1e-12 and s.quaternion[0] > 0
    assert np.allclose(s.euler, [0.1, 0.2, 0.3], atol=1e-9)


def test_duplicate_and_out_of_order_source_times_are_rejected() -> None:
    est = hovering(10)
    last_ts = 9 * DT + 1000
    assert not est.add_mocap(pose(10 * DT, [0, 0, 1], ts=last_ts))
    assert not est.add_mocap(pose(10 * DT, [0, 0, 1], ts=last_ts - 0.5))
    assert rejected(est) == {"duplicate": 1, "out_of_order": 1}
    assert est.add_mocap(pose(10 * DT, [0, 0, 1], ts=last_ts + DT))


def test_single_spike_is_rejected_as_jump_and_tracking_continues() -> None:
    est = hovering(50)
    assert not est.add_mocap(pose(50 * DT, [0.5, 0, 1]))
    assert rejected(est) == {"position_jump": 1}
    assert est.add_mocap(pose(51 * DT, [0.0, 0, 1]))
    assert np.linalg.norm(np.subtract(est.estimate(51 * DT).position, [0, 0, 1])) < 1e-3


def test_implied_speed_gate_catches_sub_jump_teleport() -> None:
    est = hovering(50)
    # 0.1 m in one 150 Hz frame: inside the 0.25 m jump gate but 15 m/s > 8 m/s
    assert not est.add_mocap(pose(50 * DT, [0.1, 0, 1]))
    assert rejected(est) == {"speed": 1}
    # 2 cm in a frame is 3 m/s: plausible, accepted
    assert est.add_mocap(pose(51 * DT, [0.02, 0, 1]))


def test_consistent_new_position_reinitialises_after_n_rejections() -> None:
    cfg = EstimationConfig()
    est = hovering(50, cfg)
    n = cfg.reinit_after_rejections
    results = [est.add_mocap(pose((50 + i) * DT, [1.0, 0, 1])) for i in range(n)]
    assert results == [False] * (n - 1) + [True]
    assert est.stats["drone.reinit"] == 1
    assert rejected(est) == {"position_jump": n - 1}
    s = est.estimate((50 + n) * DT)
    assert np.allclose(s.position, [1, 0, 1], atol=1e-6)
    assert np.allclose(s.velocity, 0.0)
    assert est.add_mocap(pose((50 + n) * DT, [1.0, 0, 1]))


def test_inconsistent_glitches_never_reinitialise() -> None:
    est = hovering(50)
    g = np.random.default_rng(3)
    for i in range(100):
        far = [0, 0, 1] + g.choice([-1.0, 1.0], 3) * g.uniform(0.5, 2.0, 3)
        assert not est.add_mocap(pose((50 + i) * DT, far))
    assert est.stats["drone.reinit"] == 0
    assert est.add_mocap(pose(150 * DT, [0, 0, 1]))


def test_mocap_time_base_restart_recovers() -> None:
    cfg = EstimationConfig()
    est = hovering(50, cfg)
    n = cfg.reinit_after_rejections
    results = [est.add_mocap(pose((50 + i) * DT, [0, 0, 1], ts=i * DT)) for i in range(n)]
    assert results[-1] and not any(results[:-1])
    assert rejected(est) == {"out_of_order": n - 1} and est.stats["drone.reinit"] == 1
    assert est.add_mocap(pose((50 + n) * DT, [0, 0, 1], ts=n * DT))


def test_first_pose_after_a_gap_reinitialises_without_jump_gate() -> None:
    cfg = EstimationConfig()
    est = hovering(50, cfg)
    t = 49 * DT + cfg.mocap_timeout_s + 0.05
    assert est.add_mocap(pose(t, [2.0, 0, 1]))
    assert est.stats["drone.reinit_after_gap"] == 1
    assert np.allclose(est.estimate(t).position, [2, 0, 1])


def test_unknown_body_is_counted_not_used() -> None:
    est = hovering(5)
    assert not est.add_mocap(pose(5 * DT, [3, 3, 3], body="ghost"))
    assert est.stats["unknown_body"] == 1
    assert est.object_estimate(5 * DT).valid is False


def test_imu_gates() -> None:
    est = Estimator(EstimationConfig(), "drone", "box")
    assert est.add_imu(imu(0.0, (0.1, 0.2, 0.3)))
    assert not est.add_imu(imu(0.01, (math.nan, 0, 0)))
    assert not est.add_imu(imu(0.01, (0, 0, 0), (0, math.inf, 0)))
    assert not est.add_imu(imu(0.01, (0, 100.0, 0)))
    assert not est.add_imu(imu(0.01, (0, 0, 0), (0, 0, -1000.0)))
    assert not est.add_imu(imu(-0.01))
    assert not est.add_imu(ImuSample(0.01, np.zeros(2), np.zeros(3)))
    assert rejected(est, "imu") == {
        "non_finite": 2,
        "gyro_range": 1,
        "accel_range": 1,
        "out_of_order": 1,
        "malformed": 1,
    }
    assert est.add_imu(imu(0.0, (0.4, 0.5, 0.6)))
    assert np.allclose(est.estimate(0.0).omega, [0.4, 0.5, 0.6])


def test_ages_freshness_and_validity() -> None:
    cfg = EstimationConfig()
    est = Estimator(cfg, "drone", "box")
    s = est.estimate(1.0)
    assert not s.valid and s.mocap_age == math.inf and s.imu_age == math.inf
    assert np.allclose(s.quaternion, LEVEL) and np.all(np.isfinite(s.position))
    est.add_mocap(pose(1.0, [0, 0, 1]))
    est.add_imu(imu(1.01))
    s = est.estimate(1.03)
    assert s.valid and s.mocap_age == pytest.approx(0.03) and s.imu_age == pytest.approx(0.02)
    late = est.estimate(1.0 + cfg.mocap_timeout_s + 0.01)
    assert not late.valid


def test_extrapolation_is_capped_at_the_mocap_timeout() -> None:
    cfg = EstimationConfig()
    est = Estimator(cfg, "drone", "box")
    for k in range(300):
        est.add_mocap(pose(k * DT, [k * DT, 0, 1]))
    t_last = 299 * DT
    near = est.estimate(t_last + 0.05).position[0]
    assert near == pytest.approx(t_last + 0.05, abs=0.01)
    far = est.estimate(t_last + 10.0).position[0]
    assert far == pytest.approx(t_last + cfg.mocap_timeout_s, abs=0.01)


def test_estimate_does_not_change_the_filter() -> None:
    a, b = hovering(30), hovering(30)
    for _ in range(3):
        a.estimate(30 * DT + 0.5)
    assert a.add_mocap(pose(30 * DT, [0.01, 0, 1])) == b.add_mocap(pose(30 * DT, [0.01, 0, 1]))
    sa, sb = a.estimate(31 * DT), b.estimate(31 * DT)
    assert np.array_equal(sa.position, sb.position) and np.array_equal(sa.velocity, sb.velocity)


def test_attitude_is_propagated_with_the_gyro_when_enabled() -> None:
    q0 = euler_zyx_to_quat(0.05, -0.1, 0.5)
    w = np.array([0.3, -0.2, 2.0])
    for enabled in (True, False):
        cfg = EstimationConfig(propagate_attitude_with_gyro=enabled)
        est = Estimator(cfg, "drone", "box")
        est.add_mocap(pose(1.0, [0, 0, 1], q0))
        est.add_imu(imu(1.0, w))
        s = est.estimate(1.02)
        expected = quat_integrate_body_rates(q0, w, 0.02) if enabled else q0
        assert np.allclose(s.quaternion, expected, atol=1e-12)
        assert np.allclose(s.omega, w)


def test_omega_falls_back_to_mocap_attitude_derivative() -> None:
    cfg = EstimationConfig()
    w = np.array([0.5, -1.0, 3.0])
    est = Estimator(cfg, "drone", "box")
    q = euler_zyx_to_quat(0.1, 0.1, 3.1)
    for k in range(20):
        est.add_mocap(pose(k * DT, [0, 0, 1], q))
        q = quat_integrate_body_rates(q, w, DT)
    assert np.allclose(est.estimate(20 * DT).omega, w, atol=1e-9)
    # a stale gyro gives way to the mocap derivative too
    est.add_imu(imu(0.0, (9.0, 9.0, 9.0)))
    assert np.allclose(est.estimate(20 * DT + cfg.imu_timeout_s).omega, w, atol=1e-9)
    assert np.allclose(est.estimate(0.05).omega, [9.0, 9.0, 9.0])


def test_mocap_rate_monitoring() -> None:
    cfg = EstimationConfig()
    for rate, ok in ((150.0, True), (50.0, False), (400.0, False), (100.0, True)):
        est = Estimator(cfg, "drone", "box")
        jitter = np.random.default_rng(int(rate)).uniform(-0.002, 0.002, int(2 * rate))
        for k in range(int(2 * rate)):
            ts = k / rate
            est.add_mocap(pose(ts + 0.003 + jitter[k], [0, 0, 1], ts=ts))
        t = 2.0 + 0.003
        assert est.mocap_rate(t) == pytest.approx(rate, rel=0.02)
        assert est.rate_ok(t) is ok
        assert est.estimate(t).mocap_rate_hz == est.mocap_rate(t)


def test_rate_falls_when_mocap_stops_and_rejections_do_not_count() -> None:
    cfg = EstimationConfig()
    est = hovering(150, cfg)
    t_last = 149 * DT
    assert est.rate_ok(t_last + DT)
    assert est.mocap_rate(t_last + 0.5) < cfg.mocap_rate_min_hz
    assert est.mocap_rate(t_last + cfg.rate_window_s + 0.01) == 0.0
    for k in range(150, 300):
        est.add_mocap(pose(k * DT, [0, 0, 1], ts=149 * DT + 1000))  # all duplicates
    assert est.mocap_rate(300 * DT) == 0.0 and not est.rate_ok(300 * DT)


def test_object_pose_yaw_tilt_and_age() -> None:
    cfg = EstimationConfig()
    est = Estimator(cfg, "drone", "box")
    assert not est.object_estimate(0.0).valid
    q = euler_zyx_to_quat(0.3, 0.4, 1.2)
    assert est.add_mocap(pose(1.0, [0.5, -0.2, 0.05], q, body="box"))
    o = est.object_estimate(1.1)
    assert o.valid and np.allclose(o.position, [0.5, -0.2, 0.05])
    assert o.yaw == pytest.approx(1.2) and o.age == pytest.approx(0.1)
    assert o.tilt == pytest.approx(math.acos(math.cos(0.3) * math.cos(0.4)))
    assert not est.object_estimate(1.0 + cfg.object_timeout_s + 0.01).valid
    assert est.stats["drone.accepted"] == 0 and not est.estimate(1.1).valid


def test_object_may_move_but_is_gated_for_form_and_order() -> None:
    est = Estimator(EstimationConfig(), "drone", "box")
    assert est.add_mocap(pose(1.0, [0.0, 0, 0], body="box"))
    assert est.add_mocap(pose(1.0 + DT, [1.0, 0, 0], body="box"))
    assert not est.add_mocap(pose(1.0 + DT, [1.0, 0, 0], body="box"))
    assert not est.add_mocap(pose(1.1, [math.nan, 0, 0], body="box"))
    assert rejected(est, "object") == {"duplicate": 1, "non_finite": 1}
    assert np.allclose(est.object_estimate(1.1).position, [1, 0, 0])


def test_stats_is_a_copy() -> None:
    est = hovering(3)
    est.stats["drone.accepted"] = -5
    assert est.stats["drone.accepted"] == 3


def test_gate_thresholds_come_from_config() -> None:
    cfg = dataclasses.replace(EstimationConfig(), max_position_jump_m=1.0, max_speed_mps=200.0)
    est = hovering(50, cfg)
    assert est.add_mocap(pose(50 * DT, [0.5, 0, 1]))


def test_plain_sequences_are_accepted_like_arrays() -> None:
    est = hovering(10)
    sample = PoseSample("drone", 10 * DT, 10 * DT + 1000, [0.0, 0.0, 1.0], (1.0, 0.0, 0.0, 0.0))  # type: ignore[arg-type]
    assert est.add_mocap(sample)
    assert est.add_imu(ImuSample(10 * DT, [0.0, 0.0, 0.2], [0.0, 0.0, 9.8]))  # type: ignore[arg-type]
    assert est.estimate(10 * DT).omega[2] == pytest.approx(0.2)


def test_object_time_base_restart_recovers() -> None:
    cfg = EstimationConfig()
    est = Estimator(cfg, "drone", "box")
    for k in range(10):
        assert est.add_mocap(pose(k * DT, [0.3, 0, 0], body="box", ts=500 + k * DT))
    n = cfg.reinit_after_rejections
    results = [
        est.add_mocap(pose((10 + i) * DT, [0.3, 0, 0], body="box", ts=i * DT)) for i in range(n)
    ]
    assert results == [False] * (n - 1) + [True]
    assert est.stats["object.reinit"] == 1
    assert rejected(est, "object") == {"out_of_order": n - 1}


def test_bench_runs_and_accepts_its_clean_track() -> None:
    from swooper_rt.estimation.bench import bench

    out = bench(n=200)
    assert out["accepted_fraction"] == 1.0
    assert all(v > 0 for k, v in out.items() if k.endswith(("_median", "_p99")))


def _fly_through_a_stall(cfg: EstimationConfig) -> tuple[Estimator, list[float]]:
    """Poses at 150 Hz of a drone flying 1.5 m/s along x, IMU at 150 Hz (level, 1 g), then
    a 150 ms stall of the receiver: the 22 poses and IMU samples queued meanwhile arrive
    within 1 ms (dated by arrival: receive time - latency), then the stream goes on."""
    est = Estimator(cfg, "drone", "box")
    latency, v = 0.005, 1.5
    speeds: list[float] = []
    k = 0

    def one(ts: float, t_recv: float) -> None:
        est.add_mocap(pose(t_recv - latency, [v * ts, 0.0, 1.0], ts=ts))
        assert est.add_imu(imu(t_recv))
        speeds.append(float(np.linalg.norm(est.estimate(t_recv).velocity)))

    for k in range(300):
        one(k * DT, k * DT + latency)
    stall_end = k * DT + 0.15
    for j in range(1, 23):
        one((k + j) * DT, stall_end + j * 5e-5)
    for j in range(23, 150):
        one((k + j) * DT, (k + j) * DT + latency)
    return est, speeds


def test_a_backlog_after_a_stall_is_dated_by_source_time_not_by_arrival() -> None:
    est, speeds = _fly_through_a_stall(EstimationConfig())
    assert max(abs(s - 1.5) for s in speeds[100:]) < 0.3
    assert est.stats["drone.late"] >= 20  # the queued poses, and only about them
    assert est.stats["drone.late"] <= 23
    assert rejected(est) == {} and est.estimate(2.9).valid


def test_without_the_redating_the_backlog_reads_as_tens_of_m_s() -> None:
    """The same stream with re-dating off (late_pose_s at its maximum): the failure the
    re-dating exists for (seen in a realtime HIL run: 91 m/s, then a geofence breach)."""
    est, speeds = _fly_through_a_stall(EstimationConfig(late_pose_s=1.0))
    assert max(speeds) > 10.0 and est.stats["drone.late"] == 0


def test_the_offset_follows_clock_drift_without_redating_on_time_poses() -> None:
    """The mocap clock running 50 ppm slow against the runtime's: every pose on time."""
    est = Estimator(EstimationConfig(), "drone", "box")
    for k in range(3000):
        ts = k * DT
        t_recv = ts * (1 + 5e-5) + 0.004 + (0.0008 if k % 7 == 0 else 0.0)  # plus jitter
        assert est.add_mocap(pose(t_recv, [0.0, 0.0, 1.0], ts=ts))
    assert est.stats["drone.late"] == 0
