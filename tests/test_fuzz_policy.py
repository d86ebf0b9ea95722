"""Fuzzing of the policy file (.npz arrays + JSON manifest).

Seeded random mutations of a file written by :func:`save_policy`: bytes of the
.npz flipped or truncated; manifest keys deleted, renamed, retyped or set to
NaN/huge/negative values; arrays reshaped, retyped, made non-finite, dropped or
added, with and without a recomputed digest (so the checks behind the digest are
reached too). Property: a clean load, or :class:`PolicyError` naming the file and,
for a manifest mutation, the key (or the self-test / digest that caught it).
``SWOOPER_FUZZ_EXAMPLES`` sets the number of mutations per kind (default 25).
"""

from __future__ import annotations

import copy
import io
import itertools
import json
import math
import os
import random
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import Policy, PolicyError, load_policy, policy_digest, save_policy

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = int(os.environ.get("SWOOPER_FUZZ_EXAMPLES", "25"))

WRONG_VALUES: list[Any] = [
    "text",
    "",
    [1, 2],
    [],
    {"a": 1},
    {},
    True,
    None,
    0,
    -1,
    math.nan,
    math.inf,
    -math.inf,
    1e300,
    -1e300,
    10**30,
]


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rnd = np.random.default_rng(7)
    sizes = (17, 32, 32, 5)
    ws = [rnd.standard_normal((o, i)) * 0.3 for i, o in itertools.pairwise(sizes)]
    bs = [rnd.standard_normal(o) * 0.1 for o in sizes[1:]]
    mean, var = rnd.standard_normal(17) * 0.1, rnd.uniform(0.5, 2.0, 17)
    path = tmp_path_factory.mktemp("fuzzpol") / "policy.npz"
    return save_policy(path, ws, bs, ActionScaling(), {"tool": "fuzz"}, obs_mean=mean, obs_var=var)


def read_parts(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: np.array(npz[k]) for k in npz.files}
    return arrays, json.loads(str(arrays.pop("manifest")))


def write_parts(path: Path, arrays: dict[str, np.ndarray], manifest: Any) -> Path:
    buf = io.BytesIO()
    np.savez(buf, manifest=np.array(json.dumps(manifest)), **arrays)
    path.write_bytes(buf.getvalue())
    return path


def outcome(path: Path) -> Policy | PolicyError:
    """The loaded policy or its PolicyError; anything else propagates."""
    try:
        return load_policy(path)
    except PolicyError as exc:
        return exc


def json_paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out: list[tuple] = []
    items = (
        node.items()
        if isinstance(node, dict)
        else enumerate(node)
        if isinstance(node, list)
        else ()
    )
    for k, v in items:
        out.append((*prefix, k))
        if len(out) < 400:
            out += json_paths(v, (*prefix, k))
    return out


def mutate_manifest(manifest: dict, rnd: random.Random) -> tuple[str, dict, tuple]:
    m = copy.deepcopy(manifest)
    paths = json_paths(m)
    top_level = [p for p in paths if len(p) == 1]
    path = rnd.choice(top_level if rnd.random() < 0.5 else paths)
    parent: Any = m
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    kind = rnd.choice(["delete", "rename", "retype", "negate"])
    if kind == "delete":
        del parent[key]
    elif kind == "rename" and isinstance(parent, dict):
        parent[f"{key}_x"] = parent.pop(key)
    elif kind == "negate" and type(parent[key]) in (int, float):
        parent[key] = -parent[key] if parent[key] else -1.0
    else:
        kind = "retype"
        parent[key] = copy.deepcopy(rnd.choice(WRONG_VALUES))
    return kind, m, path


def mutate_arrays(arrays: dict[str, np.ndarray], rnd: random.Random) -> tuple[str, dict, str]:
    a = {k: v.copy() for k, v in arrays.items()}
    name = rnd.choice(sorted(a))
    kind = rnd.choice(["reshape", "dtype", "nan", "drop", "extra", "scalar", "transpose"])
    v = a[name]
    if kind == "reshape":
        a[name] = v.reshape(-1)[: max(1, v.size - rnd.randint(1, 5))]
    elif kind == "dtype":
        a[name] = v.astype(rnd.choice([np.int8, np.bool_, np.complex128, np.float16, "U4"]))
    elif kind == "nan":
        flat = a[name].reshape(-1)
        flat[rnd.randrange(flat.size)] = rnd.choice([np.nan, np.inf, -np.inf])
    elif kind == "drop":
        del a[name]
    elif kind == "extra":
        a[rnd.choice(["w9", "b9", "w3", "obs_mean2"])] = np.zeros((5, 5))
    elif kind == "scalar":
        a[name] = np.array(1.0)
    else:
        a[name] = v.T.copy()
    return kind, a, name


def named_in(exc: PolicyError, *words: str) -> bool:
    text = str(exc).replace("-", "_")
    return any(str(w).replace("-", "_") in text for w in words)


def test_flipped_or_truncated_npz_bytes_load_or_are_refused(
    policy_file: Path, tmp_path: Path
) -> None:
    data = policy_file.read_bytes()
    rnd = random.Random(11)
    refused = 0
    for k in range(2 * EXAMPLES):
        b = bytearray(data)
        if k % 3 == 0:
            b = b[: rnd.randrange(len(b))]
        else:
            for _ in range(rnd.randint(1, 4)):
                b[rnd.randrange(len(b))] = rnd.randrange(256)
        bad = tmp_path / f"flip{k}.npz"
        bad.write_bytes(bytes(b))
        try:
            r = outcome(bad)
        except Exception as exc:
            pytest.fail(f"byte mutation {k}: {type(exc).__name__}: {exc}")
        if isinstance(r, PolicyError):
            refused += 1
            assert bad.name in str(r)
        else:
            np.testing.assert_array_equal(
                r.mlp.forward(np.zeros(17)), load_policy(policy_file).mlp.forward(np.zeros(17))
            )
    assert refused >= EXAMPLES


def test_manifest_mutations_load_or_are_refused_naming_the_key(
    policy_file: Path, tmp_path: Path
) -> None:
    arrays, manifest = read_parts(policy_file)
    rnd = random.Random(12)
    refused = 0
    for k in range(2 * EXAMPLES):
        kind, m, path = mutate_manifest(manifest, rnd)
        bad = write_parts(tmp_path / f"man{k}.npz", arrays, m)
        try:
            r = outcome(bad)
        except Exception as exc:
            pytest.fail(f"manifest {kind} at {path}: {type(exc).__name__}: {exc}")
        if isinstance(r, PolicyError):
            refused += 1
            assert bad.name in str(r)
            assert named_in(r, path[0], "self_test", "sha256", "hidden", "manifest"), (
                f"{kind} at {path}: {r}"
            )
    assert refused > 0


@pytest.mark.parametrize("recompute_digest", [False, True])
def test_array_mutations_are_refused(
    policy_file: Path, tmp_path: Path, recompute_digest: bool
) -> None:
    arrays, manifest = read_parts(policy_file)
    rnd = random.Random(13 + recompute_digest)
    for k in range(EXAMPLES):
        kind, a, name = mutate_arrays(arrays, rnd)
        m = copy.deepcopy(manifest)
        if recompute_digest:
            m["policy_sha256"] = policy_digest(a, m)
        bad = write_parts(tmp_path / f"arr{k}.npz", a, m)
        try:
            r = outcome(bad)
        except Exception as exc:
            pytest.fail(
                f"array {kind} of {name} (digest {recompute_digest}): {type(exc).__name__}: {exc}"
            )
        if isinstance(r, Policy):
            harmless = kind in ("extra", "dtype") or (kind == "transpose" and a[name].ndim < 2)
            assert harmless, f"{kind} of {name} loaded"
        else:
            assert bad.name in str(r), f"{kind} of {name}: {r}"


BAD_MANIFEST_ENTRIES: list[tuple[str, Any]] = [
    ("obs_normalization", "yes"),
    ("obs_normalization", [1, 2]),
    ("obs_normalization", {"enabled": True, "clip": "ten"}),
    ("obs_normalization", {"enabled": True, "clip": None}),
    ("obs_layout", 5),
    ("action_layout", 5),
]


@pytest.mark.parametrize(("key", "value"), BAD_MANIFEST_ENTRIES)
def test_ill_typed_manifest_entry_is_a_policy_error(
    policy_file: Path, tmp_path: Path, key: str, value: Any
) -> None:
    arrays, manifest = read_parts(policy_file)
    manifest[key] = value
    bad = write_parts(tmp_path / "typed.npz", arrays, manifest)
    with pytest.raises(PolicyError, match=r"typed\.npz"):
        load_policy(bad)


def test_string_weights_with_matching_digest_are_a_policy_error(
    policy_file: Path, tmp_path: Path
) -> None:
    arrays, manifest = read_parts(policy_file)
    arrays["w0"] = arrays["w0"].astype("U4")
    manifest["policy_sha256"] = policy_digest(arrays, manifest)
    bad = write_parts(tmp_path / "strw.npz", arrays, manifest)
    with pytest.raises(PolicyError, match=r"strw\.npz"):
        load_policy(bad)


def test_corrupt_npy_header_is_a_policy_error(policy_file: Path, tmp_path: Path) -> None:
    data = policy_file.read_bytes()
    bad = tmp_path / "header.npz"
    bad.write_bytes(data.replace(b"'fortran_order': False", b"'fortran_order': Fa(se", 1))
    with pytest.raises(PolicyError, match=r"header\.npz"):
        load_policy(bad)


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "swooper_rt.cli", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=180,
    )  # fmt: skip


def test_cli_check_refuses_a_flipped_policy_with_exit_2(policy_file: Path, tmp_path: Path) -> None:
    b = bytearray(policy_file.read_bytes())
    b[len(b) // 2] ^= 0xFF
    (tmp_path / "flipped.npz").write_bytes(bytes(b))
    cfg = tmp_path / "pol.yaml"
    cfg.write_text(
        f"base: {ROOT / 'config' / 'hil.yaml'}\n"
        "control:\n  controller: policy\n  policy_file: flipped.npz\n"
    )
    r = run_cli("check", "--config", str(cfg), cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    assert "flipped.npz" in r.stderr


def test_cli_hil_refuses_a_corrupt_policy_with_exit_2(policy_file: Path, tmp_path: Path) -> None:
    bad = tmp_path / "trunc.npz"
    bad.write_bytes(policy_file.read_bytes()[:300])
    r = run_cli("--hil", "--controller", "policy", "--policy", str(bad), "--json", cwd=tmp_path)
    assert "Traceback" not in r.stderr
    assert r.returncode == 2, r.stdout[:300]
