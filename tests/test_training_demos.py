"""Demonstration tools (swooper_rt/training/demos.py): expert rollouts, cloning, export."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from swooper_rt.control.contract import ACT_DIM, OBS_DIM, build_observation
from swooper_rt.control.policy import load_policy
from swooper_rt.training.config import load_training_config
from swooper_rt.training.demos import (
    ExpertFleet,
    bc_fit,
    estimate_from_observation,
    make_env,
    make_model,
    parse_pilot_kwargs,
    rollout,
    save_bc,
    torch_actor,
)


@pytest.fixture(scope="module")
def cfg():
    return load_training_config()


def test_estimate_inverts_the_observation(cfg):
    env = make_env(cfg, 4, seed=3)
    obs = env.reset()
    pd, yd = env.desired()
    for i in range(4):
        est = estimate_from_observation(obs[i], pd[i], float(yd[i]), 0.0)
        again = build_observation(est, pd[i], float(yd[i]), obs[i, 12:])
        np.testing.assert_allclose(again, obs[i], atol=1e-5)
        assert abs(np.linalg.norm(est.quaternion) - 1.0) < 1e-12


def test_expert_rollout_shapes_and_flight(cfg):
    env = make_env(cfg, 8, seed=1)
    r = rollout(env, 30)
    assert r.obs.shape == (30 * 8, OBS_DIM) and r.act.shape == (30 * 8, ACT_DIM)
    assert np.all(np.isfinite(r.obs)) and np.all(np.isfinite(r.act))
    assert np.all(np.abs(r.act) <= 1.0)
    # the expert flies: no drone crashed in its first second, gripper open on the way in
    assert not any(e["crash"] for e in r.episodes)
    assert np.all(r.act[:, 4] == 1.0)
    # the recorded observation is the env's own: its a_{t-1} is the expert's previous action
    np.testing.assert_allclose(r.obs[8:16, 12:17], r.act[0:8], atol=1e-6)


def test_expert_overrides_and_noise(cfg):
    assert parse_pilot_kwargs(["settle_max_s=0.3"]) == {"settle_max_s": 0.3}
    with pytest.raises(ValueError):
        parse_pilot_kwargs(["settle_max_s"])
    with pytest.raises(ValueError, match="unknown parameter"):
        parse_pilot_kwargs(["setle_max_s=0.3"])
    with pytest.raises(ValueError, match="not a number"):
        parse_pilot_kwargs(["settle_max_s=fast"])
    env = make_env(cfg, 4, seed=2)
    fleet = ExpertFleet(env, pilot_kwargs={"settle_max_s": 0.3})
    assert all(p.settle_max_s == 0.3 for p in fleet.pilots)
    r = rollout(env, 10, noise=0.2, rng=np.random.default_rng(0))
    # labels stay the expert's own (noise only on what is applied): a_{t-1} differs from them
    assert not np.allclose(r.obs[4:, 12:16], r.act[:-4, 0:4], atol=1e-4)


def test_classical_pilot_parameters_are_its_keyword_arguments(cfg):
    from swooper_rt.control.contract import ActionScaling
    from swooper_rt.control.pilots import ClassicalPilot

    fb = make_env(cfg, 1, seed=0).rt.fallback
    for name in ClassicalPilot.PARAMETERS:
        ClassicalPilot(fb, ActionScaling(), **{name: 0.5})
    with pytest.raises(TypeError):
        ClassicalPilot(fb, ActionScaling(), no_such_parameter=0.5)


def test_bc_reduces_loss_and_exports(cfg, tmp_path):
    env = make_env(cfg, 16, seed=4)
    r = rollout(env, 40)
    model, vn = make_model(cfg, r.obs, seed=0, n_envs=2)
    fit = bc_fit(model, vn, r.obs, r.act, epochs=30, batch=128, lr=3e-3)
    assert fit["val_loss_after"] < 0.5 * fit["val_loss_before"]
    assert fit["train_loss_per_epoch"][-1] < fit["train_loss_per_epoch"][0]
    path = save_bc(model, vn, cfg, tmp_path / "bc", {"test": True}, log_std=-2.0)
    pol = load_policy(path)
    assert pol.scaling.rate_scale == tuple(cfg.action.rate_scale)
    # the runtime's NumPy network reproduces the torch actor (VecNormalize inside the file)
    a_np = np.clip(pol.mlp.forward_batch(r.obs[:50]), -1.0, 1.0)
    a_torch = np.clip(torch_actor(model, vn)(r.obs[:50]), -1.0, 1.0)
    np.testing.assert_allclose(a_np, a_torch, atol=1e-4)
    assert math.isclose(float(model.policy.log_std.detach().mean()), -2.0)


def test_env_observation_is_in_the_desired_yaw_frame(cfg):
    env = make_env(cfg, 4, seed=5)
    obs = env.reset()
    pd, yd = env.desired()
    for i in range(4):
        c, s = np.cos(yd[i]), np.sin(yd[i])
        e = env.history[i, -1 - env.mocap_delay[i], 0:3] - pd[i]
        # the observed error is the world error turned by the desired yaw (noise: 1 mm)
        np.testing.assert_allclose(
            obs[i, 0:2], [c * e[0] + s * e[1], -s * e[0] + c * e[1]], atol=0.01
        )
        est = estimate_from_observation(obs[i], pd[i], float(yd[i]), 0.0)
        # in the desired-yaw frame the body heading is the observed yaw error
        c, s = np.cos(est.euler[2] - yd[i]), np.sin(est.euler[2] - yd[i])
        assert abs(np.arctan2(s, c) - obs[i, 5]) < 1e-5


def test_stage1_cli_writes_a_stage_for_train(cfg, tmp_path):
    from swooper_rt.training.demos import main

    env = make_env(cfg, 4, seed=6)
    r = rollout(env, 10)
    model, vn = make_model(cfg, r.obs, seed=0, n_envs=2)
    save_bc(model, vn, cfg, tmp_path / "bc", {})
    assert main(["stage1", "--model", str(tmp_path / "bc"), "--out", str(tmp_path / "t")]) == 0
    stage = tmp_path / "t" / "stage1"
    for name in ("model.zip", "vecnormalize.pkl", "policy.npz", "stage.json"):
        assert (stage / name).is_file()
    load_policy(stage / "policy.npz")


def test_tiny_pipeline_writes_a_desired_frame_policy(cfg, tmp_path):
    """The bundled recipe end to end at toy sizes: every stage's policy file loads, declares
    the desired frame, and the fine-tune wrote its learning curve and plot."""
    import dataclasses

    from swooper_rt.training.demos import DaggerSpec, PipelineSpec, pipeline

    small = dataclasses.replace(cfg, n_envs=8)
    spec = PipelineSpec(
        samples=800, bc_epochs=2, dagger=(DaggerSpec(1, 400, 0.5, 1), DaggerSpec(1, 400, 0.5, 1)),
        finetune_steps=1024, critic_steps=1024,
    )  # fmt: skip
    out = tmp_path / "run"
    summary = pipeline(
        small, out, seed=1, spec=spec, command="swooper-rt train --stage demos (test)"
    )
    for stage in ("bc", "dagger", "finetune"):
        pol = load_policy(out / stage / "policy.npz")
        assert pol.manifest["provenance"]["method"] == "demos"
    prov = load_policy(out / "finetune" / "policy.npz").manifest["provenance"]
    assert prov["command"] == "swooper-rt train --stage demos (test)"
    assert prov["recipe"]["finetune_steps"] == 1024 and prov["finetune"]["from"] == "dagger"
    assert prov["config"]["reward"]["grasp_speed_w"] == small.reward.grasp_speed_w
    assert [r["round"] for r in prov["dagger"]] == [1, 2] and prov["seed"] == 1
    assert [r["round"] for r in summary["dagger"]] == [1, 2]
    assert summary["bc"]["val_loss_after"] < summary["bc"]["val_loss_before"]
    assert (out / "curves.png").stat().st_size > 1000
    assert (out / "pipeline.json").is_file()


def test_train_cli_offers_the_demos_recipe():
    import argparse

    from swooper_rt.training.cli import add_train_parser

    ap = argparse.ArgumentParser()
    add_train_parser(ap.add_subparsers(dest="command"))
    a = ap.parse_args(["train", "--stage", "demos", "--seed", "0", "--out", "x"])
    assert (a.stage, a.seed, a.out) == ("demos", 0, "x")
    with pytest.raises(SystemExit):
        ap.parse_args(["train", "--stage", "bc", "--out", "x"])


def test_train_cli_demos_steps_set_the_finetune_budget(monkeypatch, capsys):
    import argparse

    from swooper_rt.training import demos
    from swooper_rt.training.cli import add_train_parser, cmd_train

    seen = []

    def fake_pipeline(cfg, out, seed, spec, command):
        seen.append(spec)
        assert command.startswith("swooper-rt train --stage demos")
        return {}

    monkeypatch.setattr(demos, "pipeline", fake_pipeline)
    ap = argparse.ArgumentParser()
    add_train_parser(ap.add_subparsers(dest="command"))
    for words in (["--steps", "6000000"], []):
        argv = ["train", "--stage", "demos", "--out", "x", *words]
        assert cmd_train(ap.parse_args(argv), argv) == 0
    assert seen[0].finetune_steps == 6_000_000
    assert seen[1] == demos.PipelineSpec()  # without --steps: the recipe as committed
    assert (
        '"command": "swooper-rt train --stage demos --out x --steps 6000000"'
        in capsys.readouterr().out
    )


def test_grasp_speed_term_pays_when_the_mission_detects_the_grasp(cfg):
    """The term pays once, on the tick the mission confirms the grasp, for the speed the
    drone had when the fingers closed on the object."""
    import dataclasses

    fast = dataclasses.replace(
        cfg, reward=dataclasses.replace(cfg.reward, grasp_speed_w=100.0, grasp_speed_cap_mps=1.0)
    )
    plain = dataclasses.replace(cfg, reward=dataclasses.replace(cfg.reward, grasp_speed_w=0.0))
    plain_env, fast_env = make_env(plain, 8, seed=5), make_env(fast, 8, seed=5)
    obs, _ = plain_env.reset(), fast_env.reset()
    fleet = ExpertFleet(plain_env, pilot_kwargs={"settle_max_s": 0.3})
    paid = []
    for _ in range(200):
        act = fleet.act(obs)
        before = plain_env.done_phase[:, 2].copy()
        obs, r_plain, _, _ = plain_env.step_actions(act)
        _, r_fast, _, _ = fast_env.step_actions(act)
        extra = r_fast.astype(float) - r_plain.astype(float)
        grasped = plain_env.done_phase[:, 2] & ~before
        for i in np.flatnonzero(grasped):
            paid.append((extra[i], 100.0 * min(float(plain_env.scene.grasp_speed[i]), 1.0)))
        # nothing on any other step: the same flight, the same reward
        assert np.allclose(extra[~grasped], 0.0, atol=1e-3)
    assert len(paid) >= 4  # the expert grasps in most of the 8 episodes
    for got, want in paid:
        assert got == pytest.approx(want, rel=1e-4)
        assert want > 50.0  # a swoop, not a creep: the term pays for speed
