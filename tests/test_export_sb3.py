"""SB3 PPO -> policy file: NumPy output equals model.predict(deterministic=True)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")
gym = pytest.importorskip("gymnasium")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

from swooper_rt.control.contract import ActionScaling, clip_action  # noqa: E402
from swooper_rt.control.policy import load_policy  # noqa: E402
from swooper_rt.training.export import export_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


class Box17(gym.Env):
    observation_space = gym.spaces.Box(-np.inf, np.inf, (17,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(17, np.float32), {}

    def step(self, action):
        return np.zeros(17, np.float32), 0.0, False, False, {}


def paper_model(env) -> PPO:
    kw = dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh)
    model = PPO("MlpPolicy", env, policy_kwargs=kw, seed=3, device="cpu")
    with torch.no_grad():  # make the output layer non-trivial (SB3 inits it near zero)
        model.policy.action_net.weight.normal_(0, 0.15)
        model.policy.action_net.bias.normal_(0, 0.2)
    return model


def test_numpy_equals_sb3_predict(tmp_path: Path) -> None:
    model = paper_model(Box17())
    out = export_model(model, tmp_path / "p.npz", ActionScaling(), provenance={"seed": 3})
    pol = load_policy(out)
    obs = np.random.default_rng(0).standard_normal((200, 17)).astype(np.float32) * 2
    # one torch thread, as the runtime comparison (tools/bench.py) runs it: with two, on this
    # AMX-capable host, the second thread's half of the batch came out up to 1e-4 off in 2
    # of 10 runs (0 of 10 with one thread)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        expected, _ = model.predict(obs, deterministic=True)
    finally:
        torch.set_num_threads(threads)
    got = np.array([clip_action(pol(o.astype(np.float64))) for o in obs])
    np.testing.assert_allclose(got, expected, atol=1e-6)
    assert np.any(np.abs(expected) >= 1.0)  # clipping is exercised
    assert np.any(np.abs(expected) < 0.9)
    assert pol.manifest["provenance"]["seed"] == 3


def test_vecnormalize_export(tmp_path: Path) -> None:
    venv = VecNormalize(DummyVecEnv([Box17]), norm_obs=True, norm_reward=False)
    venv.obs_rms.mean = np.linspace(-1, 1, 17)
    venv.obs_rms.var = np.linspace(0.2, 3, 17)
    model = paper_model(venv)
    vpath = tmp_path / "vn.pkl"
    venv.save(str(vpath))
    zpath = tmp_path / "m.zip"
    model.save(str(zpath))
    out = tmp_path / "p.npz"
    r = subprocess.run(
        [sys.executable, "tools/export_sb3.py", str(zpath), str(out), "--vecnormalize", str(vpath)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert r.returncode == 0, r.stderr
    pol = load_policy(out)
    obs = np.random.default_rng(1).standard_normal((50, 17)).astype(np.float32) * 3
    normed = venv.normalize_obs(obs)
    expected, _ = model.predict(normed, deterministic=True)
    got = np.array([clip_action(pol(o.astype(np.float64))) for o in obs])
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_wrong_activation_refused(tmp_path: Path) -> None:
    from swooper_rt.training.export import ExportError

    model = PPO("MlpPolicy", Box17(), seed=0, device="cpu")  # SB3 default activation is tanh
    model.policy.activation_fn = torch.nn.ReLU
    with pytest.raises(ExportError, match="tanh"):
        export_model(model, tmp_path / "x.npz", ActionScaling())
