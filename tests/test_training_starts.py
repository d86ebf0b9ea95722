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
    assert np.all(env.width == 1.0) and not env.scene.attached.any()


def test_moving_near_starts_fly_at_the_grasp_point_at_the_drawn_speed() -> None:
    cfg = load_training_config()
    g = dataclasses.replace(
        cfg.grasp, near_start_frac=1.0, near_start_m=(0.5, 1.0), near_start_speed_mps=(1.0, 1.5)
    )
    env = SwoopVecEnv(dataclasses.replace(cfg, grasp=g), "grasp", n_envs=256, seed=4)
    env.reset()
    to_grasp = env.mission.grasp_point - env.body.p
    speed = np.linalg.norm(env.body.v, axis=1)
    assert np.all((speed >= 1.0) & (speed <= 1.5))
    assert speed.max() - speed.min() > 0.3, "the speed is drawn, not fixed"
    cos = np.sum(env.body.v * to_grasp, axis=1) / (speed * np.linalg.norm(to_grasp, axis=1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)
    still = dataclasses.replace(g, near_start_speed_mps=(0.0, 0.0))
    hover = SwoopVecEnv(dataclasses.replace(cfg, grasp=still), "grasp", n_envs=256, seed=4)
    hover.reset()
    assert np.all(np.linalg.norm(hover.body.v, axis=1) < 0.5), "[0, 0]: a near start hovers"


def test_near_start_fraction_and_default_off() -> None:
    for frac in (0.0, 0.3):
        env = grasp_env(frac, n=2000)
        env.reset()
        at_hover = np.linalg.norm(env.body.p - env.hover, axis=1) < 0.2
        assert abs((1.0 - at_hover.mean()) - frac) < 0.04
    assert load_training_config().grasp.near_start_frac > 0.0


def soft_contact_run(ends: bool, table: float = -3.0, crash: float = -10.0):
    """Two hover steps of two drones, randomisation off: drone 0 sits on the table 18 cm
    from the object's centre (skids 1 cm below the top), drone 1 puts a finger into the
    object, skids over the table top (a knock, no table contact).
    Returns (rewards per step, dones per step, infos, env)."""
    cfg = load_training_config()
    cfg = dataclasses.replace(
        cfg,
        randomization=dataclasses.replace(cfg.randomization, enabled=False),
        grasp=dataclasses.replace(cfg.grasp, near_start_frac=0.0, contact_ends_episode=ends),
        reward=dataclasses.replace(cfg.reward, table_contact=table, crash=crash),
    )
    env = SwoopVecEnv(cfg, "grasp", n_envs=2, seed=4)
    env.reset()
    obj = env.scene.init
    half_t = np.asarray(cfg.grasp.table_size_m) / 2.0
    env.body.p[0, :2] = [obj[0, 0] + half_t[0] - 0.02, obj[0, 1]]
    # drone 1: the open left finger's inner face on the block's centre, 8.5 cm below the
    # body (the fingers span 3.5..13.5 cm): a knock; its skids end 5 mm over the table
    env.body.p[1] = obj[1] - env.body.r[1] @ np.array([0.0, env.geo.max_opening / 2, -0.085])
    env.body.v[:] = 0.0
    rewards, dones, infos = [], [], []
    for _ in range(2):
        env.body.p[0, 2] = env.scene.table_top[0] - 0.01 - env.geo.skid_bottom
        env.body.v[0] = 0.0
        env.history[:] = env._state_vector()[:, None, :]
        _, r, done, info = env.step_actions(np.tile(HOVER, (2, 1)))
        rewards.append(r.astype(float))
        dones.append(done)
        infos.append(info)
        if done.all():
            break
    return rewards, dones, infos, env


def test_contacts_end_the_episode_as_crashes_by_default() -> None:
    rewards, dones, infos, _ = soft_contact_run(True)
    assert len(rewards) == 1 and dones[0].all()
    assert [i["crash"] for i in infos[0]] == [True, True] and infos[0][1]["knocked"]
    np.testing.assert_allclose(rewards[0], -10.0)


def test_soft_contacts_cost_a_penalty_and_the_episode_goes_on() -> None:
    """``contact_ends_episode: false``: table contact costs ``table_contact`` per step,
    a knock costs ``crash`` once; compared with the same run at other weights."""
    r, dones, _, env = soft_contact_run(False, table=-3.0, crash=-10.0)
    r_t, _, _, _ = soft_contact_run(False, table=0.0, crash=-10.0)
    r_c, _, _, _ = soft_contact_run(False, table=-3.0, crash=-25.0)
    assert len(r) == 2 and not any(d.any() for d in dones)
    assert env.scene.knocked[1] and not env.scene.knocked[0]
    for k in range(2):
        assert r[k][0] - r_t[k][0] == pytest.approx(-3.0, abs=1e-5)  # on the table
        assert r[k][1] - r_t[k][1] == pytest.approx(0.0, abs=1e-5)  # not on the table
    assert r_c[0][1] - r[0][1] == pytest.approx(-15.0, abs=1e-5)  # the knock, once
    assert r_c[1][1] - r[1][1] == pytest.approx(0.0, abs=1e-5)
    assert r_c[0][0] - r[0][0] == pytest.approx(0.0, abs=1e-5)


def test_yaw_precision_ramp_follows_training_progress() -> None:
    cfg = load_training_config()
    w = dataclasses.replace(
        cfg.reward, yaw_precision_w=3.0, yaw_precision_ramp=(0.4, 0.8), grasp_precision_scale=1.0
    )
    cfg = dataclasses.replace(cfg, reward=w)
    fly = SwoopVecEnv(cfg, "fly", n_envs=2, seed=0)
    got = []
    for frac in (0.0, 0.4, 0.6, 0.8, 1.0):
        fly.set_progress(frac)
        got.append(fly.weights.yaw_precision_w)
    np.testing.assert_allclose(got, [0.0, 0.0, 1.5, 3.0, 3.0])
    assert fly.weights.precision_w == w.precision_w  # only the yaw weight is ramped
    grasp = SwoopVecEnv(cfg, "grasp", n_envs=2, seed=0)
    grasp.set_progress(0.0)
    assert grasp.weights.yaw_precision_w == 3.0  # stage 2: full weight
    w2 = dataclasses.replace(w, precision_w=2.0, grasp_precision_scale=0.25)
    grasp = SwoopVecEnv(dataclasses.replace(cfg, reward=w2), "grasp", n_envs=2, seed=0)
    assert (grasp.weights.precision_w, grasp.weights.yaw_precision_w) == (0.5, 0.75)
    # the ramped weight is the one the reward uses: on target, yaw error 1 sigma
    fly.set_progress(0.6)
    fly.reset()
    e = math.radians(w.yaw_precision_sigma_deg)
    fly.yaw_des[:] = euler_zyx_batch(fly.body.r)[:, 2] - e
    fly.p_des[:] = fly.body.p
    _, r06, _, _ = fly.step_actions(np.tile(HOVER, (2, 1)))
    fly.set_progress(0.0)
    fly.reset()
    fly.yaw_des[:] = euler_zyx_batch(fly.body.r)[:, 2] - e
    fly.p_des[:] = fly.body.p
    _, r0, _, _ = fly.step_actions(np.tile(HOVER, (2, 1)))
    np.testing.assert_allclose(r06 - r0, 1.5 * math.exp(-1.0), atol=0.05)


@pytest.mark.parametrize("bootstrap", [False, True])
def test_mission_end_is_bootstrapped_only_when_asked(bootstrap: bool) -> None:
    """An approach timeout ends the episode; ``grasp.bootstrap_mission_end`` marks it
    ``TimeLimit.truncated`` (PPO adds the last state's value), else it is terminal."""
    cfg = load_training_config()
    g = dataclasses.replace(cfg.grasp, near_start_frac=0.0, bootstrap_mission_end=bootstrap)
    env = SwoopVecEnv(dataclasses.replace(cfg, grasp=g), "grasp", n_envs=2, seed=5)
    env.reset()
    env.mission.t_phase[0] = -100.0  # drone 0: approach started 100 s ago, times out now
    _, _, done, infos = env.step_actions(np.tile(HOVER, (2, 1)))
    assert done.tolist() == [True, False]
    assert infos[0]["abort_reason"] == "approach timeout" and not infos[0]["crash"]
    assert infos[0]["TimeLimit.truncated"] is bootstrap


def test_a_fly_episode_ending_on_target_is_cut_by_its_time_limit_not_terminal() -> None:
    """The final instant's success is a label: PPO must bootstrap the time limit whether the
    drone ended on its target or not (terminal on success, stage 1 learned to end every
    episode just outside the tolerance)."""
    env = fly_env()
    env.reset()
    near = np.zeros((3, env.max_steps[0]), dtype=bool)
    near[0, :] = True  # on target throughout: a success
    infos = run_episode(env, near)
    assert infos[0]["is_success"] and infos[0]["TimeLimit.truncated"]
    assert not infos[1]["is_success"] and infos[1]["TimeLimit.truncated"]


def test_training_can_give_the_grasp_less_time_than_the_mission() -> None:
    """Hovering open-fingered at the grasp point: the approach gate passes at once, and
    the grasp times out after ``grasp.grasp_timeout_s`` (0.3 s), not the mission's 2 s."""
    cfg = load_training_config()
    cfg = dataclasses.replace(
        cfg, randomization=dataclasses.replace(cfg.randomization, enabled=False)
    )
    g = dataclasses.replace(
        cfg.grasp, near_start_frac=1.0, near_start_m=(0.0, 0.0), near_start_up_m=0.0,
        near_start_yaw_deg=0.0, objects=("foam_block",),
    )  # fmt: skip
    timeouts: dict[float | None, list[float]] = {}
    for timeout in (None, 0.3):
        c = dataclasses.replace(cfg, grasp=dataclasses.replace(g, grasp_timeout_s=timeout))
        env = SwoopVecEnv(c, "grasp", n_envs=4, seed=1)
        env.reset()
        first = np.ones(4, dtype=bool)
        timeouts[timeout] = []
        for k in range(45):  # 1.5 s
            _, _, done, infos = env.step_actions(np.tile(HOVER, (4, 1)))
            for i in np.flatnonzero(done & first):
                if infos[i]["abort_reason"] == "grasp timeout":
                    timeouts[timeout].append((k + 1) / 30.0)
            first &= ~done
    assert timeouts[0.3] == pytest.approx([0.3 + 1 / 15] * 4, abs=0.04)
    assert timeouts[None] == [], "the mission's own 2 s are longer than this flight"
