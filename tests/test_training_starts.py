"""Stage-1 tracking judged over the last second of an episode, and stage-2 episodes that
start near the grasp point (``grasp.near_start_*``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from swooper_rt.control.contract import wrap_angle_batch
from swooper_rt.training.config import load_training_config
from swooper_rt.training.dynamics import euler_zyx_batch
from swooper_rt.training.env import SwoopVecEnv

HOVER = np.array([0.0, 0.0, 0.0, 0.0, 1.0])


def fly_env(track_fraction: float = 0.5) -> SwoopVecEnv:
    cfg = load_training_config()
    cfg = dataclasses.replace(
        cfg,
        randomization=dataclasses.replace(cfg.randomization, enabled=False),
        fly=dataclasses.replace(cfg.fly, episode_s=1.0),
        curriculum=dataclasses.replace(
            cfg.curriculum, track_s=0.5, track_fraction=track_fraction, window=3
        ),
    )
    return SwoopVecEnv(cfg, "fly", n_envs=3, seed=0)


def run_episode(env: SwoopVecEnv, near: np.ndarray) -> list[dict]:
    """Hover episode; drone i's target is on it at step k when ``near[i, k]``, else 1 m off."""
    env.reset()
    for k in range(near.shape[1]):
        env.p_des[:] = env.body.p + np.where(near[:, k : k + 1], 0.0, [1.0, 0.0, 0.0])
        _, _, done, infos = env.step_actions(np.tile(HOVER, (env.num_envs, 1)))
    assert done.all(), "the episodes should end by their time limit"
    return infos


def test_tracking_is_judged_over_the_last_second_not_the_final_instant() -> None:
    env = fly_env()
    env.reset()
    steps = env.max_steps[0]
    window = env.track_steps
    assert steps == 30 and window == 15
    near = np.zeros((3, steps), dtype=bool)
    near[0, -10:] = True  # 10 of the last 15 steps on target: tracked
    near[1, -5:] = True  # only 5 of 15, although on target at the end: not tracked
    near[2, : steps - window] = True  # on target early, then away: not tracked
    infos = run_episode(env, near)
    assert [i["tracked"] for i in infos] == [True, False, False]
    assert [i["crash"] for i in infos] == [False, False, False]
    assert infos[1]["is_success"], "the final-instant success would have counted drone 1"


def test_tracked_fraction_threshold_and_curriculum_window() -> None:
    env = fly_env(track_fraction=0.3)
    near = np.zeros((3, 30), dtype=bool)
    near[:, -5:] = True  # 5 / 15 = 0.33 >= 0.3: all tracked, the window of 3 widens
    infos = run_episode(env, near)
    assert all(i["tracked"] for i in infos)
    assert env.curriculum.range_deg == env.cfg.curriculum.step_deg


def grasp_env(frac: float, n: int = 512) -> SwoopVecEnv:
    cfg = load_training_config()
    cfg = dataclasses.replace(cfg, grasp=dataclasses.replace(cfg.grasp, near_start_frac=frac))
    return SwoopVecEnv(cfg, "grasp", n_envs=n, seed=3)


def test_near_starts_sit_behind_the_grasp_point_facing_it() -> None:
    env = grasp_env(1.0)
    env.reset()
    g = env.cfg.grasp
    rel = env.mission.grasp_point - env.body.p
    heading = env.mission.grasp_yaw
    along = rel[:, 0] * np.cos(heading) + rel[:, 1] * np.sin(heading)
    across = -rel[:, 0] * np.sin(heading) + rel[:, 1] * np.cos(heading)
    assert np.all((along >= g.near_start_m[0]) & (along <= g.near_start_m[1]))
    np.testing.assert_allclose(across, 0.0, atol=1e-9)
    assert np.all((-rel[:, 2] >= 0.0) & (-rel[:, 2] <= g.near_start_up_m))
    yaw = euler_zyx_batch(env.body.r)[:, 2]
    yaw_err = np.abs(wrap_angle_batch(yaw - heading))
    assert np.all(yaw_err <= math.radians(g.near_start_yaw_deg) + 1e-9)
    assert np.all(env.width == 1.0) and not env.attached.any()


def test_near_start_fraction_and_default_off() -> None:
    for frac in (0.0, 0.3):
        env = grasp_env(frac, n=2000)
        env.reset()
        at_hover = np.linalg.norm(env.body.p - env.hover, axis=1) < 0.2
        assert abs((1.0 - at_hover.mean()) - frac) < 0.04
    assert load_training_config().grasp.near_start_frac > 0.0
