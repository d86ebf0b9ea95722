"""A policy file flown deterministically in the training environment.

``python -m swooper_rt.training.evaluate POLICY.npz [--task fly|grasp] [--episodes N]
[--yaw-range DEG] [--scenarios SET] [--config FILE] [--json]``: one episode per drone,
randomisation as configured; the same NumPy network the runtime flies
(``Policy.mlp.forward_batch``), so this is the training-side figure of the cross-simulator
check (the twin's is ``swooper-rt eval``). With ``--scenarios`` (a set or file of
``config/scenarios``, e.g. ``table1``) each scenario's object, position and yaw are flown
``--episodes`` times, the twin's trials in the training environment.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from typing import Any

import numpy as np

from swooper_rt.config import ConfigError
from swooper_rt.control.policy import Policy, PolicyError, load_policy
from swooper_rt.evaluation.sets import load_scenario_set
from swooper_rt.hil.scenario import Perturbations, Scenario
from swooper_rt.training.config import TrainingConfig, load_training_config
from swooper_rt.training.env import SwoopVecEnv, runtime_config, shipped_object


def evaluate_in_env(
    policy: Policy,
    cfg: TrainingConfig,
    task: str = "grasp",
    episodes: int = 256,
    seed: int = 0,
    yaw_range_deg: float | None = None,
) -> dict[str, Any]:
    """First episode of each of ``episodes`` drones: success, crash and grasp rates,
    mean grasp speed (m/s), the final distance to the desired position (m), its mean
    vector in the policy frame (m: a fixed offset shows here) and the final yaw error (deg)."""
    env = SwoopVecEnv(cfg, task, n_envs=episodes, seed=seed, scaling=policy.scaling)  # type: ignore[arg-type]
    if yaw_range_deg is not None:
        env.curriculum.range_deg = float(yaw_range_deg)
        env.curriculum.frozen = True
    obs = env.reset()
    first: list[dict[str, Any] | None] = [None] * episodes
    dist = np.full(episodes, np.nan)
    err = np.full((episodes, 3), np.nan)
    yaw = np.full(episodes, np.nan)
    while any(f is None for f in first):
        raw = policy.mlp.forward_batch(obs)
        obs, _, done, infos = env.step_actions(raw)
        for i in np.flatnonzero(done):
            if first[i] is None:
                first[i] = infos[i]
                term = infos[i]["terminal_observation"]
                dist[i] = float(np.linalg.norm(term[0:3]))
                err[i] = term[0:3]
                yaw[i] = abs(math.degrees(float(term[5])))
    got = [f for f in first if f is not None]
    speeds = [f["grasp_speed"] for f in got if f["grasped"] and np.isfinite(f["grasp_speed"])]
    per_object = {}
    if task == "grasp":
        for name in dict.fromkeys(f["object"] for f in got):
            sel = [f for f in got if f["object"] == name]
            sp = [f["grasp_speed"] for f in sel if f["grasped"] and np.isfinite(f["grasp_speed"])]
            per_object[name] = {
                "episodes": len(sel),
                "success_rate": round(float(np.mean([f["is_success"] for f in sel])), 4),
                "grasp_detected_rate": round(float(np.mean([f["grasp_detected"] for f in sel])), 4),
                "knock_rate": round(float(np.mean([f["knocked"] for f in sel])), 4),
                "mean_grasp_speed_mps": round(float(np.mean(sp)), 3) if sp else float("nan"),
            }
    return {
        "task": task,
        "episodes": episodes,
        "yaw_range_deg": float(env.curriculum.range_deg),
        "success_rate": float(np.mean([f["is_success"] for f in got])),
        "tracked_rate": float(np.mean([f.get("tracked", False) for f in got])),
        "crash_rate": float(np.mean([f["crash"] for f in got])),
        "grasp_rate": float(np.mean([f["grasped"] for f in got])),
        "grasp_detected_rate": float(np.mean([f.get("grasp_detected", False) for f in got])),
        "knock_rate": float(np.mean([f.get("knocked", False) for f in got])),
        "drop_rate": float(np.mean([f.get("dropped", False) for f in got])),
        "mean_grasp_speed_mps": float(np.mean(speeds)) if speeds else float("nan"),
        "final_distance_m_median": float(np.median(dist)),
        "final_distance_m_p90": float(np.percentile(dist, 90)),
        "final_offset_m_mean": [round(float(x), 4) for x in np.mean(err, axis=0)],
        "final_yaw_error_deg_median": float(np.median(yaw)),
        "final_yaw_error_deg_p90": float(np.percentile(yaw, 90)),
        "per_object": per_object,
    }


def scenario_config(cfg: TrainingConfig, scenario: Scenario) -> TrainingConfig:
    """``cfg`` whose grasp episodes are ``scenario``'s: its object at its position and yaw
    relative to the hover, every episode from the hover (no near starts), as long as the
    mission's own time budget (approach, grasp and lift timeouts), which is what the
    twin's mission allows, and with the runtime's thrust-gain estimate following the
    true gain (``ote.forgetting_time_s``) as it does in the twin. ConfigError for what the
    training environment cannot lay out (an object that is not a shipped file, a terminal
    point of its own, perturbations)."""
    spec = scenario.spec
    try:
        shipped = shipped_object(spec.object)
    except ConfigError:
        shipped = None
    file = scenario.source or scenario.name
    if shipped != scenario.obj:
        raise ConfigError(
            file, "object", f"{spec.object!r} is not a shipped config/objects file (the "
            "training environment draws only those)",
        )  # fmt: skip
    for key, twin_only in (
        ("terminal_m", spec.terminal_m is not None),
        ("perturbations", spec.perturbations != Perturbations()),
    ):
        if twin_only:
            raise ConfigError(file, key, "flown only in the twin, not in the training env")
    rt = runtime_config(cfg)
    m = rt.mission
    budget = m.approach_timeout_s + m.grasp_timeout_s + m.lift_timeout_s
    grasp = dataclasses.replace(
        cfg.grasp,
        objects=(spec.object,),
        object_min_m=tuple(spec.object_position_m),
        object_max_m=tuple(spec.object_position_m),
        object_yaw_center_deg=spec.object_yaw_deg,
        object_yaw_deg=0.0,
        yaw_curriculum=False,
        near_start_frac=0.0,
        table_size_m=tuple(spec.table_size_m),
        episode_s=max(cfg.grasp.episode_s, budget),
    )
    tracking = dataclasses.replace(cfg.randomization, ote_tracking_s=rt.ote.forgetting_time_s)
    return dataclasses.replace(cfg, grasp=grasp, randomization=tracking)


def evaluate_scenarios_in_env(
    policy: Policy, cfg: TrainingConfig, scenarios: list[Scenario], trials: int, seed: int = 0
) -> list[dict[str, Any]]:
    """Per scenario: ``trials`` grasp episodes of its layout (:func:`scenario_config`), the
    :func:`evaluate_in_env` figures and the scenario's name. Every layout is checked
    (ConfigError) before the first flies."""
    cfgs = [scenario_config(cfg, sc) for sc in scenarios]
    return [
        {"scenario": sc.name, **evaluate_in_env(policy, c, "grasp", trials, seed)}
        for sc, c in zip(scenarios, cfgs, strict=True)
    ]


def scenario_lines(results: list[dict[str, Any]]) -> list[str]:
    """One line per scenario and a total: successes, knocks, crashes, grasp speed."""
    lines = []
    for r in results:
        n = r["episodes"]
        lines.append(
            f"{r['scenario']:16s} success {round(r['success_rate'] * n):3d}/{n}  knocks "
            f"{round(r['knock_rate'] * n):3d}  crashes {round(r['crash_rate'] * n):3d}  "
            f"grasp speed {r['mean_grasp_speed_mps']:.2f} m/s"
        )
    ok = sum(round(r["success_rate"] * r["episodes"]) for r in results)
    lines.append(f"{'total':16s} success {ok}/{sum(r['episodes'] for r in results)}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m swooper_rt.training.evaluate")
    ap.add_argument("policy")
    ap.add_argument("--task", choices=["fly", "grasp"], default="grasp")
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--yaw-range", type=float, default=None, help="fly: yaw range (deg)")
    ap.add_argument("--scenarios", default=None, help="grasp: a scenario set, e.g. table1")
    ap.add_argument("--config", default=None, help="training config (default: the shipped one)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error("--episodes: expected a positive number")
    try:
        cfg = load_training_config(a.config)
        policy = load_policy(a.policy)
        if a.scenarios is not None:
            scenarios = load_scenario_set(a.scenarios)
            results = evaluate_scenarios_in_env(policy, cfg, scenarios, a.episodes, a.seed)
            print(json.dumps(results) if a.json else "\n".join(scenario_lines(results)))
            return 0
    except (ConfigError, PolicyError) as exc:
        print(f"{ap.prog}: {exc}", file=sys.stderr)
        return 2
    r = evaluate_in_env(policy, cfg, a.task, a.episodes, a.seed, a.yaw_range)
    if a.json:
        print(json.dumps(r))
    else:
        for k, v in r.items():
            print(f"{k:26s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
