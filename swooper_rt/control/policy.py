"""The policy file and its NumPy MLP (17 -> 64 -> 64 -> 5, tanh, linear output).

A policy file is one ``.npz`` (no pickles) holding the layer weights
``w0, b0, w1, b1, ..., wN, bN`` (``w_i`` shaped ``(out, in)`` as in torch /
SB3), optionally ``obs_mean`` and ``obs_var`` (SB3 VecNormalize), and a
``manifest`` entry: a JSON string with

- ``format`` = ``"swooper-policy"``, ``format_version`` (:data:`FORMAT_VERSION`),
- ``obs_layout`` / ``action_layout`` (must equal the runtime's contract),
- ``action_scaling`` (:class:`~swooper_rt.control.contract.ActionScaling`),
- ``control_rate_hz``, ``activation`` (``"tanh"``), ``hidden`` sizes,
- ``obs_normalization`` (``enabled``, ``clip``, ``epsilon``),
- ``obs_frame``: the heading ``p - p_d`` and ``v`` are turned to; must be
  :data:`~swooper_rt.control.contract.OBS_FRAME` (``"desired"``, the desired yaw),
- ``provenance`` (tool, commit, seed, steps, wall_time_s, created, ...),
- ``policy_sha256`` (:func:`policy_digest`): one digest over everything that shapes the
  policy's behaviour: the arrays (weights, normalisation) and the manifest's
  :data:`BEHAVIOUR_KEYS` (layouts, action scaling, control rate, activation, hidden sizes,
  normalisation settings, observation frame); provenance and self-test are outside it,
- ``self_test``: ``inputs`` (observations), ``outputs`` (raw network outputs
  before clipping) and ``atol``.

:func:`load_policy` refuses, with a :class:`PolicyError` naming the file and
the reason, any file with wrong shapes, non-finite weights, an unknown format
version, a layout other than the runtime's, a hash mismatch or a failing
self-test. A policy that does not load cannot arm.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tokenize
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt.control.contract import (
    ACT_DIM,
    ACTION_LAYOUT,
    OBS_DIM,
    OBS_FRAME,
    OBS_LAYOUT,
    ActionScaling,
)
from swooper_rt.files import FileRefused, load_npz

MAX_POLICY_BYTES = 16 * 1024 * 1024
"""Largest policy file, and largest inflated member (bytes); the paper's net is ~45 kB."""
FORMAT = "swooper-policy"
FORMAT_VERSION = 2
"""2: ``policy_sha256`` covers the manifest's behaviour too (1 had ``weights_sha256``, over
the arrays only: a manifest edited to 10x the rate scale still loaded). A version-1 file is
refused; ``python tools/redigest_policy.py FILE`` upgrades one whose weights digest and
self-test still verify."""
BEHAVIOUR_KEYS = (
    "format",
    "format_version",
    "obs_layout",
    "action_layout",
    "action_scaling",
    "control_rate_hz",
    "activation",
    "hidden",
    "obs_normalization",
    "obs_frame",
)
"""Manifest entries that shape the policy's behaviour: inside :func:`policy_digest`."""
BUNDLED_NAME = "swooper-v5.npz"


class PolicyError(ValueError):
    """A policy file that must not fly; the message names the file and why."""

    def __init__(self, path: str | Path, message: str) -> None:
        self.path = str(path)
        super().__init__(f"{Path(path).name}: {message}")


def weights_digest(arrays: Mapping[str, np.ndarray]) -> str:
    """sha256 over every numeric array of the file, in name order (name, dtype, shape, bytes)."""
    h = hashlib.sha256()
    _hash_arrays(h, arrays)
    return h.hexdigest()


def _hash_arrays(h: Any, arrays: Mapping[str, np.ndarray]) -> None:
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name], dtype="<f8")
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())


def policy_digest(arrays: Mapping[str, np.ndarray], manifest: Mapping[str, Any]) -> str:
    """sha256 over what shapes the policy's behaviour: every numeric array (as
    :func:`weights_digest`) and the manifest's :data:`BEHAVIOUR_KEYS` as canonical JSON
    (sorted keys; a missing key is hashed as null)."""
    h = hashlib.sha256(b"swooper-policy-behaviour\n")
    _hash_arrays(h, arrays)
    behaviour = {k: manifest.get(k) for k in BEHAVIOUR_KEYS}
    h.update(json.dumps(behaviour, sort_keys=True, separators=(",", ":")).encode())
    return h.hexdigest()


@dataclass
class MlpPolicy:
    """Deterministic MLP forward pass.

    ``weights[i]`` is ``(out, in)``; hidden layers use tanh, the output is
    linear. With ``obs_mean``/``obs_var`` the observation is normalised as SB3's
    VecNormalize does: ``clip((obs - mean) / sqrt(var + eps), -clip, clip)``.

    :meth:`forward` works in buffers made once: each layer's input ends in a constant 1 and
    its matrix holds the bias as a last row, so a layer is one product (and the tanh).
    """

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    obs_mean: np.ndarray | None = None
    obs_var: np.ndarray | None = None
    obs_clip: float = 10.0
    obs_epsilon: float = 1e-8
    _layers: list[np.ndarray] = field(init=False, repr=False)
    _inputs: list[np.ndarray] = field(init=False, repr=False)
    _values: list[np.ndarray] = field(init=False, repr=False)
    _inv_std: np.ndarray | None = field(init=False, repr=False)
    _bounds: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.biases = [np.asarray(b, dtype=np.float64) for b in self.biases]
        # (in + 1, out): the weights transposed over the bias
        self._layers = [
            np.ascontiguousarray(np.vstack([np.asarray(w, dtype=np.float64).T, b]))
            for w, b in zip(self.weights, self.biases, strict=True)
        ]
        # each layer's input, a trailing 1 for the bias; _values are views of all but it
        self._inputs = [np.ones(m.shape[0]) for m in self._layers]
        self._values = [x[:-1] for x in self._inputs]
        n = self._values[0].shape
        self._bounds = (np.full(n, -self.obs_clip), np.full(n, self.obs_clip))
        if self.obs_mean is not None and self.obs_var is not None:
            self._inv_std = 1.0 / np.sqrt(np.asarray(self.obs_var, dtype=float) + self.obs_epsilon)
        else:
            self._inv_std = None

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """Raw network output (before clipping) for one observation; a fresh array."""
        x = self._values[0]
        if self._inv_std is not None:
            np.subtract(obs, self.obs_mean, out=x)
            np.multiply(x, self._inv_std, out=x)
            lo, hi = self._bounds  # np.clip costs as much as the rest of the normalisation
            np.minimum(np.maximum(x, lo, out=x), hi, out=x)
        else:
            np.copyto(x, obs)
        inputs, values, layers = self._inputs, self._values, self._layers
        for i in range(len(layers) - 1):
            h = values[i + 1]
            np.dot(inputs[i], layers[i], out=h)
            np.tanh(h, out=h)
        return np.dot(inputs[-1], layers[-1])

    def forward_batch(self, obs: np.ndarray) -> np.ndarray:
        """Raw outputs for a batch ``(n, obs_dim)`` (training, evaluation, self-test)."""
        x = np.asarray(obs, dtype=np.float64)
        if self._inv_std is not None:
            x = np.clip((x - self.obs_mean) * self._inv_std, -self.obs_clip, self.obs_clip)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = x @ np.asarray(w, dtype=np.float64).T + b
            if i < last:
                x = np.tanh(x)
        return x


@dataclass
class Policy:
    """A loaded, verified policy: the network, its action scaling and manifest."""

    mlp: MlpPolicy
    scaling: ActionScaling
    manifest: dict[str, Any]
    path: str
    sha256: str

    @property
    def control_rate_hz(self) -> float:
        return float(self.manifest["control_rate_hz"])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.mlp.forward(obs)


def bundled_policy_path() -> Path:
    return Path(str(resources.files("swooper_rt") / "policies" / BUNDLED_NAME))


def _require(cond: bool, path: str | Path, message: str) -> None:
    if not cond:
        raise PolicyError(path, message)


def load_policy(path: str | Path) -> Policy:
    """Load a policy file and verify it completely (see module docstring)."""
    path = Path(path)
    try:
        arrays = load_npz(
            path, MAX_POLICY_BYTES, MAX_POLICY_BYTES, 4 * MAX_POLICY_BYTES, 64, "policy"
        )
    except FileRefused as exc:
        raise PolicyError(path, str(exc).split(": ", 1)[-1]) from None
    except (
        OSError, ValueError, TypeError, zipfile.BadZipFile, EOFError, SyntaxError,
        tokenize.TokenError,
    ) as exc:  # fmt: skip
        raise PolicyError(path, f"not a readable .npz policy file ({exc})") from None
    try:
        return _verify(path, arrays)
    except PolicyError:
        raise
    except (TypeError, ValueError, AttributeError, KeyError, OverflowError) as exc:
        why = f"{type(exc).__name__}: {exc}"
        raise PolicyError(path, f"malformed manifest or arrays ({why})") from None


def _verify(path: Path, arrays: dict[str, np.ndarray]) -> Policy:
    for name, a in arrays.items():
        if name != "manifest" and a.dtype.kind != "f":
            raise PolicyError(path, f"array {name!r} has dtype {a.dtype}, expected floats")
    _require("manifest" in arrays, path, "no manifest in the file")
    try:
        manifest = json.loads(str(arrays.pop("manifest")))
    except (json.JSONDecodeError, TypeError) as exc:
        raise PolicyError(path, f"manifest is not valid JSON ({exc})") from None
    _require(isinstance(manifest, dict), path, "manifest must be a JSON object")
    _require(manifest.get("format") == FORMAT, path, f"format must be {FORMAT!r}")
    _require(
        manifest.get("format_version") != 1,
        path,
        "format_version 1: its digest covers the weights only, not the manifest; "
        "re-digest it with tools/redigest_policy.py",
    )
    _require(
        manifest.get("format_version") == FORMAT_VERSION,
        path,
        f"unknown format_version {manifest.get('format_version')!r}"
        f" (runtime reads {FORMAT_VERSION})",
    )
    for key in ("obs_layout", "action_layout"):
        _require(isinstance(manifest.get(key), list), path, f"{key} must be a list of names")
    _require(
        tuple(manifest.get("obs_layout", ())) == OBS_LAYOUT,
        path,
        "obs_layout differs from the runtime's observation contract",
    )
    _require(
        tuple(manifest.get("action_layout", ())) == ACTION_LAYOUT,
        path,
        "action_layout differs from the runtime's action contract",
    )
    _require(manifest.get("activation") == "tanh", path, "activation must be 'tanh'")
    for key in ("control_rate_hz", "provenance", "policy_sha256", "self_test", "action_scaling"):
        _require(key in manifest, path, f"manifest lacks {key!r}")
    frame = manifest.get("obs_frame")
    _require(
        frame == OBS_FRAME,
        path,
        f"obs_frame {frame!r}: the runtime builds the observation in the {OBS_FRAME!r} "
        "(desired-yaw) frame only"
        + ("" if frame is not None else " (a file without the key is a hand-over frame policy)"),
    )
    rate = manifest["control_rate_hz"]
    _require(
        isinstance(rate, int | float) and math.isfinite(rate) and rate > 0,
        path,
        "control_rate_hz must be a positive number",
    )
    try:
        scaling = ActionScaling.from_dict(manifest["action_scaling"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(path, f"action_scaling invalid ({exc})") from None

    n_layers = sum(1 for k in arrays if k.startswith("w"))
    _require(n_layers >= 1, path, "no weight arrays w0..wN")
    weights, biases = [], []
    fan_in = OBS_DIM
    for i in range(n_layers):
        w, b = arrays.get(f"w{i}"), arrays.get(f"b{i}")
        _require(w is not None and b is not None, path, f"missing w{i} or b{i}")
        assert w is not None and b is not None
        _require(w.ndim == 2 and w.shape[1] == fan_in, path, f"w{i} has shape {w.shape}")
        _require(
            b.shape == (w.shape[0],), path, f"b{i} has shape {b.shape}, expected ({w.shape[0]},)"
        )
        _require(
            bool(np.all(np.isfinite(w)) and np.all(np.isfinite(b))), path, f"w{i}/b{i} non-finite"
        )
        weights.append(w.astype(np.float64))
        biases.append(b.astype(np.float64))
        fan_in = w.shape[0]
    _require(fan_in == ACT_DIM, path, f"output size {fan_in}, expected {ACT_DIM}")
    hidden = manifest.get("hidden")
    _require(
        hidden == [w.shape[0] for w in weights[:-1]],
        path,
        f"manifest hidden {hidden} does not match the weights",
    )

    norm = manifest.get("obs_normalization") or {"enabled": False}
    _require(isinstance(norm, dict), path, "obs_normalization must be an object")
    mean = var = None
    if norm.get("enabled"):
        mean, var = arrays.get("obs_mean"), arrays.get("obs_var")
        _require(mean is not None and var is not None, path, "normalisation enabled but no arrays")
        assert mean is not None and var is not None
        _require(mean.shape == (OBS_DIM,) and var.shape == (OBS_DIM,), path, "obs_mean/var shape")
        _require(bool(np.all(np.isfinite(mean)) and np.all(var >= 0)), path, "obs_mean/var invalid")

    digest = policy_digest(arrays, manifest)
    _require(
        manifest["policy_sha256"] == digest,
        path,
        "policy_sha256 mismatch: weights or behaviour settings altered, or the file corrupt",
    )
    mlp = MlpPolicy(
        weights,
        biases,
        mean,
        var,
        float(norm.get("clip", 10.0)),
        float(norm.get("epsilon", 1e-8)),
    )
    _self_test(mlp, manifest["self_test"], path)
    return Policy(mlp, scaling, manifest, str(path), digest)


def _self_test(mlp: MlpPolicy, st: Any, path: str | Path) -> None:
    try:
        inputs = np.asarray(st["inputs"], dtype=float)
        outputs = np.asarray(st["outputs"], dtype=float)
        atol = float(st.get("atol", 1e-6))
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(path, f"self_test malformed ({exc})") from None
    _require(
        inputs.ndim == 2 and inputs.shape[1] == OBS_DIM and len(inputs) >= 1,
        path,
        "self_test inputs must be a non-empty list of 17-value observations",
    )
    _require(outputs.shape == (len(inputs), ACT_DIM), path, "self_test outputs shape")
    for obs, expected in zip(inputs, outputs, strict=True):
        got = mlp.forward(obs)
        _require(
            bool(np.all(np.abs(got - expected) <= atol)),
            path,
            f"self-test failed: max error {float(np.max(np.abs(got - expected))):.3g} > {atol}",
        )


def self_test_inputs(n: int = 8, seed: int = 0) -> np.ndarray:
    """Deterministic self-test observations spanning the contract's typical ranges."""
    rng = np.random.default_rng(seed)
    scale = np.array([1, 1, 0.5, 0.5, 0.5, 1.5, 2, 2, 1, 3, 3, 2, 1, 1, 1, 1, 1], dtype=float)
    obs = rng.standard_normal((n, OBS_DIM)) * scale
    obs[0] = 0.0
    return obs


def save_policy(
    path: str | Path,
    weights: Sequence[np.ndarray],
    biases: Sequence[np.ndarray],
    scaling: ActionScaling,
    provenance: Mapping[str, Any],
    control_rate_hz: float = 30.0,
    obs_mean: np.ndarray | None = None,
    obs_var: np.ndarray | None = None,
    obs_clip: float = 10.0,
    obs_epsilon: float = 1e-8,
    n_self_test: int = 8,
) -> Path:
    """Write a policy file with manifest, digest and self-test vectors; returns the path."""
    arrays: dict[str, np.ndarray] = {}
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        arrays[f"w{i}"] = np.asarray(w, dtype=np.float64)
        arrays[f"b{i}"] = np.asarray(b, dtype=np.float64)
    normalised = obs_mean is not None and obs_var is not None
    if normalised:
        arrays["obs_mean"] = np.asarray(obs_mean, dtype=np.float64)
        arrays["obs_var"] = np.asarray(obs_var, dtype=np.float64)
    mlp = MlpPolicy(
        [arrays[f"w{i}"] for i in range(len(weights))],
        [arrays[f"b{i}"] for i in range(len(biases))],
        arrays.get("obs_mean"),
        arrays.get("obs_var"),
        obs_clip,
        obs_epsilon,
    )
    inputs = self_test_inputs(n_self_test)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "obs_layout": list(OBS_LAYOUT),
        "action_layout": list(ACTION_LAYOUT),
        "action_scaling": scaling.to_dict(),
        "control_rate_hz": float(control_rate_hz),
        "activation": "tanh",
        "hidden": [int(np.shape(w)[0]) for w in weights[:-1]],
        "obs_normalization": {"enabled": normalised, "clip": obs_clip, "epsilon": obs_epsilon},
        "obs_frame": OBS_FRAME,
        "provenance": dict(provenance),
        "self_test": {
            "inputs": inputs.tolist(),
            "outputs": mlp.forward_batch(inputs).tolist(),
            "atol": 1e-9,
        },
    }
    manifest["policy_sha256"] = policy_digest(arrays, manifest)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as fh:
        np.savez(fh, manifest=np.array(json.dumps(manifest)), **arrays)
    return path


def redigest_policy(path: str | Path) -> Policy:
    """Upgrade a version-1 policy file in place to :data:`FORMAT_VERSION` (``policy_sha256``
    over the arrays and the behaviour keys) and return it loaded. Refused unless its
    version-1 ``weights_sha256`` still matches its arrays; the upgraded file must then pass
    :func:`load_policy` (self-test included). A current file is only verified."""
    path = Path(path)
    try:
        arrays = load_npz(path, MAX_POLICY_BYTES, MAX_POLICY_BYTES, 4 * MAX_POLICY_BYTES, 64)
        manifest = json.loads(str(arrays.pop("manifest")))
    except (FileRefused, KeyError, ValueError) as exc:
        raise PolicyError(path, f"cannot be read for re-digesting ({exc})") from None
    if manifest.get("format_version") == FORMAT_VERSION:
        return load_policy(path)
    _require(manifest.get("format_version") == 1, path, "not a version-1 policy file")
    _require(
        manifest.get("weights_sha256") == weights_digest(arrays),
        path,
        "weights_sha256 does not match the weights: not re-digesting an altered file",
    )
    manifest.pop("weights_sha256")
    manifest["format_version"] = FORMAT_VERSION
    manifest["policy_sha256"] = policy_digest(arrays, manifest)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        np.savez(fh, manifest=np.array(json.dumps(manifest)), **arrays)
    try:
        policy = load_policy(tmp)
    except PolicyError:
        tmp.unlink()
        raise
    tmp.replace(path)
    return dataclasses.replace(policy, path=str(path))
