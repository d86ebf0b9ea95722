"""Whole lockstep HIL missions through `swooper-rt --hil`: Table I, determinism, CLI contract."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

from swooper_rt.config import load_config
from swooper_rt.hil.runner import run_mission
from swooper_rt.hil.scenario import find_scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.hil


@pytest.mark.parametrize("case", ["table1_a", "table1_b", "table1_c", "table1_d", "table1_e"])
def test_classical_controller_flies_each_table1_case(config_dir: Path, case: str) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    r = run_mission(cfg, load_scenario(find_scenario(case)), seed=0, controller="classical")
    assert r.success, (r.reason, r.events[-12:])
    assert r.grasped and r.carried_to_terminal and r.landed and not r.crashed
    assert r.final_phase == "DISARMED"
    assert r.max_safety_level == "NOMINAL"
    assert r.grasp_speed_mps is not None and r.grasp_speed_mps > 1.0
    assert r.grasp_position_error_m is not None and r.grasp_position_error_m < 0.06


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "swooper_rt.cli", "--hil", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def test_same_seed_same_json_and_exit_codes() -> None:
    a = run_cli("--scenario", "table1_b", "--seed", "7", "--json")
    b = run_cli("--scenario", "table1_b", "--seed", "7", "--json")
    assert a.returncode == b.returncode and a.returncode in (0, 1), a.stderr[-2000:]
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    for key in (
        "success", "grasped", "crashed", "final_phase", "grasp_speed_mps",
        "grasp_position_error_m", "mission_time_s", "wall_time_s", "seed", "controller",
        "scenario",
    ):  # fmt: skip
        assert key in ja
    ja.pop("wall_time_s"), jb.pop("wall_time_s")
    ja.pop("timing"), jb.pop("timing")  # compute-time statistics are wall-clock measurements
    assert ja == jb
    c = run_cli("--scenario", "table1_b", "--seed", "8", "--json")
    assert json.loads(c.stdout)["grasp_speed_mps"] != ja["grasp_speed_mps"]


def test_human_summary_and_bad_scenario() -> None:
    r = run_cli("--scenario", "default")
    assert r.returncode == 0
    assert r.stdout.startswith("swooper-rt HIL mission: SUCCESS")
    bad = run_cli("--scenario", "no_such_scenario")
    assert bad.returncode == 2
    assert "no_such_scenario" in bad.stderr and "Traceback" not in bad.stderr


def test_failed_mission_exits_1(tmp_path: Path) -> None:
    """A policy that outputs garbage-but-finite actions cannot grasp: exit code 1."""
    import numpy as np

    from swooper_rt.control.contract import ActionScaling
    from swooper_rt.control.policy import save_policy

    ws = [np.zeros((64, 17)), np.zeros((64, 64)), np.zeros((5, 64))]
    bs = [np.zeros(64), np.zeros(64), np.array([-1.0, 0.0, 0.0, 0.0, 1.0])]  # no thrust
    p = save_policy(tmp_path / "drop.npz", ws, bs, ActionScaling(), {"tool": "test"})
    r = run_cli("--controller", "policy", "--policy", str(p), "--json")
    assert r.returncode == 1, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert not out["success"] and not out["grasped"]
