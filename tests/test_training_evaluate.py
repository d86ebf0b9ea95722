"""``training.evaluate``: a policy file flown in the training environment, first episodes."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import load_policy, save_policy
from swooper_rt.training.config import load_training_config
from swooper_rt.training.evaluate import evaluate_in_env, main


def constant_policy(path: Path, action: list[float], scaling: ActionScaling) -> Path:
    sizes = [17, 8, 8, 5]
    ws = [np.zeros((o, i)) for i, o in itertools.pairwise(sizes)]
    bs = [np.zeros(8), np.zeros(8), np.array(action, float)]
    return save_policy(path, ws, bs, scaling, {"tool": "test"})


@pytest.fixture()
def cfg():
    c = load_training_config()
    return dataclasses.replace(c, fly=dataclasses.replace(c.fly, episode_s=1.0))


def test_no_thrust_crashes_every_episode(cfg, tmp_path: Path) -> None:
    from swooper_rt.training.config import action_scaling

    p = load_policy(constant_policy(tmp_path / "p.npz", [-1, 0, 0, 0, 1], action_scaling(cfg)))
    r = evaluate_in_env(p, cfg, "fly", episodes=16, seed=0, yaw_range_deg=30)
    assert r["episodes"] == 16 and r["crash_rate"] == 1.0 and r["success_rate"] == 0.0
    assert r["yaw_range_deg"] == 30.0


def test_hover_thrust_survives_and_reports_the_distance(cfg, tmp_path: Path, capsys) -> None:
    from swooper_rt.training.config import action_scaling

    path = constant_policy(tmp_path / "p.npz", [0, 0, 0, 0, 1], action_scaling(cfg))
    r = evaluate_in_env(load_policy(path), cfg, "fly", episodes=16, seed=0)
    assert r["crash_rate"] < 1.0
    # targets are drawn in a 2.2 x 2 x 1.1 m box around the hover point: holding still
    # leaves most episodes far from theirs
    assert r["final_distance_m_median"] > 0.3
    assert main([str(path), "--task", "grasp", "--episodes", "4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == "grasp" and out["episodes"] == 4 and out["grasp_rate"] == 0.0


def test_bad_policy_or_config_file_exits_2_naming_it(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a policy")
    assert main([str(bad)]) == 2
    assert "bad.npz" in capsys.readouterr().err
    cfg = tmp_path / "t.yaml"
    cfg.write_text("seed: high\n")
    good = constant_policy(tmp_path / "p.npz", [0, 0, 0, 0, 1], ActionScaling())
    assert main([str(good), "--config", str(cfg)]) == 2
    assert "seed" in capsys.readouterr().err
