"""Tiny end-to-end runs: the VecEnv under SB3, a few thousand PPO steps of both stages,
curves, checkpoints and the exported policy file (no quality assertion)."""

from __future__ import annotations

import csv
import dataclasses
import json
import tempfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import VecNormalize

from swooper_rt.control.contract import clip_action
from swooper_rt.control.policy import load_policy
from swooper_rt.training.cli import main as train_main
from swooper_rt.training.config import PpoConfig, load_training_config
from swooper_rt.training.env import SwoopVecEnv

TINY = PpoConfig(total_steps=2048, n_steps=64, batch_size=512, n_epochs=2)


def tiny_config(tmp_path, **kw):
    cfg = load_training_config()
    cfg = dataclasses.replace(
        cfg, n_envs=16, stage1=TINY, stage2=TINY, scratch=TINY, checkpoint_every_steps=1024, **kw
    )
    return cfg


@pytest.mark.parametrize("task", ["fly", "grasp"])
def test_env_steps_resets_and_reports_episodes(task: str, tmp_path) -> None:
    cfg = tiny_config(tmp_path)
    env = SwoopVecEnv(cfg, task, n_envs=8, seed=0)
    obs = env.reset()
    assert obs.shape == (8, 17) and obs.dtype == np.float32
    rng = np.random.default_rng(0)
    finished = []
    for _ in range(200):
        obs, r, done, infos = env.step_actions(rng.uniform(-1, 1, (8, 5)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
        finished += [i for i, d in zip(infos, done, strict=True) if d]
    assert finished, "random actions should end episodes (crash or timeout)"
    for info in finished:
        assert {"episode", "is_success", "crash", "terminal_observation"} <= set(info)
    # fresh episodes start in a hover near the hover pose with the open gripper
    assert np.all(np.abs(env.body.p[:, 2] - env.hover[2]) < 3.0)


def test_nan_actions_do_not_crash_the_env(tmp_path) -> None:
    env = SwoopVecEnv(tiny_config(tmp_path), "fly", n_envs=4, seed=1)
    env.reset()
    obs, r, _, _ = env.step_actions(np.full((4, 5), np.nan))
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))


def test_two_stage_smoke_run_writes_curves_checkpoints_and_policy(tmp_path, monkeypatch) -> None:
    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(
        "n_envs: 16\ncheckpoint_every_steps: 1024\n"
        "stage1: {total_steps: 2048, n_steps: 64, batch_size: 512, n_epochs: 2}\n"
        "stage2: {total_steps: 2048, n_steps: 64, batch_size: 512, n_epochs: 2}\n"
    )
    out = tmp_path / "run"
    scratch = tmp_path / "tmpdir"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    assert train_main(["--stage", "both", "--config", str(cfg_path), "--out", str(out),
                       "--no-progress", "--seed", "5"]) == 0  # fmt: skip
    assert not list(scratch.glob("SB3-*")), "training left SB3 log folders in the temp dir"
    with open(out / "curves.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["stage"] for r in rows} == {"1", "2"}
    assert (out / "curves.png").stat().st_size > 1000
    assert list((out / "stage1" / "checkpoints").glob("model_*.zip"))
    pol = load_policy(out / "policy.npz")
    prov = pol.manifest["provenance"]
    assert prov["seed"] == 5 and prov["steps"] >= 4096 and prov["stage"] == "both"
    assert "swooper-rt train" in prov["command"] and prov["config"]["n_envs"] == 16
    assert json.loads((out / "summary.json").read_text())["steps"] == prov["steps"]


def test_export_round_trip_matches_model_predict(tmp_path) -> None:
    from stable_baselines3 import PPO

    from swooper_rt.training.train import _load_stage, run_stage

    cfg = tiny_config(tmp_path)
    model, vn, _, _ = run_stage(cfg, "1", "fly", TINY, tmp_path / "s1", progress=False)
    from swooper_rt.training.export import export_model

    path = export_model(model, tmp_path / "p.npz", vn.venv.scaling, vn, {"test": True})
    pol = load_policy(path)
    obs = np.random.default_rng(2).normal(0.0, 1.0, (32, 17))
    ref, _ = model.predict(vn.normalize_obs(obs.astype(np.float32)), deterministic=True)
    got = np.array([clip_action(pol(o)) for o in obs])
    np.testing.assert_allclose(got, ref, atol=1e-5)
    m2, vn2 = _load_stage(tmp_path / "s1")
    assert isinstance(m2, PPO) and isinstance(vn2, VecNormalize)
    np.testing.assert_allclose(vn2.obs_rms.mean, vn.obs_rms.mean)


def test_grasp_alive_bonus_is_stage_2s_own(tmp_path) -> None:
    """``reward.grasp_alive_bonus`` replaces ``alive_bonus`` in the grasp task only."""
    base = tiny_config(tmp_path)
    rewards = {}
    for task in ("fly", "grasp"):
        for bonus in (None, 0.5):
            cfg = dataclasses.replace(
                base, reward=dataclasses.replace(base.reward, grasp_alive_bonus=bonus)
            )
            env = SwoopVecEnv(cfg, task, n_envs=4, seed=2)
            env.reset()
            a = np.zeros((4, 5))
            a[:, 4] = 1.0
            _, r, done, _ = env.step_actions(a)
            assert not done.any()
            rewards[task, bonus] = r
    np.testing.assert_allclose(rewards["fly", None], rewards["fly", 0.5], atol=1e-6)
    np.testing.assert_allclose(
        rewards["grasp", None] - rewards["grasp", 0.5], base.reward.alive_bonus - 0.5, atol=1e-5
    )


def test_log_std_cap_falls_linearly_and_clamps_the_policy(tmp_path) -> None:
    """``log_std_final``: the cap runs from ``log_std_init`` to the final value over the
    stage, and the policy's log std is clamped to it at every rollout."""
    import torch

    from swooper_rt.training.train import _callback_class, run_stage

    cfg = tiny_config(tmp_path)
    p = dataclasses.replace(TINY, total_steps=4096, log_std_init=-1.0, log_std_final=-2.0)
    model, _, _, _ = run_stage(cfg, "1", "fly", p, tmp_path / "s1", progress=False)
    # 4 rollouts of 1024 steps: the last one started at 3072 steps, under a cap of -1.75
    assert float(model.policy.log_std.detach().max()) <= -1.75 + 0.05
    cb = _callback_class()("1", tmp_path / "cb", 4096, 0, 10**6, False, -2.0, -1.0)
    cb.init_callback(model)
    with torch.no_grad():
        model.policy.log_std.fill_(0.3)
    model.num_timesteps = 0
    cb._on_training_start()  # starts at log_std_init (the policy's 0.3 is higher)
    assert cb.log_std_cap() == pytest.approx(-1.0)
    model.num_timesteps = 2048
    assert cb.log_std_cap() == pytest.approx(-1.5)
    cb._on_rollout_start()
    np.testing.assert_allclose(model.policy.log_std.detach().numpy(), -1.5, atol=1e-6)
    model.num_timesteps = 10**6
    assert cb.log_std_cap() == pytest.approx(-2.0)  # held at the final value


def test_gripper_log_std_resets_the_gripper_exploration_only(tmp_path) -> None:
    from swooper_rt.training.train import run_stage

    cfg = tiny_config(tmp_path)
    p1 = dataclasses.replace(TINY, log_std_init=-2.5)
    s1 = run_stage(cfg, "1", "fly", p1, tmp_path / "s1", progress=False)
    p2 = dataclasses.replace(TINY, total_steps=64 * 16, n_epochs=1, gripper_log_std=-0.7)
    model, _, _, _ = run_stage(cfg, "2", "grasp", p2, tmp_path / "s2", (s1[0], s1[1]), 0, False)
    got = model.policy.log_std.detach().numpy()
    before = s1[0].policy.log_std.detach().numpy()
    assert abs(got[4] - -0.7) < 0.05  # one small update after the reset
    np.testing.assert_allclose(got[:4], before[:4], atol=0.05)


def test_flight_log_std_resets_the_flight_exploration_only(tmp_path) -> None:
    from swooper_rt.training.train import run_stage

    cfg = tiny_config(tmp_path)
    s1 = run_stage(cfg, "1", "fly", dataclasses.replace(TINY, log_std_init=-2.5),
                   tmp_path / "s1", progress=False)  # fmt: skip
    p2 = dataclasses.replace(TINY, total_steps=64 * 16, n_epochs=1, flight_log_std=-1.2)
    model, _, _, _ = run_stage(cfg, "2", "grasp", p2, tmp_path / "s2", (s1[0], s1[1]), 0, False)
    got = model.policy.log_std.detach().numpy()
    before = s1[0].policy.log_std.detach().numpy()
    np.testing.assert_allclose(got[:4], -1.2, atol=0.05)  # one small update after the reset
    assert abs(got[4] - before[4]) < 0.05


def test_learning_rate_falls_linearly_to_its_final_value(tmp_path) -> None:
    from swooper_rt.training.train import learning_rate_schedule, run_stage

    assert learning_rate_schedule(TINY) == TINY.learning_rate  # no final value: constant
    p = dataclasses.replace(TINY, total_steps=4096, learning_rate=1e-3, learning_rate_final=1e-4)
    lr = learning_rate_schedule(p)
    assert lr(1.0) == pytest.approx(1e-3) and lr(0.0) == pytest.approx(1e-4)
    assert lr(0.5) == pytest.approx(5.5e-4)
    model, _, _, _ = run_stage(
        tiny_config(tmp_path), "1", "fly", p, tmp_path / "s1", progress=False
    )
    # SB3 sets the rate before each update from the progress after its rollout: the last
    # update ran at the final value
    got = model.policy.optimizer.param_groups[0]["lr"]
    assert got == pytest.approx(1e-4, rel=1e-6)


@pytest.mark.parametrize("words", [["--seed", "-1"], ["--seed", "4294967296"], ["--steps", "0"]])
def test_train_refuses_a_bad_seed_or_budget(words, tmp_path, capsys) -> None:
    from swooper_rt.cli import main as cli_main

    assert cli_main(["train", "--out", str(tmp_path / "o"), *words]) == 2
    assert words[0] in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
