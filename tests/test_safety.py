"""Safety: arming preconditions and the escalation ladder with decaying scores."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swooper_rt.config import EstimationConfig, SafetyConfig
from swooper_rt.control.safety import REACTIONS, Fault, Level, Supervisor, arming_check
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import euler_zyx_to_quat
from swooper_rt.samples import FcStatus, StateEstimate


def est(pos=(0, 0, 1.0), vel=(0, 0, 0), euler=(0, 0, 0), mocap_age=0.0, imu_age=0.0, valid=True):
    return StateEstimate(
        0.0,
        np.array(pos, float),
        np.array(vel, float),
        euler_zyx_to_quat(*euler),
        np.array(euler, float),
        np.zeros(3),
        np.array([0, 0, GRAVITY]),
        mocap_age,
        imu_age,
        150.0,
        valid,
    )


CFG = SafetyConfig()
ECFG = EstimationConfig()


def test_arming_ok_when_all_fresh_level_still() -> None:
    ok, why = arming_check(est(pos=(0, 0, 0)), CFG, ECFG, True, True, FcStatus(0, False))
    assert ok and why == []


def test_arming_refusals_are_named() -> None:
    cases = [
        (est(mocap_age=1.0), True, True, "mocap not fresh"),
        (est(imu_age=1.0), True, True, "IMU not fresh"),
        (est(), False, True, "policy self-test not passed"),
        (est(pos=(10, 0, 0)), True, True, "outside geofence"),
        (est(euler=(0.5, 0, 0)), True, True, "not level"),
        (est(vel=(0.5, 0, 0)), True, True, "not still"),
        (est(), True, False, "mocap rate"),
    ]
    for e, policy_ok, rate_ok, reason in cases:
        ok, why = arming_check(e, CFG, ECFG, policy_ok, rate_ok, None)
        assert not ok
        assert any(reason in w for w in why), (reason, why)


def test_battery_precondition() -> None:
    cfg = SafetyConfig(min_battery_v=13.0)
    ok, why = arming_check(est(), cfg, ECFG, True, True, FcStatus(0, False, battery_v=12.1))
    assert not ok and "battery" in why[0]


def test_hard_limits_escalate_at_once() -> None:
    sup = Supervisor(CFG, ECFG, 1 / 30)
    assert sup.assess(0.0, est(), True).level == Level.NOMINAL
    s = sup.assess(0.1, est(euler=(math.radians(70), 0, 0)), True)
    assert s.level == Level.HOLD and "tilt" in s.reasons[0]
    s = sup.assess(0.2, est(pos=(5, 0, 1)), True)
    assert s.level == Level.LAND and any("geofence" in t for t in s.transitions)
    # latched: good samples do not bring it back down
    assert sup.assess(0.3, est(), True).level == Level.LAND


def test_mocap_lost_goes_blind_and_stale_scores_decay() -> None:
    sup = Supervisor(CFG, ECFG, 1 / 30)
    # stale (above timeout, below lost) twice, then recover: score decays, no escalation
    sup.assess(0.0, est(mocap_age=0.15), True)
    sup.assess(0.033, est(mocap_age=0.18), True)
    assert sup.level == Level.NOMINAL and sup.score == pytest.approx(2.0 - 0.033)
    sup.assess(1.5, est(), True)
    assert sup.score < 1.0
    s = sup.assess(2.0, est(mocap_age=0.5), True)
    assert s.level == Level.BLIND_DESCENT


def test_repeated_soft_faults_escalate_without_reset() -> None:
    sup = Supervisor(CFG, ECFG, 1 / 30)
    t = 0.0
    # stale, good, stale, good...: a good sample does not reset the score
    for _ in range(4):
        sup.assess(t, est(mocap_age=0.15), True)
        t += 1 / 30
        sup.assess(t, est(), True)
        t += 1 / 30
    assert sup.level == Level.HOLD


def test_non_finite_action_and_kill() -> None:
    sup = Supervisor(CFG, ECFG, 1 / 30)
    assert sup.report(Fault.NONFINITE_ACTION, 0.0) == ["safety NOMINAL -> HOLD: non-finite action"]
    assert sup.level == Level.HOLD
    assert sup.kill(0.1, "operator kill") == ["safety HOLD -> DISARM: operator kill"]
    assert sup.level == Level.DISARM
    assert sup.report(Fault.NONFINITE_ACTION, 0.2) == []  # levels only go up in flight
    sup.reset()
    assert sup.level == Level.NOMINAL


def test_every_fault_has_a_reaction_and_faults_are_counted_by_kind() -> None:
    assert set(REACTIONS) == set(Fault)
    sup = Supervisor(CFG, ECFG, 1 / 30)
    s = sup.assess(0.0, est(mocap_age=0.5, euler=(1.2, 0.0, 0.0)), True)
    assert s.faults == [Fault.MOCAP_LOST]  # the attitude of a lost mocap is not judged
    s = sup.assess(0.1, est(euler=(1.2, 0.0, 0.0)), True)
    assert Fault.TILT in s.faults and any(r.startswith("tilt 69 deg") for r in s.reasons)
    sup.assess(0.2, est(euler=(1.1, 0.0, 0.0)), True)  # another tilt, other figures
    assert sup.counts[Fault.TILT] == 2 and sup.counts[Fault.MOCAP_LOST] == 1
    assert sum(sup.counts.values()) == 3


def test_scored_faults_escalate_one_rung_at_a_time() -> None:
    sup = Supervisor(SafetyConfig(escalate_score=2.0), ECFG, 1 / 30)
    assert REACTIONS[Fault.STEP_ERROR] is None
    assert sup.report(Fault.STEP_ERROR, 0.0) == []
    assert sup.report(Fault.STEP_ERROR, 0.0) == [
        "safety NOMINAL -> HOLD: escalation: control step error"
    ]
    sup.report(Fault.STEP_ERROR, 0.0)
    sup.report(Fault.STEP_ERROR, 0.0)
    assert sup.level == Level.LAND
    for _ in range(4):
        sup.report(Fault.STEP_ERROR, 0.0)
    assert sup.level == Level.LAND  # a score never escalates past LAND


def test_overrun_burst_counts() -> None:
    sup = Supervisor(SafetyConfig(overrun_burst=3, escalate_score=1.0), ECFG, 1 / 30)
    for k in range(3):
        s = sup.assess(k * 0.033, est(), True, overrun=True)
    assert s.level == Level.HOLD and any("overruns" in r for r in s.reasons)


def test_not_flying_ignores_flight_limits() -> None:
    sup = Supervisor(CFG, ECFG, 1 / 30)
    assert sup.assess(0.0, est(pos=(9, 9, 9), mocap_age=9), False).level == Level.NOMINAL


def test_mocap_back_steps_blind_descent_down_to_land() -> None:
    sup = Supervisor(CFG, ECFG, 1 / 30)
    assert sup.assess(0.0, est(mocap_age=0.5), True).level == Level.BLIND_DESCENT
    s = sup.assess(0.1, est(mocap_age=0.01), True)
    assert s.level == Level.LAND
    assert "mocap back" in s.transitions[0]
    # and never further down than LAND
    assert sup.assess(0.2, est(), True).level == Level.LAND
