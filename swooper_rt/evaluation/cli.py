"""``swooper-rt eval``: Monte-Carlo lockstep HIL missions over a scenario set or a fault campaign.

    swooper-rt eval --scenarios table1 --trials 20 --seed 0 --json
    swooper-rt eval --scenarios yaw_sweep --out results/yaw
    swooper-rt eval --scenarios table1_a --swoop-speeds 0.8,1.0,1.2,1.4,1.6 --out results/speed
    swooper-rt eval --faults campaign --trials 20 --out results/faults
    swooper-rt eval --scenarios table1 --compare --policy my.npz
    swooper-rt eval --scenarios table1 --trials 20 --ray auto      # trials on a Ray cluster

Exit codes: 0 the evaluation ran (and, for a fault campaign, every trial ended in an
expected state without an uncontrolled crash), 1 a fault trial did not, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

from swooper_rt.cliargs import seed_value
from swooper_rt.config import (
    CONFIG_DIR,
    ConfigError,
    default_config_path,
    find_config,
    load_config,
)

# the twin's modules (pybullet) are imported by ``eval`` itself, not by the CLI's parser
FAULTS_DIR = CONFIG_DIR / "scenarios" / "faults"


def add_eval_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``eval`` on the CLI's subparsers."""
    e = sub.add_parser("eval", help="Monte-Carlo HIL evaluation over a scenario set or faults")
    e.add_argument("--config", dest="config", default=argparse.SUPPRESS)
    e.add_argument(
        "--scenarios", default="table1", help="scenario file, set file, directory or name"
    )
    e.add_argument("--faults", help="fault campaign file or name (config/scenarios/faults)")
    e.add_argument("--trials", type=int, help="trials per scenario (default 20, or the campaign's)")
    e.add_argument("--seed", type=seed_value, default=0, help="base seed (default 0)")
    e.add_argument("--controller", choices=("policy", "classical"), help="pilot for the grasp")
    e.add_argument("--policy", help="policy file (.npz) for the policy controller")
    e.add_argument("--compare", action="store_true", help="fly policy and classical side by side")
    e.add_argument("--no-randomize", action="store_true", help="nominal twin in every trial")
    e.add_argument(
        "--swoop-speeds", help="comma-separated swoop speeds (m/s) of the classical pilot"
    )
    e.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    e.add_argument(
        "--ray",
        metavar="ADDRESS",
        help="fly the trials as Ray tasks: 'local' (a Ray of --workers CPUs here), or an"
        " existing cluster (auto, HOST:PORT, ray://HOST:10001)",
    )
    e.add_argument("--out", help="directory for report.md, results.csv, summary.json and plots")
    e.add_argument("--json", action="store_true", help="print one JSON object with the summary")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.set_defaults(func=eval_main)
    return e


def _speeds(text: str | None) -> list[float | None]:
    if not text:
        return [None]
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError("--swoop-speeds", "", f"expected numbers, got {text!r}") from None
    if not values or any(not 0.1 <= v <= 5.0 for v in values):
        raise ConfigError("--swoop-speeds", "", "expected speeds between 0.1 and 5.0 m/s")
    return list(values)


def _campaign_path(name: str) -> Path:
    p = Path(name)
    for c in (p, FAULTS_DIR / name, FAULTS_DIR / f"{name}.yaml"):
        if c.is_file():
            return c
    raise ConfigError(name, "", "no such fault campaign file")


def check_out_dir(out: str) -> Path:
    """The ``--out`` directory, created now: a path that is a file or cannot be created or
    written is an error before any trial runs."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ConfigError("--out", "", f"{out} exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("--out", "", f"cannot create {out}: {exc.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ConfigError("--out", "", f"{out} is not writable")
    return path


def _controllers(args: argparse.Namespace, default: str) -> list[str]:
    if args.compare:
        return ["policy", "classical"]
    return [args.controller or default]


def _check_policy(args: argparse.Namespace, cfg: Any, controllers: list[str]) -> None:
    if "policy" not in controllers:
        return
    from swooper_rt.app import choose_pilot

    choice = choose_pilot(cfg, "policy", args.policy)
    if choice.error or choice.pilot is None:
        raise ConfigError(args.policy or "policy", "", f"policy refused: {choice.error}")


def eval_main(args: argparse.Namespace) -> int:
    """Entry of ``swooper-rt eval``."""
    from swooper_rt.evaluation.faults import load_campaign
    from swooper_rt.evaluation.runner import (
        EvaluationStopped,
        plan_trials,
        run_trials,
        summarize,
    )
    from swooper_rt.evaluation.sets import load_scenario_set, unique_names

    out_dir = check_out_dir(args.out) if args.out else None
    if args.workers < 1:
        raise ConfigError("--workers", "", f"expected at least 1, got {args.workers}")
    config_path = getattr(args, "config", None)
    cfg = load_config(find_config(config_path) if config_path else default_config_path(True))
    controllers = _controllers(args, cfg.control.controller)
    _check_policy(args, cfg, controllers)
    if args.trials is not None and args.trials < 1:
        raise ConfigError("--trials", "", "expected a positive number of trials")
    fault = None
    if args.faults:
        campaign = load_campaign(_campaign_path(args.faults))
        campaign.scenario.check(cfg.mission, cfg.safety)  # before any trial
        trials = args.trials or campaign.trials
        plan = []
        for j, spec in enumerate(campaign.faults):
            plan += plan_trials(
                [campaign.scenario], [spec.label], trials, args.seed + 7919 * j, controllers,
                randomize=not args.no_randomize, policy_file=args.policy,
                config_path=config_path, fault=spec,
            )  # fmt: skip
        title = f"Fault campaign {Path(campaign.source).stem}"
    else:
        scenarios = load_scenario_set(args.scenarios)
        for sc in scenarios:  # floor, geofence, reach: before any trial
            sc.check(cfg.mission, cfg.safety)
        plan = plan_trials(
            scenarios, unique_names(scenarios), args.trials or 20, args.seed, controllers,
            randomize=not args.no_randomize, policy_file=args.policy, config_path=config_path,
            swoop_speeds=_speeds(args.swoop_speeds), fault=fault,
        )  # fmt: skip
        title = f"Evaluation of {args.scenarios}"
    try:
        records = run_trials(
            plan, args.workers, progress=not args.no_progress, desc="eval", ray_address=args.ray
        )
    except EvaluationStopped as stop:
        print(f"eval: {stop} (no results written)", file=sys.stderr)
        return 128 + signal.Signals[stop.signal_name].value
    summary = summarize(records)
    summary.update(
        seed=args.seed, randomize=not args.no_randomize, controllers=controllers,
        scenarios=args.faults or args.scenarios,
    )  # fmt: skip
    if out_dir is not None:
        from swooper_rt.evaluation.report import write_outputs

        write_outputs(records, summary, out_dir, title)
    if args.json:
        print(json.dumps(summary))
    else:
        from swooper_rt.evaluation.report import fault_table, scenario_table

        print(fault_table(records) if args.faults else scenario_table(summary))
    if args.faults:
        ok = all(r.get("as_expected") is not False for r in records) and not any(
            r["uncontrolled_crash"] for r in records
        )
        return 0 if ok else 1
    return 0
