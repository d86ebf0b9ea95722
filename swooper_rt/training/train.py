"""Two-stage PPO training (Learning-to-fly, then Learning-to-grasp) and the from-scratch run.

``train(cfg, stage, out)`` writes into ``out``::

    stage1/ stage2/ scratch/   model.zip, vecnormalize.pkl, curve.csv, checkpoints/
    curves.csv, curves.png     success rate and return vs environment steps (Fig. 4)
    policy.npz                 the exported policy (manifest with full provenance)

PPO as the paper: SB3 ``MlpPolicy``, ``net_arch`` pi/vf [64, 64], tanh.
Stage 2 starts from the stage-1 weights and observation statistics.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd

from swooper_rt.control.contract import ACT_DIM
from swooper_rt.training.config import PpoConfig, TrainingConfig, action_scaling
from swooper_rt.training.env import SwoopVecEnv
from swooper_rt.training.export import export_model, git_commit

Stage = Literal["1", "2", "both", "scratch"]
CURVE_FIELDS = (
    "stage", "steps", "wall_s", "episodes", "mean_return", "success_rate", "crash_rate",
    "grasp_rate", "mean_grasp_speed_mps", "yaw_range_deg",
)  # fmt: skip


def _callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class CurveCallback(BaseCallback):
        """Learning curve rows per rollout, checkpoints, and a tqdm progress bar."""

        def __init__(
            self,
            stage: str,
            out: Path,
            total: int,
            step_offset: int,
            checkpoint_every: int,
            progress: bool,
            log_std_final: float | None = None,
            log_std_init: float = 0.0,
        ) -> None:
            super().__init__()
            self.log_std_final = log_std_final
            self.log_std_init = log_std_init
            self._cap_start = log_std_init
            self.stage, self.out, self.total = stage, out, total
            self.offset = step_offset
            self.checkpoint_every = checkpoint_every
            self.progress = progress
            self.rows: list[dict[str, Any]] = []
            self._eps: list[tuple[float, bool, bool, bool, float]] = []
            self._t0 = time.monotonic()
            self._next_ckpt = checkpoint_every
            self._bar = None

        def _on_training_start(self) -> None:
            if self.log_std_final is not None:
                current = float(self.model.policy.log_std.detach().max())
                self._cap_start = min(self.log_std_init, current)
            if self.progress:
                from tqdm import tqdm

                self._bar = tqdm(total=self.total, desc=f"stage {self.stage}", unit="step")

        def log_std_cap(self) -> float | None:
            """Current cap on the log std (None: no cap): linear in the stage's steps."""
            if self.log_std_final is None:
                return None
            frac = min(1.0, self.model.num_timesteps / max(1, self.total))
            return self._cap_start + (self.log_std_final - self._cap_start) * frac

        def _on_rollout_start(self) -> None:
            frac = min(1.0, self.model.num_timesteps / max(1, self.total))
            self.training_env.env_method("set_progress", frac)
            cap = self.log_std_cap()
            if cap is not None:
                import torch

                with torch.no_grad():
                    self.model.policy.log_std.clamp_(max=cap)

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                ep = info.get("episode")
                if ep is not None:
                    self._eps.append(
                        (
                            ep["r"],
                            info["is_success"],
                            info["crash"],
                            info["grasped"],
                            info["grasp_speed"],
                        )
                    )
            if self._bar is not None:
                self._bar.update(self.training_env.num_envs)
            if self.num_timesteps >= self._next_ckpt:
                self._next_ckpt += self.checkpoint_every
                ck = self.out / "checkpoints"
                ck.mkdir(parents=True, exist_ok=True)
                self.model.save(ck / f"model_{self.num_timesteps}.zip")
                self.training_env.save(str(ck / f"vecnormalize_{self.num_timesteps}.pkl"))
            return True

        def _on_rollout_end(self) -> None:
            eps, self._eps = self._eps, []
            if not eps:
                return
            r = np.array([e[0] for e in eps])
            speeds = [e[4] for e in eps if e[3] and math.isfinite(e[4])]
            env = self.training_env.venv if hasattr(self.training_env, "venv") else None
            yaw_range = env.curriculum.range_deg if env is not None else float("nan")
            row = {
                "stage": self.stage,
                "steps": self.offset + self.num_timesteps,
                "wall_s": round(time.monotonic() - self._t0, 1),
                "episodes": len(eps),
                "mean_return": float(r.mean()),
                "success_rate": float(np.mean([e[1] for e in eps])),
                "crash_rate": float(np.mean([e[2] for e in eps])),
                "grasp_rate": float(np.mean([e[3] for e in eps])),
                "mean_grasp_speed_mps": float(np.mean(speeds)) if speeds else float("nan"),
                "yaw_range_deg": yaw_range,
            }
            self.rows.append(row)
            write_curve(self.out / "curve.csv", self.rows)
            if self._bar is not None:
                self._bar.set_postfix(
                    ret=f"{row['mean_return']:.1f}",
                    succ=f"{row['success_rate']:.2f}",
                    crash=f"{row['crash_rate']:.2f}",
                    yaw=f"{yaw_range:.0f}",
                )

        def _on_training_end(self) -> None:
            if self._bar is not None:
                self._bar.close()

    return CurveCallback


def write_curve(path: Path, rows: list[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CURVE_FIELDS)
        w.writeheader()
        w.writerows(rows)


def read_curve(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    with open(path) as fh:
        return list(csv.DictReader(fh))


def plot_curves(rows: list[dict[str, Any]], out_png: Path, title: str) -> None:
    """Success rate and mean episode return vs environment steps, one line per stage."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for stage in sorted({str(r["stage"]) for r in rows}):
        sel = [r for r in rows if str(r["stage"]) == stage]
        x = [float(r["steps"]) / 1e6 for r in sel]
        ax1.plot(x, [float(r["success_rate"]) for r in sel], label=f"stage {stage}")
        ax2.plot(x, [float(r["mean_return"]) for r in sel], label=f"stage {stage}")
    ax1.set_ylabel("success rate")
    ax1.set_ylim(-0.02, 1.02)
    ax2.set_ylabel("mean episode return")
    ax2.set_xlabel("environment steps [M]")
    ax1.set_title(title)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def learning_rate_schedule(p: PpoConfig) -> float | Callable[[float], float]:
    """SB3's learning rate: constant, or linear from ``learning_rate`` to
    ``learning_rate_final`` over the stage (SB3 passes the remaining progress, 1 -> 0)."""
    if p.learning_rate_final is None:
        return p.learning_rate
    lo, hi = p.learning_rate_final, p.learning_rate
    return lambda remaining: lo + (hi - lo) * remaining


def make_ppo(env: Any, p: PpoConfig, seed: int, verbose: int = 0) -> Any:
    """SB3 PPO with the paper's network (pi/vf [64, 64], tanh)."""
    import torch.nn as nn
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger, make_output_format

    model = PPO(
        "MlpPolicy",
        env,
        learning_rate=learning_rate_schedule(p),
        n_steps=p.n_steps,
        batch_size=p.batch_size,
        n_epochs=p.n_epochs,
        gamma=p.gamma,
        gae_lambda=p.gae_lambda,
        clip_range=p.clip_range,
        ent_coef=p.ent_coef,
        vf_coef=p.vf_coef,
        max_grad_norm=p.max_grad_norm,
        target_kl=p.target_kl,
        policy_kwargs={
            "net_arch": {"pi": [64, 64], "vf": [64, 64]},
            "activation_fn": nn.Tanh,
            "log_std_init": p.log_std_init,
        },
        seed=seed,
        device="cpu",
        verbose=verbose,
    )
    # curves come from our callback; SB3's own default logger leaves an empty
    # SB3-<date> folder in the temp dir per learn() call
    outputs = [make_output_format("stdout", "")] if verbose else []
    model.set_logger(Logger(folder=None, output_formats=outputs))
    return model


class FixedObsStats(RunningMeanStd):
    """Observation statistics that training does not move (``obs_scale``): mean 0,
    variance the squared scales (VecNormalize's ``RunningMeanStd``, without updates)."""

    def __init__(self, scale: tuple[float, ...]) -> None:
        super().__init__(shape=(len(scale),))
        self.var = np.square(np.asarray(scale, dtype=np.float64))

    def update(self, arr: np.ndarray) -> None:
        return None


def wrap_env(env: Any, cfg: TrainingConfig, obs_rms: Any | None = None) -> Any:
    """``env`` behind SB3's VecNormalize as the config says: observation statistics from
    ``obs_rms`` (a previous stage's), else fixed (``obs_scale``) or running."""
    from stable_baselines3.common.vec_env import VecNormalize

    vn = VecNormalize(
        env, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward, clip_obs=10.0
    )
    if obs_rms is not None:
        vn.obs_rms = obs_rms
    elif cfg.obs_scale is not None:
        vn.obs_rms = FixedObsStats(cfg.obs_scale)
    return vn


def _wrap(cfg: TrainingConfig, task: str, seed: int, obs_rms: Any | None = None) -> Any:
    return wrap_env(SwoopVecEnv(cfg, task, seed=seed), cfg, obs_rms)  # type: ignore[arg-type]


def run_stage(
    cfg: TrainingConfig,
    name: str,
    task: str,
    ppo_cfg: PpoConfig,
    out: Path,
    init_from: Any | None = None,
    step_offset: int = 0,
    progress: bool = True,
    total_steps: int | None = None,
) -> tuple[Any, Any, list[dict[str, Any]], float]:
    """Train one stage; returns (model, vecnormalize, curve rows, wall seconds)."""
    import torch

    seed = cfg.seed + {"1": 0, "2": 1000, "scratch": 2000}.get(name, 0)
    torch.set_num_threads(1)
    obs_rms = init_from[1].obs_rms if init_from is not None else None
    env = _wrap(cfg, task, seed, obs_rms)
    model = make_ppo(env, ppo_cfg, seed)
    if init_from is not None:
        model.policy.load_state_dict(init_from[0].policy.state_dict())
    if cfg.mirror_symmetry != "none":
        from swooper_rt.training.symmetry import MirrorProjection

        MirrorProjection(model.policy, cfg.mirror_symmetry).attach()
    if ppo_cfg.gripper_log_std is not None:
        with torch.no_grad():
            model.policy.log_std[ACT_DIM - 1] = ppo_cfg.gripper_log_std  # the gripper action
    if ppo_cfg.flight_log_std is not None:
        with torch.no_grad():
            model.policy.log_std[: ACT_DIM - 1] = ppo_cfg.flight_log_std
    total = total_steps if total_steps is not None else ppo_cfg.total_steps
    cb = _callback_class()(
        name, out, total, step_offset, cfg.checkpoint_every_steps, progress,
        ppo_cfg.log_std_final, ppo_cfg.log_std_init,
    )  # fmt: skip
    t0 = time.monotonic()
    model.learn(total_timesteps=total, callback=cb)
    wall = time.monotonic() - t0
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "model.zip")
    env.save(str(out / "vecnormalize.pkl"))
    info = {"steps": step_offset + model.num_timesteps, "wall_time_s": round(wall, 1)}
    (out / "stage.json").write_text(json.dumps(info))
    return model, env, cb.rows, wall


def config_dict(cfg: TrainingConfig) -> dict[str, Any]:
    d = dataclasses.asdict(cfg)
    d.pop("source", None)
    return d


def config_provenance(cfg: TrainingConfig, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The manifest's record of what trained a policy: the whole training config, its
    file's name and the last learning-curve row."""
    return {
        "config": config_dict(cfg),
        "config_file": Path(cfg.source).name if cfg.source else "",
        "final_curve_row": rows[-1] if rows else {},
    }


STAGE_DIRS = {"1": "stage1", "2": "stage2", "scratch": "scratch"}
METHODS = {
    "1": "ppo-stage1",
    "2": "ppo-two-stage",
    "both": "ppo-two-stage",
    "scratch": "ppo-scratch",
}
"""The manifest's ``provenance.method`` per ``--stage``: PPO only, no demonstrations (the
demonstration recipe, ``training/demos.py``, writes ``"demos"``)."""
STAGES_OF = {"1": ("1",), "2": ("1", "2"), "both": ("1", "2"), "scratch": ("scratch",)}


def train(
    cfg: TrainingConfig,
    stage: Stage,
    out: str | Path,
    progress: bool = True,
    steps_override: int | None = None,
    command: str = "",
) -> dict[str, Any]:
    """Run ``stage`` ("1", "2", "both" or "scratch") into ``out``; returns a summary dict.
    ``--stage 2`` continues from ``out/stage1`` (written by an earlier ``--stage 1``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = vn = None
    if stage in ("1", "both"):
        model, vn, _, _ = run_stage(
            cfg, "1", "fly", cfg.stage1, out / "stage1", None, 0, progress, steps_override
        )
    if stage in ("2", "both"):
        if model is None:
            model, vn = _load_stage(out / "stage1")
        model, vn, _, _ = run_stage(
            cfg, "2", "grasp", cfg.stage2, out / "stage2", (model, vn), model.num_timesteps,
            progress, steps_override,
        )  # fmt: skip
    if stage == "scratch":
        model, vn, _, _ = run_stage(
            cfg, "scratch", "grasp", cfg.scratch, out / "scratch", None, 0, progress,
            steps_override,
        )  # fmt: skip
    assert model is not None and vn is not None
    return finish(cfg, stage, out, model, vn, command)


def stage_info(folder: Path) -> dict[str, Any]:
    """Steps and wall time of a finished stage (its ``stage.json``, else its curve)."""
    f = folder / "stage.json"
    if f.is_file():
        return json.loads(f.read_text())
    rows = read_curve(folder / "curve.csv")
    if not rows:
        return {"steps": 0, "wall_time_s": 0.0}
    return {"steps": int(float(rows[-1]["steps"])), "wall_time_s": float(rows[-1]["wall_s"])}


def finish(
    cfg: TrainingConfig, stage: Stage, out: Path, model: Any, vn: Any, command: str
) -> dict[str, Any]:
    """Curves of every stage of this policy (CSV + PNG), the exported policy, summary.json."""
    stages = STAGES_OF[stage]
    rows: list[dict[str, Any]] = []
    walls: dict[str, float] = {}
    for name in stages:
        folder = out / STAGE_DIRS[name]
        rows += read_curve(folder / "curve.csv")
        walls[name] = round(float(stage_info(folder)["wall_time_s"]), 1)
    steps = int(float(rows[-1]["steps"])) if rows else int(model.num_timesteps)
    write_curve(out / "curves.csv", rows)
    if rows:
        plot_curves(rows, out / "curves.png", f"swooper-rt train --stage {stage}")
    provenance = {
        "tool": "swooper-rt train",
        "method": METHODS[stage],
        "command": command,
        "commit": git_commit(),
        "seed": cfg.seed,
        "stage": stage,
        "steps": steps,
        "wall_time_s": walls,
        "wall_time_total_s": round(sum(walls.values()), 1),
        **config_provenance(cfg, rows),
    }
    scaling = action_scaling(cfg)
    policy = export_model(model, out / "policy.npz", scaling, vn, provenance, cfg.control_hz)
    summary = {
        "policy": str(policy), "stage": stage, "steps": steps, "wall_time_s": walls,
        "last": rows[-1:],
    }  # fmt: skip
    # written last and whole: a sweep takes a run with this file (and this config) as done
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps({**summary, "config": config_dict(cfg)}, indent=2, default=str))
    os.replace(tmp, out / "summary.json")
    return summary


def _load_stage(folder: Path) -> tuple[Any, Any]:
    import pickle

    from stable_baselines3 import PPO

    model = PPO.load(str(folder / "model.zip"), device="cpu")
    with open(folder / "vecnormalize.pkl", "rb") as fh:
        vn = pickle.load(fh)  # our own file, written by run_stage
    return model, vn
