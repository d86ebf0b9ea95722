"""Composition root: pilot choice and the daemon's telemetry sinks."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from swooper_rt.app import build_runtime, choose_pilot, daemon_sinks, policy_path
from swooper_rt.config import load_config
from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import bundled_policy_path, save_policy
from swooper_rt.drivers.base import DriverError


def test_bad_policy_refuses_to_arm(tmp_path: Path, config_dir: Path) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a policy")
    choice = choose_pilot(cfg, "policy", str(bad))
    assert choice.pilot is None and not choice.policy_ok
    assert "bad.npz" in choice.error


def test_good_policy_and_classical(tmp_path: Path, config_dir: Path) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    rng = np.random.default_rng(0)
    ws = [rng.standard_normal(s) for s in ((64, 17), (64, 64), (5, 64))]
    bs = [np.zeros(64), np.zeros(64), np.zeros(5)]
    p = save_policy(tmp_path / "p.npz", ws, bs, ActionScaling(thrust_scale=5.0), {"tool": "t"})
    choice = choose_pilot(cfg, "policy", str(p))
    assert choice.policy_ok and choice.pilot is not None and choice.pilot.name == "policy"
    assert choice.scaling.thrust_scale == 5.0
    classical = choose_pilot(cfg, "classical")
    assert classical.pilot is not None and classical.pilot.name == "classical"


def test_policy_path_command_line_is_cwd_relative_config_is_file_relative(
    tmp_path: Path, config_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    (tmp_path / "runs").mkdir()
    mine = tmp_path / "runs" / "mine.npz"
    mine.write_bytes(b"x")
    monkeypatch.chdir(tmp_path)
    assert policy_path(cfg, "runs/mine.npz") == str(mine)  # --policy: where the user stands
    assert policy_path(cfg, "bundled") == str(bundled_policy_path())
    assert policy_path(cfg) == str(bundled_policy_path())  # the config's `bundled`
    # a bare name not in the working directory: a policy shipped in the package
    shipped = policy_path(cfg, "swooper-v5-fast.npz")
    assert Path(shipped).parent == bundled_policy_path().parent and Path(shipped).is_file()
    # a missing path stays the user's (the loader then names it), not the package's
    assert policy_path(cfg, "runs/none.npz") == str(tmp_path / "runs" / "none.npz")
    relative = dataclasses.replace(
        cfg, control=dataclasses.replace(cfg.control, policy_file="p.npz")
    )
    assert policy_path(relative) == str(cfg.resolve("p.npz"))  # config values: next to the file


def test_plant_kinds_without_a_plant_are_refused_naming_the_key(config_dir: Path) -> None:
    """The daemon (no simulated world) on the HIL config: an error before anything starts."""
    from swooper_rt.clock import WallClock

    with pytest.raises(DriverError, match=r"drivers.mocap.kind: 'plant' .* --hil"):
        build_runtime(load_config(config_dir / "hil.yaml"), WallClock())


def test_daemon_sinks_from_config(tmp_path: Path, config_dir: Path) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    assert daemon_sinks(cfg, None) == []
    cfg = dataclasses.replace(
        cfg, telemetry=dataclasses.replace(cfg.telemetry, log_dir=str(tmp_path / "logs"))
    )
    sinks = daemon_sinks(cfg, None)
    try:
        assert len(sinks) == 1
        runs = list((tmp_path / "logs").iterdir())
        assert len(runs) == 1 and (runs[0] / "meta.json").exists()
    finally:
        for s in sinks:
            s.close()
