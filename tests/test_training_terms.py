"""Batched contract vs single-sample, reward terms on hand-computed cases, yaw curriculum."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from swooper_rt.control.contract import (
    ActionScaling,
    build_observation,
    build_observation_batch,
    decode_action,
    decode_action_batch,
)
from swooper_rt.rotations import euler_zyx_to_quat, quat_to_euler_zyx
from swooper_rt.samples import StateEstimate
from swooper_rt.training.config import CurriculumConfig, RewardConfig
from swooper_rt.training.curriculum import YawCurriculum
from swooper_rt.training.dynamics import (
    euler_zyx_batch,
    rotmat_batch,
    rotmat_from_euler_batch,
)
from swooper_rt.training.rewards import (
    fly_reward,
    grasp_speed_reward,
    gripper_reward,
    phase_reward,
    swoop_velocity_reward,
)

W = RewardConfig()


def _est(p, v, e, w) -> StateEstimate:
    q = euler_zyx_to_quat(*e)
    z = np.zeros(3)
    return StateEstimate(0.0, p, v, q, np.asarray(e), w, z, 0.0, 0.0, 150.0, True)


def test_observation_batch_equals_single() -> None:
    rng = np.random.default_rng(1)
    n = 50
    p, v, w = (rng.normal(size=(n, 3)) for _ in range(3))
    e = rng.uniform(-3.1, 3.1, (n, 3)) * [0.4, 0.4, 1.0]
    pd, yd, prev = rng.normal(size=(n, 3)), rng.uniform(-4, 4, n), rng.uniform(-1, 1, (n, 5))
    got = build_observation_batch(p, e, v, w, pd, yd, prev)
    for i in range(n):
        est = _est(p[i], v[i], e[i], w[i])
        ref = build_observation(est, pd[i], float(yd[i]), prev[i])
        np.testing.assert_allclose(got[i], ref, atol=1e-12)


def test_decode_batch_equals_single() -> None:
    s = ActionScaling(9.0, 8.0, (5.0, 4.0, 3.0))
    a = np.random.default_rng(2).uniform(-1, 1, (20, 5))
    thrust, rates, grip = decode_action_batch(a, s)
    for i in range(20):
        ref = decode_action(a[i], s)
        assert thrust[i] == pytest.approx(ref.thrust)
        np.testing.assert_allclose(rates[i], ref.rates)
        assert grip[i] == pytest.approx(ref.gripper)


def test_euler_and_rotation_helpers_match_the_runtime() -> None:
    rng = np.random.default_rng(3)
    e = rng.uniform(-1.0, 1.0, (30, 3)) * [1.0, 1.0, 3.0]
    q = np.array([euler_zyx_to_quat(*x) for x in e])
    np.testing.assert_allclose(rotmat_batch(q), rotmat_from_euler_batch(e), atol=1e-12)
    back = euler_zyx_batch(rotmat_batch(q))
    np.testing.assert_allclose(back, [quat_to_euler_zyx(x) for x in q], atol=1e-9)


def test_fly_reward_hand_computed() -> None:
    pos_err = np.array([[3.0, 4.0, 0.0]])  # |.| = 5
    yaw_err = np.array([2.0])
    omega = np.array([[1.0, 2.0, 0.0]])  # |.|^2 = 5
    a = np.array([[0.5, 0.0, 0.0, 0.0, 1.0]])
    prev = np.array([[0.2, 0.4, 0.0, 0.0, -1.0]])  # CTBR diff (0.3, -0.4): 0.5; gripper ignored
    expected = -1.0 * 5 + (1 - math.exp(0.1 * 4.0)) - 0.1 * 5 - 0.4 * 0.5
    assert fly_reward(pos_err, yaw_err, omega, a, prev, W)[0] == pytest.approx(expected)


def test_fly_reward_wraps_yaw_and_is_zero_on_target() -> None:
    z = np.zeros((1, 3))
    a = np.zeros((1, 5))
    assert fly_reward(z, np.array([2 * math.pi]), z, a, a, W)[0] == pytest.approx(0.0, abs=1e-12)
    worse = fly_reward(z, np.array([1.0]), z, a, a, W)[0]
    assert worse == pytest.approx(1 - math.exp(0.1))


def test_precision_term_hand_computed() -> None:
    wp = dataclasses.replace(W, precision_w=2.0, precision_sigma_m=0.1)
    z = np.zeros((1, 3))
    a = np.zeros((1, 5))
    off = np.array([[0.06, 0.08, 0.0]])  # |.| = 0.1 m = sigma
    # on target: the full bonus; at sigma: -l1 * 0.1 + 2 exp(-1)
    assert fly_reward(z, np.zeros(1), z, a, a, wp)[0] == pytest.approx(2.0)
    got = fly_reward(off, np.zeros(1), z, a, a, wp)[0]
    assert got == pytest.approx(-0.1 + 2.0 * math.exp(-1.0))
    # off by default: the paper's r_fly unchanged
    assert fly_reward(off, np.zeros(1), z, a, a, W)[0] == pytest.approx(-0.1)


def test_yaw_precision_term_hand_computed() -> None:
    wy = dataclasses.replace(W, yaw_precision_w=1.5, yaw_precision_sigma_deg=20.0)
    z = np.zeros((1, 3))
    a = np.zeros((1, 5))
    assert fly_reward(z, np.zeros(1), z, a, a, wy)[0] == pytest.approx(1.5)
    e = math.radians(20.0)  # one sigma, also wrapped from e + 2 pi
    expected = (1.0 - math.exp(0.1 * e * e)) + 1.5 * math.exp(-1.0)
    assert fly_reward(z, np.array([e + 2 * math.pi]), z, a, a, wy)[0] == pytest.approx(expected)


def test_phase_rewards_are_powers_of_l5() -> None:
    hit = np.array([True, False])
    assert list(phase_reward(hit, 1, W)) == [10.0, 0.0]
    assert phase_reward(hit, 2, W)[0] == 100.0
    assert phase_reward(hit, 3, W)[0] == 1000.0
    ablation = dataclasses.replace(W, phase_rewards=False)  # the r_phase ablation
    assert list(phase_reward(hit, 1, ablation)) == [0.0, 0.0]
    assert phase_reward(hit, 3, ablation).shape == (2,)


def test_grasp_speed_reward_hand_computed() -> None:
    w = dataclasses.replace(W, grasp_speed_w=100.0, grasp_speed_cap_mps=1.5)
    now = np.array([True, True, False, True])
    speed = np.array([0.8, 2.0, 1.0, np.nan])
    # paid on the grasp step only, capped at 1.5 m/s; a grasp without a speed pays nothing
    np.testing.assert_allclose(grasp_speed_reward(now, speed, w), [80.0, 150.0, 0.0, 0.0])
    assert not grasp_speed_reward(now, speed, W).any()  # weight 0 (the default): off


def test_swoop_velocity_reward_hand_computed() -> None:
    w = dataclasses.replace(W, swoop_speed_mps=1.2, swoop_w=2.0)
    to_grasp = np.array([[0.6, 0.0, 0.0], [0.0, 0.3, 0.4], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    v = np.array([[1.2, 0.0, 0.0], [0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [-1.2, 0.0, 0.0]])
    # on the reference (1.2 m/s at the grasp point): 0; hovering: the full cost; half the
    # speed: half; flying away: capped at the full cost
    r = swoop_velocity_reward(to_grasp, v, np.ones(4, dtype=bool), w)
    np.testing.assert_allclose(r, [0.0, -2.0, -1.0, -2.0])
    off = swoop_velocity_reward(to_grasp, v, np.array([True, False, True, True]), w)
    assert off[1] == 0.0, "nothing once the grasp is detected"
    assert not swoop_velocity_reward(to_grasp, v, np.ones(4, dtype=bool), W).any()  # off


def test_gripper_reward_hand_computed() -> None:
    g = np.array([1.0, 1.0, -1.0, -0.5])
    prev = np.array([1.0, 1.0, -1.0, 0.5])
    done = np.array([False, True, True, True])
    r = gripper_reward(g, prev, done, W)
    # open before approach done: +2; open after: -2; closed after: +2; -0.5 after, moved 1.0
    np.testing.assert_allclose(r, [2.0, -2.0, 2.0, 4 * -0.5 * -0.5 - 5.0 * 1.0])
    opening_only = dataclasses.replace(W, instruction_penalty_only=True, close_instruction=False)
    r = gripper_reward(np.array([1.0, -1.0, 1.0, -1.0]), np.array([1.0, -1.0, 1.0, 1.0]),
                       np.array([False, False, True, True]), opening_only)  # fmt: skip
    # before the gate: open costs 0, closed -4; after it only the smoothness term is left
    np.testing.assert_allclose(r, [0.0, -4.0, 0.0, -5.0 * 2.0])


def test_yaw_curriculum_widens_only_on_reliable_windows() -> None:
    c = YawCurriculum(CurriculumConfig(start_deg=0, step_deg=20, max_deg=50, window=4,
                                       threshold=0.75))  # fmt: skip
    assert c.range_deg == 0
    for tracked in (True, True, False, False):  # 50 %: stays
        c.record(tracked)
    assert c.range_deg == 0
    assert [c.record(t) for t in (True, True, True, False)] == [False, False, False, True]
    assert c.range_deg == 20
    for _ in range(8):
        c.record(True)
    assert c.range_deg == 50 and c.at_max  # clamped at max_deg
    for _ in range(4):
        assert not c.record(True)
    assert c.widenings == 3
