"""Train the Swooper policy: ``python tools/train_policy.py --stage both --out DIR``.

Same as ``swooper-rt train``; see docs/training.md for the command that built
the bundled policy.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys

from swooper_rt.training.config import load_training_config
from swooper_rt.training.train import train


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", choices=["1", "2", "both", "scratch"], default="both")
    ap.add_argument("--config", default=None, help="training config (config/training/*.yaml)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--steps", type=int, default=None, help="override each stage's step budget")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    cfg = load_training_config(args.config)
    if args.seed is not None:
        import dataclasses

        cfg = dataclasses.replace(cfg, seed=args.seed)
    cmd = " ".join(shlex.quote(a) for a in ["swooper-rt", "train", *(argv or sys.argv[1:])])
    summary = train(cfg, args.stage, args.out, not args.no_progress, args.steps, cmd)
    print(json.dumps(summary, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
