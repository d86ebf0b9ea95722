"""The mirror-symmetric policy (``training/symmetry.py``): the projection makes the paper's
MLP exactly equivariant under the chosen mirrors, PPO keeps it so, and the exported file
flies it."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from swooper_rt.control.policy import MlpPolicy, load_policy
from swooper_rt.training.config import PpoConfig, load_training_config
from swooper_rt.training.symmetry import group_signs, symmetrize, symmetry_error

SCALE = (0.5,) * 3 + (0.3, 0.3, 0.6) + (1.0,) * 3 + (2.0,) * 3 + (0.5,) * 4 + (1.0,)


def random_net(seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rnd = np.random.default_rng(seed)
    sizes = [17, 64, 64, 5]
    ws = [rnd.normal(0, 0.4, (o, i)) for i, o in itertools.pairwise(sizes)]
    bs = [rnd.normal(0, 0.2, o) for o in sizes[1:]]
    return ws, bs


def test_the_mirrors_flip_the_entries_they_should() -> None:
    obs, act = group_signs("xy")
    assert np.all(obs[0] == 1) and np.all(act[0] == 1)  # the identity
    # y mirror: p-p_d y, roll, yaw error, v y, omega x, z, previous roll and yaw rate
    assert np.flatnonzero(obs[2] < 0).tolist() == [1, 3, 5, 7, 9, 11, 13, 15]
    assert np.flatnonzero(act[2] < 0).tolist() == [1, 3]
    # x mirror: p-p_d x, pitch, yaw error, v x, omega y, z, previous pitch and yaw rate
    assert np.flatnonzero(obs[1] < 0).tolist() == [0, 4, 5, 6, 10, 11, 14, 15]
    assert np.flatnonzero(act[1] < 0).tolist() == [2, 3]
    np.testing.assert_array_equal(obs[3], obs[1] * obs[2])


@pytest.mark.parametrize(("mirrors", "zero"), [("y", [1, 3]), ("xy", [1, 2, 3])])
def test_the_projection_is_equivariant_and_idempotent(mirrors: str, zero: list[int]) -> None:
    ws, bs = random_net()
    assert symmetry_error(ws, bs, mirrors) > 0.1
    pw, pb = symmetrize(ws, bs, mirrors)
    assert symmetry_error(pw, pb, mirrors) < 1e-12
    mlp, raw = MlpPolicy(pw, pb), MlpPolicy(ws, bs)
    s = np.random.default_rng(1).normal(size=(200, 17))
    obs, act = group_signs(mirrors)
    for o, a in zip(obs, act, strict=True):
        np.testing.assert_allclose(mlp.forward_batch(s * o), mlp.forward_batch(s) * a, atol=1e-12)
    # a state every mirror leaves unchanged gets exactly zero of each odd action
    fixed = s * np.prod([o > 0 for o in obs], axis=0)
    assert np.max(np.abs(mlp.forward_batch(fixed)[:, zero])) < 1e-12
    assert np.max(np.abs(raw.forward_batch(fixed)[:, zero])) > 0.01  # the raw net has a bias


def test_ppo_keeps_the_policy_symmetric_and_the_file_flies_it(tmp_path) -> None:
    from swooper_rt.training.train import train

    cfg = load_training_config()
    tiny = PpoConfig(total_steps=2048, n_steps=64, batch_size=512, n_epochs=2)
    cfg = dataclasses.replace(
        cfg, n_envs=16, mirror_symmetry="xy", obs_scale=SCALE, stage1=tiny, stage2=tiny,
        checkpoint_every_steps=10**6,
    )  # fmt: skip
    train(cfg, "both", tmp_path / "run", progress=False)
    pol = load_policy(tmp_path / "run" / "policy.npz")
    assert symmetry_error(pol.mlp.weights, pol.mlp.biases, "xy") < 1e-6
    s = np.random.default_rng(2).normal(size=(100, 17))
    obs, act = group_signs("xy")
    for o, a in zip(obs, act, strict=True):
        np.testing.assert_allclose(
            pol.mlp.forward_batch(s * o), pol.mlp.forward_batch(s) * a, atol=1e-6
        )


def test_a_symmetric_policy_needs_a_fixed_normalisation(tmp_path) -> None:
    from swooper_rt.config import ConfigError
    from swooper_rt.training.config import load_training_config as load

    path = tmp_path / "t.yaml"
    path.write_text("mirror_symmetry: y\n")
    with pytest.raises(ConfigError, match="mirror_symmetry: needs obs_scale"):
        load(path)
