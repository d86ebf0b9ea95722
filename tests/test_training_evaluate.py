"""``training.evaluate``: a policy file flown in the training environment, first episodes."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from swooper_rt.config import ConfigError
from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import load_policy, save_policy
from swooper_rt.evaluation.sets import load_scenario_set
from swooper_rt.training.config import load_training_config
from swooper_rt.training.evaluate import evaluate_in_env, main, scenario_config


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


def test_a_scenario_lays_out_its_object_pose_and_the_missions_time_budget() -> None:
    from swooper_rt.control.contract import wrap_angle_batch
    from swooper_rt.training.env import SwoopVecEnv

    cfg = load_training_config()
    d = load_scenario_set("table1_d")[0]  # foam block at (1.2, -0.5, -0.3) m, yaw -40 deg
    c = scenario_config(cfg, d)
    assert c.grasp.objects == ("foam_block",) and c.grasp.near_start_frac == 0.0
    m = c.grasp  # the mission may take 8 + 2 + 10 s; the training episode 12 s
    assert m.episode_s == 20.0 > cfg.grasp.episode_s
    assert c.randomization.ote_tracking_s == 1.0  # the runtime's ote.forgetting_time_s
    env = SwoopVecEnv(c, "grasp", n_envs=64, seed=1)
    env.reset()
    heading = np.arctan2(env.body.r[:, 1, 0], env.body.r[:, 0, 0])
    rel = env.scene.pos - env.hover
    c_, s_ = np.cos(heading), np.sin(heading)
    along = c_ * rel[:, 0] + s_ * rel[:, 1]
    across = -s_ * rel[:, 0] + c_ * rel[:, 1]
    np.testing.assert_allclose(along, 1.2, atol=1e-9)  # where Table I puts it, in the
    np.testing.assert_allclose(across, -0.5, atol=1e-9)  # hover's heading frame
    np.testing.assert_allclose(rel[:, 2], -0.3, atol=1e-9)
    yaw = wrap_angle_batch(env.scene.yaw - heading)
    np.testing.assert_allclose(np.degrees(yaw), -40.0, atol=1e-6)


def test_a_scenario_the_training_env_cannot_lay_out_is_refused(tmp_path: Path, capsys) -> None:
    inline = tmp_path / "inline.yaml"
    inline.write_text("name: odd\nobject: {name: box, size_m: [0.05, 0.05, 0.05], mass_kg: 0.01}\n")
    with pytest.raises(ConfigError, match=r"inline\.yaml: object: 'box' is not a shipped"):
        scenario_config(load_training_config(), load_scenario_set(inline)[0])
    policy = Path(__file__).parents[1] / "swooper_rt" / "policies"
    default = sorted(policy.glob("*.npz"))[0]
    assert main([str(default), "--scenarios", str(inline), "--episodes", "2"]) == 2
    assert "is not a shipped config/objects file" in capsys.readouterr().err


def test_scenarios_fly_each_layout_and_print_a_line_each(cfg, tmp_path: Path, capsys) -> None:
    from swooper_rt.training.config import action_scaling

    path = constant_policy(tmp_path / "p.npz", [0, 0, 0, 0, 1], action_scaling(cfg))
    assert main([str(path), "--scenarios", "table1", "--episodes", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == [f"table1_{k}" for k in "abcde"] + ["total"]
    assert all("success   0/3" in ln for ln in lines[:5]), "hovering grasps nothing"
    assert lines[-1].split()[-1] == "0/15"
