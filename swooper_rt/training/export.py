"""Export a Stable-Baselines3 PPO model (+ optional VecNormalize) to a swooper policy file.

SB3's ``MlpPolicy`` with ``net_arch=dict(pi=[64, 64], vf=[64, 64])`` and
``activation_fn=nn.Tanh`` keeps the actor as ``mlp_extractor.policy_net.{0,2}``
(Linear layers; 1 and 3 are the tanh) and ``action_net`` (linear output). The
deterministic action is ``clip(action_net(policy_net(x)))``; the value network
and ``log_std`` are not needed to fly.
"""

from __future__ import annotations

import pickle
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt.control.contract import ACT_DIM, OBS_DIM, ActionScaling
from swooper_rt.control.policy import save_policy


class ExportError(ValueError):
    pass


def actor_layers(state_dict: dict[str, Any]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Actor weights ``(out, in)`` and biases from an SB3 ActorCriticPolicy state_dict."""
    idx = sorted(
        {
            int(k.split(".")[2])
            for k in state_dict
            if k.startswith("mlp_extractor.policy_net.") and k.endswith(".weight")
        }
    )
    names = [f"mlp_extractor.policy_net.{i}" for i in idx] + ["action_net"]
    ws, bs = [], []
    for n in names:
        if f"{n}.weight" not in state_dict:
            raise ExportError(f"state_dict lacks {n}.weight (not an SB3 MlpPolicy actor)")
        ws.append(state_dict[f"{n}.weight"].detach().cpu().numpy().astype(np.float64))
        bs.append(state_dict[f"{n}.bias"].detach().cpu().numpy().astype(np.float64))
    return ws, bs


def git_commit(cwd: Path | None = None) -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=cwd
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def export_model(
    model: Any,
    out: str | Path,
    scaling: ActionScaling,
    vecnormalize: Any | None = None,
    provenance: dict[str, Any] | None = None,
    control_rate_hz: float = 30.0,
) -> Path:
    """Write ``model`` (a loaded SB3 PPO, trained on the runtime's observation contract) as
    a policy file."""
    import torch.nn as nn

    policy = model.policy
    if getattr(policy, "activation_fn", None) is not nn.Tanh:
        raise ExportError("policy activation must be tanh (policy_kwargs activation_fn=nn.Tanh)")
    if getattr(policy, "squash_output", False):
        raise ExportError("squashed (tanh-output) policies are not the paper's network")
    ws, bs = actor_layers(policy.state_dict())
    if ws[0].shape[1] != OBS_DIM or ws[-1].shape[0] != ACT_DIM:
        raise ExportError(f"network maps {ws[0].shape[1]} -> {ws[-1].shape[0]}, need 17 -> 5")
    mean = var = None
    clip, eps = 10.0, 1e-8
    if vecnormalize is not None:
        if not getattr(vecnormalize, "norm_obs", True):
            vecnormalize = None
        else:
            mean = np.asarray(vecnormalize.obs_rms.mean, dtype=np.float64)
            var = np.asarray(vecnormalize.obs_rms.var, dtype=np.float64)
            clip, eps = float(vecnormalize.clip_obs), float(vecnormalize.epsilon)
    prov = {
        "tool": "swooper_rt.training.export (stable-baselines3 PPO)",
        "commit": git_commit(),
        "exported": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "num_timesteps": int(getattr(model, "num_timesteps", 0)),
        "seed": getattr(model, "seed", None),
    }
    prov.update(provenance or {})
    return save_policy(out, ws, bs, scaling, prov, control_rate_hz, mean, var, clip, eps)


def export_files(
    model_zip: str | Path,
    out: str | Path,
    vecnormalize_pkl: str | Path | None = None,
    scaling: ActionScaling | None = None,
    provenance: dict[str, Any] | None = None,
) -> Path:
    from stable_baselines3 import PPO

    model = PPO.load(str(model_zip), device="cpu")
    vn = None
    if vecnormalize_pkl is not None:
        with open(vecnormalize_pkl, "rb") as fh:
            vn = pickle.load(fh)  # SB3's own format; only load files you made
    prov = {"source": Path(model_zip).name, **(provenance or {})}
    return export_model(model, out, scaling or ActionScaling(), vn, prov)
