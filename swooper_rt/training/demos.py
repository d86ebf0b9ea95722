"""Demonstration-initialised grasp policy: expert rollouts, behaviour cloning, DAgger, export.

A documented departure from the paper (which trains the grasp policy by PPO alone):
the classical trajectory controller (:class:`~swooper_rt.control.pilots.ClassicalPilot`,
built as ``swooper_rt.app.choose_pilot`` builds it, with the training config's
``ActionScaling``) flies every drone of a :class:`~swooper_rt.training.env.SwoopVecEnv`
(``task="grasp"``, randomisation as configured). Each drone's
:class:`~swooper_rt.samples.StateEstimate` is rebuilt from the environment's own
observation (the delayed, noisy state the policy sees) and the mission's desired pose
(:class:`~swooper_rt.training.phases.BatchMission`), so the expert sees exactly what
the runtime would. Recorded pairs: (observation before VecNormalize, expert action
clipped to [-1, 1]). Behaviour cloning fits the paper's network (SB3 ``MlpPolicy``,
pi/vf [64, 64], tanh) to the expert's actions by MSE on the deterministic action mean,
with VecNormalize observation statistics taken from the demonstrations. DAgger rounds
fly the cloned policy with an expert running alongside (its plan state follows the
visited states) and label the visited observations with the expert's actions.

CLI (``python -m swooper_rt.training.demos``)::

    expert  [--episodes N] [--seed S]                      expert's own rates in the env
    collect --samples N --out FILE.npz [--seed S]          expert demonstrations
    bc      --data FILE.npz [--data ...] --out DIR [--epochs E]   BC -> DIR/policy.npz
    dagger  --model DIR --data FILE.npz --out DIR [--rounds K] [--samples N]
    pipeline --out DIR [--seed S]                          the bundled policy's recipe:
                                                           collect, BC, DAgger, PPO fine-tune
    stage1  --model DIR --out TRAINDIR [--log-std X]       BC model as TRAINDIR/stage1 so
                                                           ``swooper-rt train --stage 2``
                                                           fine-tunes it with PPO

Units: times s, positions m, speeds m/s; actions normalised.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt.control.contract import (
    ACT_DIM,
    GRAVITY,
    OBS_DIM,
    ActionScaling,
)
from swooper_rt.control.mission import MissionOutput
from swooper_rt.control.phases import Phase
from swooper_rt.control.pilots import ClassicalPilot, PilotInput
from swooper_rt.rotations import euler_zyx_to_quat, wrap_angle
from swooper_rt.samples import ObjectEstimate, StateEstimate
from swooper_rt.training.config import TrainingConfig, action_scaling, load_training_config
from swooper_rt.training.env import SwoopVecEnv
from swooper_rt.vecmath import quat4, vec3

PHASES = (Phase.APPROACH, Phase.GRASP, Phase.LIFT, Phase.TERMINAL, Phase.ABORT)
"""``BatchMission`` phase codes 0..4 -> the runtime's phases."""

Actor = Callable[[np.ndarray], np.ndarray]
"""Maps raw observations (N, 17) to raw actions (N, 5)."""


# ---------------------------------------------------------------------------- expert


def estimate_from_observation(
    obs: np.ndarray, p_des: np.ndarray, yaw_des: float, t: float
) -> StateEstimate:
    """The :class:`StateEstimate` behind one observation (inverse of ``build_observation``).

    ``obs`` (17,) as the policy sees it; ``p_des`` (3,) m and ``yaw_des`` rad the desired
    pose it was built with (also the frame of ``p - p_d`` and ``v``); ``t`` s. Accelerometer
    reads hover (the classical pilot does not use it)."""
    c, s = math.cos(yaw_des), math.sin(yaw_des)
    o = [float(x) for x in obs[:12]]
    px, py, pz = (float(x) for x in p_des)
    pos = (px + c * o[0] - s * o[1], py + s * o[0] + c * o[1], pz + o[2])
    vel = (c * o[6] - s * o[7], s * o[6] + c * o[7], o[8])
    yaw = wrap_angle(o[5] + float(yaw_des))
    return StateEstimate(
        t=t,
        position=pos,
        velocity=vel,
        quaternion=quat4(euler_zyx_to_quat(o[3], o[4], yaw)),
        euler=(o[3], o[4], yaw),
        omega=(o[9], o[10], o[11]),
        accel=(0.0, 0.0, GRAVITY),
        mocap_age=0.0,
        imu_age=0.0,
        mocap_rate_hz=240.0,
        valid=True,
    )


class ExpertFleet:
    """One :class:`ClassicalPilot` per drone of a grasp :class:`SwoopVecEnv`.

    Call :meth:`act` with the observation the environment just returned; a drone whose
    episode has just started (``env.steps == 0``) gets its pilot reset (hand-over from
    the hover, last thrust = g)."""

    def __init__(
        self,
        env: SwoopVecEnv,
        scaling: ActionScaling | None = None,
        pilot_kwargs: dict[str, float] | None = None,
    ) -> None:
        self.env = env
        self.scaling = scaling or env.scaling
        fb = env.rt.fallback
        kw = pilot_kwargs or {}
        self.pilots = [ClassicalPilot(fb, self.scaling, **kw) for _ in range(env.num_envs)]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Expert actions (N, 5), clipped to [-1, 1], for the observations ``obs`` (N, 17)."""
        env = self.env
        m = env.mission
        pd, yd = env.desired()
        out = np.empty((env.num_envs, ACT_DIM))
        for i, pilot in enumerate(self.pilots):
            t = float(env.t[i])
            est = estimate_from_observation(obs[i], pd[i], float(yd[i]), t)
            if env.steps[i] == 0:
                pilot.reset(t, est, GRAVITY)
            obj_pos = env.scene.pos[i].copy()
            oyaw = float(env.scene.yaw[i])
            obj = ObjectEstimate(
                t, vec3(obj_pos), quat4(euler_zyx_to_quat(0.0, 0.0, oyaw)), oyaw, 0.0, 0.0, True
            )
            mo = MissionOutput(
                phase=PHASES[int(m.phase[i])],
                position=vec3(pd[i]),
                yaw=float(yd[i]),
                velocity=(0.0, 0.0, 0.0),
                use_pilot=True,
                armed=True,
                gripper=1.0,
                object_position=vec3(obj_pos),
                object_yaw=oyaw,
                terminal=vec3(m.terminal[i]),
            )
            inp = PilotInput(t, est, obj, mo, obs[i].astype(float), env.prev_action[i].copy())
            out[i] = pilot.act(inp)
        return np.clip(out, -1.0, 1.0)


def make_env(cfg: TrainingConfig, n_envs: int, seed: int) -> SwoopVecEnv:
    """A grasp-task environment with the training config's action scaling."""
    return SwoopVecEnv(cfg, "grasp", n_envs=n_envs, seed=seed, scaling=action_scaling(cfg))


@dataclass
class Rollout:
    """Recorded pairs and finished episodes of one :func:`rollout`."""

    obs: np.ndarray  # (S, 17) float32, raw observations
    act: np.ndarray  # (S, 5) float32, expert labels in [-1, 1]
    episodes: list[dict[str, Any]]  # infos of every finished episode
    first: list[dict[str, Any]]  # infos of each drone's first episode
    wall_s: float


def rollout(
    env: SwoopVecEnv,
    steps: int,
    actor: Actor | None = None,
    beta: float = 0.0,
    record: bool = True,
    stop_after_first: bool = False,
    rng: np.random.Generator | None = None,
    noise: float = 0.0,
    pilot_kwargs: dict[str, float] | None = None,
) -> Rollout:
    """Fly ``steps`` policy steps of every drone (or until each drone finished one episode
    with ``stop_after_first``), labelling each visited observation with the expert.

    ``actor`` None: the expert flies. Otherwise each episode is flown by the expert with
    probability ``beta`` (DAgger's mixture), else by ``actor``; the expert runs alongside
    either way, so its labels follow the visited states.

    ``noise`` > 0 (DART): when the expert flies, Gaussian noise of a standard deviation
    drawn per episode in [0, ``noise``] is added to its thrust and rate actions
    (normalised units) before they are applied; the recorded label stays the expert's
    own action, so the data show how the expert recovers from off-plan states.
    ``pilot_kwargs`` override :class:`ClassicalPilot`'s parameters (e.g. ``settle_max_s``)."""
    rng = rng or np.random.default_rng(0)
    fleet = ExpertFleet(env, pilot_kwargs=pilot_kwargs)
    n = env.num_envs
    obs = env.reset()
    use_expert = np.ones(n, dtype=bool) if actor is None else rng.uniform(0, 1, n) < beta
    sigma = rng.uniform(0.0, noise, n)
    obs_buf: list[np.ndarray] = []
    act_buf: list[np.ndarray] = []
    episodes: list[dict[str, Any]] = []
    first: list[dict[str, Any] | None] = [None] * n
    t0 = time.monotonic()
    for _ in range(steps):
        label = fleet.act(obs) if (record or actor is None or beta > 0) else None
        if label is None:
            assert actor is not None
            run = np.clip(actor(obs), -1.0, 1.0)
        elif actor is None:
            run = label
        else:
            run = np.where(use_expert[:, None], label, np.clip(actor(obs), -1.0, 1.0))
        if noise > 0.0:
            kick = rng.normal(0.0, 1.0, (n, ACT_DIM)) * sigma[:, None]
            kick[:, 4] = 0.0
            run = np.where(use_expert[:, None], np.clip(run + kick, -1.0, 1.0), run)
        if record and label is not None:
            obs_buf.append(obs.copy())
            act_buf.append(label.astype(np.float32))
        obs, _, done, infos = env.step_actions(run)
        for i in np.flatnonzero(done):
            info = {k: v for k, v in infos[i].items() if k != "terminal_observation"}
            info["expert"] = bool(use_expert[i])
            episodes.append(info)
            if first[i] is None:
                first[i] = info
            if actor is not None:
                use_expert[i] = rng.uniform() < beta
            sigma[i] = rng.uniform(0.0, noise)
        if stop_after_first and all(f is not None for f in first):
            break
    o = np.concatenate(obs_buf) if obs_buf else np.zeros((0, OBS_DIM), np.float32)
    a = np.concatenate(act_buf) if act_buf else np.zeros((0, ACT_DIM), np.float32)
    done_first = [f for f in first if f is not None]
    return Rollout(o.astype(np.float32), a, episodes, done_first, time.monotonic() - t0)


def episode_stats(eps: list[dict[str, Any]]) -> dict[str, Any]:
    """Success / grasp / crash / knock rates, grasp speed (m/s) and abort reasons."""
    if not eps:
        return {"episodes": 0}
    speeds = [e["grasp_speed"] for e in eps if e["grasped"] and math.isfinite(e["grasp_speed"])]
    reasons: dict[str, int] = {}
    for e in eps:
        r = e.get("abort_reason", "")
        if r:
            reasons[r] = reasons.get(r, 0) + 1
    return {
        "episodes": len(eps),
        "success_rate": float(np.mean([e["is_success"] for e in eps])),
        "grasp_rate": float(np.mean([e["grasped"] for e in eps])),
        "crash_rate": float(np.mean([e["crash"] for e in eps])),
        "knock_rate": float(np.mean([e.get("knocked", False) for e in eps])),
        "timeout_rate": float(np.mean([e["TimeLimit.truncated"] for e in eps])),
        "grasp_speed_mps_mean": float(np.mean(speeds)) if speeds else float("nan"),
        "grasp_speed_mps_median": float(np.median(speeds)) if speeds else float("nan"),
        "mean_return": float(np.mean([e["episode"]["r"] for e in eps])),
        "mean_length_steps": float(np.mean([e["episode"]["l"] for e in eps])),
        "abort_reasons": reasons,
    }


def evaluate_expert(
    cfg: TrainingConfig,
    episodes: int = 256,
    seed: int = 0,
    pilot_kwargs: dict[str, float] | None = None,
) -> dict[str, Any]:
    """The classical pilot's first episode on each of ``episodes`` drones (as
    ``training.evaluate`` flies a policy)."""
    env = make_env(cfg, episodes, seed)
    steps = round(cfg.grasp.episode_s * cfg.control_hz) + 2
    r = rollout(env, steps, record=False, stop_after_first=True, pilot_kwargs=pilot_kwargs)
    return {**episode_stats(r.first), "wall_s": round(r.wall_s, 1)}


def evaluate_policy_file(
    path: str | Path,
    cfg: TrainingConfig,
    episodes: int = 512,
    seed: int = 0,
) -> dict[str, Any]:
    """A policy file (the runtime's NumPy network) flown deterministically, first episode of
    each drone, in :func:`make_env`'s environment."""
    from swooper_rt.control.policy import load_policy

    policy = load_policy(path)
    env = make_env(cfg, episodes, seed)
    steps = round(cfg.grasp.episode_s * cfg.control_hz) + 2
    r = rollout(env, steps, policy.mlp.forward_batch, record=False, stop_after_first=True)
    return {**episode_stats(r.first), "wall_s": round(r.wall_s, 1)}


def collect(
    cfg: TrainingConfig,
    samples: int,
    seed: int = 0,
    n_envs: int | None = None,
    noise: float = 0.0,
    pilot_kwargs: dict[str, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """At least ``samples`` expert (observation, action) pairs, the expert's actions
    perturbed by up to ``noise`` (see :func:`rollout`); returns obs, act, stats."""
    n = n_envs or cfg.n_envs
    env = make_env(cfg, n, seed)
    rng = np.random.default_rng(seed)
    r = rollout(env, math.ceil(samples / n), rng=rng, noise=noise, pilot_kwargs=pilot_kwargs)
    return r.obs, r.act, {**episode_stats(r.episodes), "wall_s": round(r.wall_s, 1)}


# ---------------------------------------------------------------------------- cloning


def make_model(cfg: TrainingConfig, obs: np.ndarray, seed: int = 0, n_envs: int = 8) -> Any:
    """An SB3 PPO of the paper's network on a VecNormalize'd grasp env whose observation
    statistics are those of ``obs`` (N, 17); returns (model, vecnormalize)."""
    from stable_baselines3.common.vec_env import VecNormalize

    from swooper_rt.training.train import make_ppo

    env = make_env(cfg, n_envs, seed)
    vn = VecNormalize(
        env, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward, clip_obs=10.0
    )
    o = obs.astype(np.float64)
    vn.obs_rms.mean = o.mean(axis=0)
    vn.obs_rms.var = o.var(axis=0)
    vn.obs_rms.count = float(len(o))
    model = make_ppo(vn, cfg.stage2, seed)
    return model, vn


def normalise(obs: np.ndarray, vn: Any) -> np.ndarray:
    """VecNormalize's observation transform (without updating its statistics)."""
    rms = vn.obs_rms
    z = (obs - rms.mean) / np.sqrt(rms.var + vn.epsilon)
    return np.clip(z, -vn.clip_obs, vn.clip_obs).astype(np.float32)


def action_mean(model: Any, x: Any) -> Any:
    """The policy's deterministic action mean (before clipping) for normalised ``x``."""
    pol = model.policy
    return pol.action_net(pol.mlp_extractor.forward_actor(pol.extract_features(x)))


def bc_fit(
    model: Any,
    vn: Any,
    obs: np.ndarray,
    act: np.ndarray,
    epochs: int = 20,
    batch: int = 4096,
    lr: float = 1e-3,
    weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0),
    seed: int = 0,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fit the actor (policy_net + action_net) to ``act`` by per-axis-weighted MSE on the
    action mean; Adam, cosine learning-rate decay. Returns losses (first, last per epoch),
    a held-out 5 % validation loss and the wall time (s)."""
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    pol = model.policy
    x_all = torch.as_tensor(normalise(obs, vn))
    y_all = torch.as_tensor(act.astype(np.float32))
    w = torch.as_tensor(np.asarray(weights, dtype=np.float32))
    n = len(x_all)
    perm = torch.randperm(n)
    n_val = max(1, n // 20)
    val, tr = perm[:n_val], perm[n_val:]
    params = list(pol.mlp_extractor.policy_net.parameters()) + list(pol.action_net.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    steps_per_epoch = max(1, len(tr) // batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs * steps_per_epoch)

    def loss_of(idx: Any) -> Any:
        d = action_mean(model, x_all[idx]) - y_all[idx]
        return ((d * d) * w).mean()

    with torch.no_grad():
        first_val = float(loss_of(val))
    hist: list[float] = []
    t0 = time.monotonic()
    for ep in range(epochs):
        order = tr[torch.randperm(len(tr))]
        total = 0.0
        for k in range(steps_per_epoch):
            idx = order[k * batch : (k + 1) * batch]
            loss = loss_of(idx)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        hist.append(total / steps_per_epoch)
        if log is not None:
            log(f"epoch {ep + 1}/{epochs}: train {hist[-1]:.5f}")
    with torch.no_grad():
        last_val = float(loss_of(val))
        d = action_mean(model, x_all[val]) - y_all[val]
        per_axis = (d * d).mean(dim=0).tolist()
    return {
        "samples": n,
        "epochs": epochs,
        "val_loss_before": first_val,
        "val_loss_after": last_val,
        "val_mse_per_axis": [round(v, 6) for v in per_axis],
        "train_loss_per_epoch": [round(v, 6) for v in hist],
        "wall_s": round(time.monotonic() - t0, 1),
    }


def torch_actor(model: Any, vn: Any) -> Actor:
    """The deterministic actor of ``model`` on raw observations (N, 17) -> (N, 5)."""
    import torch

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = torch.as_tensor(normalise(obs, vn))
            return action_mean(model, x).numpy().astype(float)

    return act


def save_bc(
    model: Any,
    vn: Any,
    cfg: TrainingConfig,
    out: str | Path,
    provenance: dict[str, Any],
    log_std: float | None = None,
) -> Path:
    """``out/model.zip``, ``out/vecnormalize.pkl`` and the exported ``out/policy.npz``;
    ``log_std`` (if given) sets the policy's exploration before saving (for PPO)."""
    import torch

    from swooper_rt.training.export import export_model

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if log_std is not None:
        with torch.no_grad():
            model.policy.log_std.fill_(log_std)
    model.save(out / "model.zip")
    vn.save(str(out / "vecnormalize.pkl"))
    prov = {
        "tool": "swooper_rt.training.demos (behaviour cloning)",
        "method": "demos",
        **provenance,
    }
    return export_model(model, out / "policy.npz", action_scaling(cfg), vn, prov, cfg.control_hz)


def load_bc(folder: str | Path, cfg: TrainingConfig) -> tuple[Any, Any]:
    """A model + VecNormalize saved by :func:`save_bc`, with a fresh grasp env behind it."""
    import pickle

    from stable_baselines3 import PPO

    folder = Path(folder)
    model = PPO.load(str(folder / "model.zip"), device="cpu")
    with open(folder / "vecnormalize.pkl", "rb") as fh:
        vn = pickle.load(fh)  # our own file, written by save_bc
    vn.set_venv(make_env(cfg, 8, 0))
    return model, vn


def load_data(paths: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated ``obs``/``act`` of demonstration files written by ``collect``."""
    obs, act = [], []
    for p in paths:
        with np.load(p) as d:
            obs.append(d["obs"])
            act.append(d["act"])
    return np.concatenate(obs), np.concatenate(act)


# ---------------------------------------------------------------------------- PPO fine-tune


def _set_actor_trainable(model: Any, on: bool) -> None:
    pol = model.policy
    for p in [
        *pol.mlp_extractor.policy_net.parameters(),
        *pol.action_net.parameters(),
        pol.log_std,
    ]:
        p.requires_grad_(on)


def finetune(
    model_dir: str | Path,
    cfg: TrainingConfig,
    out: str | Path,
    steps: int,
    log_std: float = -2.0,
    critic_steps: int = 0,
    learning_rate: float | None = None,
    seed: int = 0,
    provenance: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """PPO (the config's ``stage2`` hyper-parameters, its r_grasp reward) from a BC model
    in :func:`make_env`'s environment: ``critic_steps`` with the actor frozen (the value
    network learns the cloned policy's returns first), then ``steps`` of ordinary PPO with
    the action std set to ``exp(log_std)``. Writes ``out/model.zip``, ``vecnormalize.pkl``,
    ``policy.npz`` and ``curve.csv`` (the training learning-curve rows). The policy's
    provenance holds the fine-tune's settings, the training config and ``provenance``."""
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from swooper_rt.training.train import (
        _callback_class,
        config_provenance,
        make_ppo,
        write_curve,
    )

    torch.set_num_threads(1)
    out = Path(out)
    bc_model, bc_vn = load_bc(model_dir, cfg)
    env = make_env(cfg, cfg.n_envs, seed)
    vn = VecNormalize(env, norm_obs=True, norm_reward=cfg.normalize_reward, clip_obs=10.0)
    vn.obs_rms = bc_vn.obs_rms
    ppo = (
        cfg.stage2
        if learning_rate is None
        else dataclasses.replace(cfg.stage2, learning_rate=learning_rate)
    )
    model = make_ppo(vn, ppo, seed)
    model.policy.load_state_dict(bc_model.policy.state_dict())
    with torch.no_grad():
        model.policy.log_std.fill_(log_std)
    cb_cls = _callback_class()
    rows: list[dict[str, Any]] = []
    t0 = time.monotonic()
    if critic_steps > 0:
        _set_actor_trainable(model, False)
        cb = cb_cls("critic", out, critic_steps, 0, 10**12, False)
        model.learn(total_timesteps=critic_steps, callback=cb)
        rows += cb.rows
        _set_actor_trainable(model, True)
    cb = cb_cls("ppo", out, steps, 0, 10**12, False)  # its num_timesteps includes the critic's
    model.learn(total_timesteps=steps, callback=cb, reset_num_timesteps=False)
    rows += cb.rows
    wall = time.monotonic() - t0
    write_curve(out / "curve.csv", rows)
    prov = {
        "seed": seed,
        **(provenance or {}),
        "finetune": {"from": Path(model_dir).name, "steps": steps, "critic_steps": critic_steps,
                     "log_std": log_std, "wall_s": round(wall, 1)},
        **config_provenance(cfg, rows),
    }  # fmt: skip
    save_bc(model, vn, cfg, out, prov)
    return {"wall_s": round(wall, 1), "last_rows": rows[-3:]}


@dataclass(frozen=True)
class DaggerSpec:
    """DAgger rounds: ``rounds`` of ``samples`` visited states each, the expert flying with
    probability ``beta``, then a refit of ``epochs`` at ``lr`` on all data so far."""

    rounds: int
    samples: int
    beta: float
    epochs: int
    lr: float = 5e-4
    seed: int = 200


def dagger(
    model: Any,
    vn: Any,
    cfg: TrainingConfig,
    obs: np.ndarray,
    act: np.ndarray,
    spec: DaggerSpec,
    pilot_kwargs: dict[str, float],
    out: Path | None = None,
) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """Run ``spec``'s rounds on ``model`` in place; returns the aggregated data and a
    report per round. With ``out`` each round's labelled states go to ``dagger_K.npz``."""
    report = []
    for k in range(spec.rounds):
        env = make_env(cfg, cfg.n_envs, spec.seed + k)
        actor = torch_actor(model, vn)
        steps = math.ceil(spec.samples / cfg.n_envs)
        r = rollout(env, steps, actor, spec.beta, pilot_kwargs=pilot_kwargs)
        stats = episode_stats([ep for ep in r.episodes if not ep["expert"]])
        _log(f"round {k + 1}: learner {json.dumps(stats)}")
        obs, act = np.concatenate([obs, r.obs]), np.concatenate([act, r.act])
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(out / f"dagger_{k + 1}.npz", obs=r.obs, act=r.act)
        fit = bc_fit(model, vn, obs, act, spec.epochs, lr=spec.lr, seed=spec.seed + k, log=_log)
        report.append({"round": k + 1, "learner_rollout": stats, "fit": fit})
    return obs, act, report


PIPELINE_PILOT = {"settle_max_s": 0.3}
"""Expert overrides of the recipe: a 0.3 s hold at the pre-grasp point (the default 1.5 s
hold left 84 % of the cloned policy's episodes at rest there until the approach timed out)."""


@dataclass(frozen=True)
class PipelineSpec:
    """The bundled policy's recipe (defaults); smaller values make the test's tiny run."""

    samples: int = 1_000_000
    """Expert samples, clean and again with DART noise."""
    dart_noise: float = 0.15
    bc_epochs: int = 15
    dagger: tuple[DaggerSpec, ...] = (
        DaggerSpec(3, 250_000, 0.2, 8, seed=200),
        DaggerSpec(3, 250_000, 0.1, 6, seed=300),
    )
    finetune_steps: int = 3_000_000
    critic_steps: int = 500_000
    log_std: float = -2.0


def pipeline(
    cfg: TrainingConfig,
    out: str | Path,
    pilot_kwargs: dict[str, float] | None = None,
    seed: int = 0,
    spec: PipelineSpec = PipelineSpec(),
    command: str = "",
) -> dict[str, Any]:
    """The bundled policy's recipe (docs/training.md, :class:`PipelineSpec`): expert samples
    clean and with DART noise, BC, DAgger rounds, then PPO fine-tuning (critic-only warm-up,
    then PPO at a fixed log std). ``out`` receives ``bc/``, ``dagger/`` and ``finetune/``
    (each with ``policy.npz``), ``pipeline.json`` and ``curves.png``;
    ``out/finetune/policy.npz`` is the result; its provenance adds ``command``, the recipe,
    the expert's overrides and each stage's figures."""
    pk = dict(pilot_kwargs or PIPELINE_PILOT)
    out = Path(out)
    t0 = time.monotonic()
    summary: dict[str, Any] = {"pilot": pk, "seed": seed}
    o1, a1, s1 = collect(cfg, spec.samples, 800 + seed, noise=0.0, pilot_kwargs=pk)
    o2, a2, s2 = collect(cfg, spec.samples, 900 + seed, noise=spec.dart_noise, pilot_kwargs=pk)
    summary["expert"] = {"clean": s1, "dart": s2}
    obs, act = np.concatenate([o1, o2]), np.concatenate([a1, a2])
    model, vn = make_model(cfg, obs, seed)
    fit = bc_fit(model, vn, obs, act, spec.bc_epochs, 4096, 1e-3, seed=seed, log=_log)
    summary["bc"] = {k: v for k, v in fit.items() if k != "train_loss_per_epoch"}
    save_bc(model, vn, cfg, out / "bc", {"bc": summary["bc"]})
    rounds: list[dict[str, Any]] = []
    for d in spec.dagger:
        d = dataclasses.replace(d, seed=d.seed + seed)
        obs, act, rep = dagger(model, vn, cfg, obs, act, d, pk)
        for r in rep:
            rounds.append({"round": len(rounds) + 1, **r["learner_rollout"]})
    summary["dagger"] = rounds
    save_bc(model, vn, cfg, out / "dagger", {"dagger": rounds})
    summary["finetune"] = finetune(
        out / "dagger", cfg, out / "finetune", spec.finetune_steps, spec.log_std,
        spec.critic_steps, None, seed,
        {"tool": "swooper-rt train --stage demos", "command": command,
         "recipe": dataclasses.asdict(spec), "pilot": pk,
         "expert": {k: {"success_rate": v.get("success_rate"),
                        "grasp_speed_mps_mean": v.get("grasp_speed_mps_mean")}
                    for k, v in summary["expert"].items()},
         "bc": summary["bc"], "dagger": rounds},
    )  # fmt: skip
    summary["wall_s"] = round(time.monotonic() - t0, 1)
    (out / "pipeline.json").write_text(json.dumps(summary, indent=1, default=str))
    write_pipeline_curves(out)
    return summary


def write_pipeline_curves(out: str | Path) -> None:
    """``out/curves.png`` from the PPO fine-tune's learning curve (``finetune/curve.csv``:
    success rate and return vs environment steps, the critic warm-up then PPO)."""
    from swooper_rt.training.train import plot_curves, read_curve

    rows = read_curve(Path(out) / "finetune" / "curve.csv")
    if rows:
        plot_curves(rows, Path(out) / "curves.png", "demos pipeline: PPO fine-tune of the clone")


# ---------------------------------------------------------------------------- CLI


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def parse_pilot_kwargs(items: list[str]) -> dict[str, float]:
    """``["settle_max_s=0", ...]`` -> ``{"settle_max_s": 0.0}`` (ClassicalPilot parameters)."""
    known = set(ClassicalPilot.PARAMETERS)
    out: dict[str, float] = {}
    for it in items:
        key, sep, val = it.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"--pilot {it!r}: expected NAME=VALUE")
        if key not in known:
            raise ValueError(f"--pilot {it!r}: unknown parameter (known: {sorted(known)})")
        try:
            out[key] = float(val)
        except ValueError:
            raise ValueError(f"--pilot {it!r}: {val!r} is not a number") from None
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m swooper_rt.training.demos``: one subcommand a stage."""
    ap = argparse.ArgumentParser(prog="python -m swooper_rt.training.demos")
    ap.add_argument("--config", default=None, help="training config (default: the shipped one)")
    ap.add_argument(
        "--pilot", action="append", default=[], help="ClassicalPilot NAME=VALUE (repeatable)"
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("expert", help="the classical pilot's rates in the training env")
    e.add_argument("--episodes", type=int, default=256)
    e.add_argument("--seed", type=int, default=0)
    v = sub.add_parser("evaluate", help="a policy file in this module's env")
    v.add_argument("policy")
    v.add_argument("--episodes", type=int, default=512)
    v.add_argument("--seed", type=int, default=0)
    c = sub.add_parser("collect", help="expert demonstrations")
    c.add_argument("--samples", type=int, required=True)
    c.add_argument("--out", required=True)
    c.add_argument("--seed", type=int, default=100)
    c.add_argument("--noise", type=float, default=0.0, help="DART: max action noise std")
    b = sub.add_parser("bc", help="behaviour cloning")
    b.add_argument("--data", action="append", required=True)
    b.add_argument("--out", required=True)
    b.add_argument("--epochs", type=int, default=20)
    b.add_argument("--lr", type=float, default=1e-3)
    b.add_argument("--batch", type=int, default=4096)
    b.add_argument("--seed", type=int, default=0)
    d = sub.add_parser("dagger", help="DAgger rounds from a BC model")
    d.add_argument("--model", required=True)
    d.add_argument("--data", action="append", required=True)
    d.add_argument("--out", required=True)
    d.add_argument("--rounds", type=int, default=2)
    d.add_argument("--samples", type=int, default=300_000)
    d.add_argument("--beta", type=float, default=0.0)
    d.add_argument("--epochs", type=int, default=10)
    d.add_argument("--lr", type=float, default=5e-4)
    d.add_argument("--seed", type=int, default=200)
    f = sub.add_parser("finetune", help="PPO on the grasp task from a BC model")
    f.add_argument("--model", required=True)
    f.add_argument("--out", required=True)
    f.add_argument("--steps", type=int, default=3_000_000)
    f.add_argument("--critic-steps", type=int, default=500_000)
    f.add_argument("--log-std", type=float, default=-2.0)
    f.add_argument("--lr", type=float, default=None, help="default: stage2.learning_rate")
    f.add_argument("--seed", type=int, default=0)
    q = sub.add_parser("pipeline", help="the bundled policy's recipe, end to end (see below)")
    q.add_argument("--out", required=True)
    q.add_argument("--seed", type=int, default=0, help="offset of every stage's seed")
    s = sub.add_parser("stage1", help="a BC model as TRAINDIR/stage1 for `train --stage 2`")
    s.add_argument("--model", required=True)
    s.add_argument("--out", required=True)
    s.add_argument("--log-std", type=float, default=-2.0)
    return ap


def _print_json(value: Any) -> None:
    print(json.dumps(value, indent=1, default=str))


def _run_expert(a: argparse.Namespace, cfg: TrainingConfig, pk: dict[str, float]) -> None:
    _print_json(evaluate_expert(cfg, a.episodes, a.seed, pk))


def _run_evaluate(a: argparse.Namespace, cfg: TrainingConfig, pk: dict[str, float]) -> None:
    _print_json(evaluate_policy_file(a.policy, cfg, a.episodes, a.seed))


def _run_collect(a: argparse.Namespace, cfg: TrainingConfig, pk: dict[str, float]) -> None:
    obs, act, stats = collect(cfg, a.samples, a.seed, noise=a.noise, pilot_kwargs=pk)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out, obs=obs, act=act)
    _print_json({"samples": len(obs), **stats})


def _run_bc(a: argparse.Namespace, cfg: TrainingConfig, pk: dict[str, float]) -> None:
    obs, act = load_data(a.data)
    model, vn = make_model(cfg, obs, a.seed)
    fit = bc_fit(model, vn, obs, act, a.epochs, a.batch, a.lr, seed=a.seed, log=_log)
    prov = {"bc": {k: v for k, v in fit.items() if k != "train_loss_per_epoch"}}
    save_bc(model, vn, cfg, a.out, prov)
    (Path(a.out) / "bc.json").write_text(json.dumps(fit, indent=1))
    _print_json(fit)


def _run_dagger(a: argparse.Namespace, cfg: TrainingConfig, pk: dict[str, float]) -> None:
    obs, act = load_data(a.data)
    model, vn = load_bc(a.model, cfg)
    out = Path(a.out)
    d = DaggerSpec(a.rounds, a.samples, a.beta, a.epochs, a.lr, a.seed)
    obs, act, report = dagger(model, vn, cfg, obs, act, d, pk, out)
    prov = {"dagger": [{"round": r["round"], "samples": r["fit"]["samples"]} for r in report]}
    save_bc(model, vn, cfg, out, prov)
    (out / "dagger.json").write_text(json.dumps(report, indent=1))
    _print_json(report[-1])


def _run_pipeline(a: argparse.Namespace, cfg: TrainingConfig, pk: dict[str, float]) -> None:
    _print_json(pipeline(cfg, a.out, pk, a.seed))


def _run_finetune(a: argparse.Namespace, cfg: TrainingConfig, pk: dict[str, float]) -> None:
    _print_json(finetune(a.model, cfg, a.out, a.steps, a.log_std, a.critic_steps, a.lr, a.seed))


def _run_stage1(a: argparse.Namespace, cfg: TrainingConfig, pk: dict[str, float]) -> None:
    model, vn = load_bc(a.model, cfg)
    dst = Path(a.out) / "stage1"
    save_bc(model, vn, cfg, dst, {"source": str(a.model)}, a.log_std)
    (dst / "stage.json").write_text(json.dumps({"steps": 0, "wall_time_s": 0.0}))
    shutil.rmtree(dst / "checkpoints", ignore_errors=True)
    print(str(dst))


_SUBCOMMANDS: dict[str, Callable[[argparse.Namespace, TrainingConfig, dict[str, float]], None]] = {
    "expert": _run_expert,
    "evaluate": _run_evaluate,
    "collect": _run_collect,
    "bc": _run_bc,
    "dagger": _run_dagger,
    "pipeline": _run_pipeline,
    "finetune": _run_finetune,
    "stage1": _run_stage1,
}


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    cfg = load_training_config(a.config)
    try:
        pk = parse_pilot_kwargs(a.pilot)
    except ValueError as exc:
        ap.error(str(exc))
    _SUBCOMMANDS[a.cmd](a, cfg, pk)
    return 0


if __name__ == "__main__":
    sys.exit(main())
