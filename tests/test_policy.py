"""Policy file: round trip, self-test, and refusal of every kind of bad file."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import (
    MlpPolicy,
    PolicyError,
    load_policy,
    policy_digest,
    save_policy,
)


def random_net(seed: int = 0, sizes=(17, 64, 64, 5)):
    rng = np.random.default_rng(seed)
    ws = [rng.standard_normal((o, i)) * 0.3 for i, o in itertools.pairwise(sizes)]
    bs = [rng.standard_normal(o) * 0.1 for o in sizes[1:]]
    return ws, bs


def reference_forward(ws, bs, x):
    h = x
    for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
        h = w @ h + b
        if i < len(ws) - 1:
            h = np.tanh(h)
    return h


@pytest.fixture
def policy_file(tmp_path: Path) -> Path:
    ws, bs = random_net()
    return save_policy(tmp_path / "p.npz", ws, bs, ActionScaling(), {"tool": "test", "seed": 0})


def test_round_trip_and_forward(policy_file: Path) -> None:
    pol = load_policy(policy_file)
    ws, bs = random_net()
    x = np.linspace(-1, 1, 17)
    np.testing.assert_allclose(pol(x), reference_forward(ws, bs, x), atol=1e-12)
    assert pol.manifest["hidden"] == [64, 64]
    assert pol.control_rate_hz == 30.0
    assert len(pol.sha256) == 64


def test_forward_does_not_alias_buffers(policy_file: Path) -> None:
    pol = load_policy(policy_file)
    a = pol(np.zeros(17))
    b = pol(np.ones(17))
    assert not np.allclose(a, b)
    np.testing.assert_allclose(a, pol(np.zeros(17)))


def test_normalisation_matches_vecnormalize(tmp_path: Path) -> None:
    ws, bs = random_net(1)
    mean, var = np.arange(17) * 0.1, np.linspace(0.5, 2.0, 17)
    p = save_policy(tmp_path / "n.npz", ws, bs, ActionScaling(), {}, obs_mean=mean, obs_var=var)
    pol = load_policy(p)
    x = np.full(17, 100.0)
    xn = np.clip((x - mean) / np.sqrt(var + 1e-8), -10, 10)
    np.testing.assert_allclose(pol(x), reference_forward(ws, bs, xn), atol=1e-12)


def test_normalised_clip_on_both_sides_and_for_non_finite_values(tmp_path: Path) -> None:
    """The observation clip (minimum/maximum against bound arrays) gives what np.clip
    gives: both bounds, infinities; NaN passes through (the core rejects the NaN action it
    makes)."""
    ws, bs = random_net(2)
    mean, var = np.zeros(17), np.ones(17)
    p = save_policy(tmp_path / "c.npz", ws, bs, ActionScaling(), {}, obs_mean=mean, obs_var=var)
    pol = load_policy(p)
    x = np.array([1e6, -1e6, np.inf, -np.inf, 3.0, -3.0, 10.0, -10.0, 0.0] + [0.5] * 8)
    xn = np.clip((x - mean) / np.sqrt(var + 1e-8), -10, 10)
    np.testing.assert_allclose(pol(x), reference_forward(ws, bs, xn), atol=1e-12)
    x[4] = np.nan
    assert np.isnan(pol(x)).all()


def test_batch_equals_single(policy_file: Path) -> None:
    pol = load_policy(policy_file)
    xs = np.random.default_rng(3).standard_normal((10, 17))
    batch = pol.mlp.forward_batch(xs)
    for x, y in zip(xs, batch, strict=True):
        np.testing.assert_allclose(pol(x), y, atol=1e-12)


def rewrite(src: Path, dst: Path, mutate) -> Path:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    manifest = json.loads(str(arrays.pop("manifest")))
    mutate(arrays, manifest)
    with dst.open("wb") as fh:
        np.savez(fh, manifest=np.array(json.dumps(manifest)), **arrays)
    return dst


def _nan(a, m):
    a["w1"][3, 4] = np.nan
    m["policy_sha256"] = policy_digest(a, m)


def _shape(a, m):
    a["w1"] = a["w1"][:, :60]
    m["policy_sha256"] = policy_digest(a, m)


def _tamper(a, m):
    a["b2"][0] += 1e-3


def _selftest(a, m):
    m["self_test"]["outputs"][2][1] += 0.5


def _version(a, m):
    m["format_version"] = 99


def _layout(a, m):
    m["obs_layout"] = list(reversed(m["obs_layout"]))


def _scaling(a, m):
    m["action_scaling"]["thrust_scale"] = -1.0


def _no_manifest_key(a, m):
    del m["provenance"]


def _frame(a, m):
    m["obs_frame"] = "world"


def _hand_over_frame(a, m):
    m["obs_frame"] = "handover"


def _no_frame(a, m):
    del m["obs_frame"]


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (_nan, "non-finite"),
        (_shape, "shape"),
        (_tamper, "policy_sha256 mismatch"),
        (_selftest, "self-test failed"),
        (_version, "unknown format_version 99"),
        (_layout, "obs_layout"),
        (_scaling, "action_scaling invalid"),
        (_no_manifest_key, "lacks 'provenance'"),
        (_frame, "obs_frame 'world': the runtime builds the observation in the 'desired'"),
        (_hand_over_frame, "obs_frame 'handover'"),
        (_no_frame, "a file without the key is a hand-over frame policy"),
    ],
)
def test_bad_files_are_refused(policy_file: Path, tmp_path: Path, mutate, message: str) -> None:
    bad = rewrite(policy_file, tmp_path / "bad.npz", mutate)
    with pytest.raises(PolicyError, match=message):
        load_policy(bad)


def test_not_an_npz(tmp_path: Path) -> None:
    p = tmp_path / "junk.npz"
    p.write_bytes(b"this is not a zip file")
    with pytest.raises(PolicyError, match=r"junk\.npz: not an .npz archive"):
        load_policy(p)
    with pytest.raises(PolicyError, match="file not found"):
        load_policy(tmp_path / "missing.npz")


def test_mlp_without_normalisation_copies_input() -> None:
    ws, bs = random_net(2)
    mlp = MlpPolicy(ws, bs)
    x = np.ones(17)
    mlp.forward(x)
    np.testing.assert_array_equal(x, np.ones(17))


def test_policy_files_declare_the_desired_yaw_frame(policy_file: Path) -> None:
    assert load_policy(policy_file).manifest["obs_frame"] == "desired"
