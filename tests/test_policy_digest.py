"""One digest over everything that shapes a policy's behaviour, shown by ``check``.

A digest of the weights alone would let ten times the rate scale in the manifest load
("policy ok", same hash) and tilt the drone to 75 deg. Every behaviour key of the manifest
is inside it; a rate other than the config's is refused; the shipped files carry the
digest, written by tools/redigest_policy.py (never by hand).
"""

from __future__ import annotations

import copy
import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swooper_rt.app import choose_pilot
from swooper_rt.config import load_config
from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import (
    BEHAVIOUR_KEYS,
    FORMAT_VERSION,
    PolicyError,
    bundled_policy_path,
    load_policy,
    policy_digest,
    redigest_policy,
    save_policy,
    weights_digest,
)

ROOT = Path(__file__).resolve().parent.parent


def parts(path: Path) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    return arrays, json.loads(str(arrays.pop("manifest")))


def write(path: Path, arrays: dict, manifest: dict) -> Path:
    with path.open("wb") as fh:
        np.savez(fh, manifest=np.array(json.dumps(manifest)), **arrays)
    return path


@pytest.fixture
def policy_file(tmp_path: Path) -> Path:
    rnd = np.random.default_rng(1)
    sizes = [17, 8, 5]
    ws = [rnd.normal(0, 0.3, (o, i)) for i, o in itertools.pairwise(sizes)]
    bs = [rnd.normal(0, 0.1, o) for o in sizes[1:]]
    return save_policy(tmp_path / "p.npz", ws, bs, ActionScaling(), {"tool": "test"})


EDITS = {
    "rate scale x10": lambda m: m["action_scaling"].update(
        rate_scale=[10 * v for v in m["action_scaling"]["rate_scale"]]
        if isinstance(m["action_scaling"]["rate_scale"], list)
        else 10 * m["action_scaling"]["rate_scale"]
    ),
    "control rate": lambda m: m.update(control_rate_hz=60.0),
    "frame": lambda m: m.update(obs_frame="handover" if m["obs_frame"] == "desired" else "desired"),
    "normalisation clip": lambda m: m["obs_normalization"].update(clip=1.0),
}


@pytest.mark.parametrize("edit", EDITS.values(), ids=EDITS.keys())
def test_an_edited_behaviour_setting_is_refused(policy_file: Path, tmp_path: Path, edit) -> None:
    arrays, manifest = parts(policy_file)
    m = copy.deepcopy(manifest)
    edit(m)
    assert m != manifest
    # (the one frame the runtime builds is checked before the digest)
    with pytest.raises(PolicyError, match=r"policy_sha256 mismatch|obs_frame 'handover'"):
        load_policy(write(tmp_path / "edited.npz", arrays, m))


def test_provenance_is_outside_the_digest(policy_file: Path, tmp_path: Path) -> None:
    arrays, manifest = parts(policy_file)
    manifest["provenance"]["note"] = "moved to another disk"
    assert (
        load_policy(write(tmp_path / "n.npz", arrays, manifest)).sha256
        == load_policy(policy_file).sha256
    )


def test_every_behaviour_key_changes_the_digest(policy_file: Path) -> None:
    arrays, manifest = parts(policy_file)
    base = policy_digest(arrays, manifest)
    for key in BEHAVIOUR_KEYS:
        m = copy.deepcopy(manifest)
        m[key] = "changed"
        assert policy_digest(arrays, m) != base, key


def test_a_rate_other_than_the_configs_refuses_to_arm(tmp_path: Path) -> None:
    rnd = np.random.default_rng(2)
    ws = [rnd.normal(0, 0.3, (5, 17))]
    bs = [rnd.normal(0, 0.1, 5)]
    p = save_policy(tmp_path / "60hz.npz", ws, bs, ActionScaling(), {}, control_rate_hz=60.0)
    cfg = load_config(ROOT / "config" / "hil.yaml")
    choice = choose_pilot(cfg, "policy", str(p))
    assert not choice.policy_ok and "60 Hz" in choice.error and "control.rate_hz" in choice.error


def test_the_shipped_policies_carry_the_behaviour_digest() -> None:
    for path in sorted(bundled_policy_path().parent.glob("*.npz")):
        arrays, manifest = parts(path)
        assert manifest["format_version"] == FORMAT_VERSION, path.name
        assert manifest["policy_sha256"] == policy_digest(arrays, manifest), path.name
        assert load_policy(path).sha256 == manifest["policy_sha256"]


def _as_version_1(src: Path, dst: Path) -> Path:
    arrays, manifest = parts(src)
    manifest.pop("policy_sha256")
    manifest["format_version"] = 1
    manifest["weights_sha256"] = weights_digest(arrays)
    return write(dst, arrays, manifest)


def test_the_tool_redigests_a_version_1_file_and_refuses_an_altered_one(
    policy_file: Path, tmp_path: Path
) -> None:
    old = _as_version_1(policy_file, tmp_path / "v1.npz")
    with pytest.raises(PolicyError, match="redigest_policy"):
        load_policy(old)
    p = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "redigest_policy.py"), str(old)],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert load_policy(old).sha256 == load_policy(policy_file).sha256
    tampered = _as_version_1(policy_file, tmp_path / "t.npz")
    arrays, manifest = parts(tampered)
    manifest["action_scaling"]["thrust_scale"] = 2 * manifest["action_scaling"]["thrust_scale"]
    arrays["b0"] = arrays["b0"] + 1.0  # and the weights, so the v1 digest no longer matches
    write(tampered, arrays, manifest)
    with pytest.raises(PolicyError, match="not re-digesting an altered file"):
        redigest_policy(tampered)


def test_check_shows_the_digest() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "swooper_rt.cli", "check", "--config", "config/hil.yaml"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    digest = load_policy(bundled_policy_path()).sha256
    assert p.returncode == 0 and f"policy_sha256 {digest}" in p.stdout, p.stdout + p.stderr
