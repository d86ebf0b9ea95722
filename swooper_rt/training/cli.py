"""``swooper-rt train``: two-stage PPO training of the Swooper policy (docs/training.md)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from typing import Any


def add_train_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``train`` subcommand on an argparse subparsers object."""
    t = sub.add_parser("train", help="train the policy (PPO, Learning-to-fly + Learning-to-grasp)")
    t.add_argument(
        "--stage",
        choices=["1", "2", "both", "scratch", "demos"],
        default=None,
        help="PPO stages (default both), or demos: the bundled policy's recipe (classical-pilot"
        " demonstrations, behaviour cloning, DAgger, PPO fine-tune; docs/training.md)",
    )
    t.add_argument(
        "--config",
        dest="train_config",
        default=None,
        help="training config (default config/training/swooper.yaml)",
    )
    t.add_argument("--out", help="output folder (models, curves, policy.npz)")
    t.add_argument(
        "--steps",
        type=int,
        default=None,
        help="override each stage's step budget (demos: the PPO fine-tune's)",
    )
    t.add_argument("--seed", type=int, default=None, help="override the config's seed")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw = t.add_argument_group("sweeps (settings x seeds as Ray tasks, docs/training.md)")
    sw.add_argument("--sweep", metavar="FILE", help="sweep file (config/training/fig4.yaml)")
    sw.add_argument("--address", help="existing Ray cluster (default: a local Ray here)")
    sw.add_argument("--max-parallel", type=int, help="runs at once (default: one per core)")
    sw.add_argument("--results", metavar="DIR", help="also copy the Fig. 4 files here")
    sw.add_argument("--serial", action="store_true", help="one run after another, no Ray")
    t.set_defaults(func=cmd_train)
    return t


def cmd_train(args: argparse.Namespace, argv: list[str] | None = None) -> int:
    from swooper_rt.config import ConfigError
    from swooper_rt.training.config import load_training_config
    from swooper_rt.training.train import train

    words = argv if argv is not None else sys.argv[1:]
    command = " ".join(shlex.quote(w) for w in ["swooper-rt", *words])
    if args.sweep:
        from swooper_rt.training.sweep import sweep_main

        given = {"--stage": args.stage, "--config": args.train_config, "--seed": args.seed}
        for flag, value in given.items():
            if value is not None:
                raise ConfigError(flag, "", "a sweep takes it from the sweep file")
        return sweep_main(
            args.sweep, args.out, args.address, args.max_parallel, args.steps, args.results,
            args.serial, command,
        )  # fmt: skip
    if args.out is None:
        raise ConfigError("--out", "", "expected an output folder")
    if args.seed is not None and not 0 <= args.seed < 2**31:
        raise ConfigError("--seed", "", f"expected 0 .. 2147483647, got {args.seed}")
    if args.steps is not None and args.steps < 1:
        raise ConfigError("--steps", "", f"expected a positive number, got {args.steps}")
    stage = args.stage or "both"
    cfg = load_training_config(args.train_config)
    if args.seed is not None:
        cfg = dataclasses.replace(cfg, seed=args.seed)
    if stage == "demos":
        from swooper_rt.training import demos

        spec = demos.PipelineSpec()
        if args.steps is not None:
            spec = dataclasses.replace(spec, finetune_steps=args.steps)
        summary = demos.pipeline(cfg, args.out, seed=cfg.seed, spec=spec, command=command)
        print(json.dumps({"command": command, **summary}, indent=2, default=str))
        return 0
    summary = train(cfg, stage, args.out, not args.no_progress, args.steps, command)
    print(json.dumps(summary, indent=2, default=str))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry of ``tools/train_policy.py``: the ``train`` subcommand's arguments."""
    ap = argparse.ArgumentParser(prog="train_policy.py")
    sub = ap.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    words = ["train", *(argv if argv is not None else sys.argv[1:])]
    from swooper_rt.config import ConfigError

    try:
        return cmd_train(ap.parse_args(words), words)
    except ConfigError as exc:
        print(f"train: config error: {exc}", file=sys.stderr)
        return 2
