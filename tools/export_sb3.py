#!/usr/bin/env python3
"""Convert a Stable-Baselines3 PPO .zip (+ optional VecNormalize pickle) into a policy file.

python tools/export_sb3.py model.zip out.npz [--vecnormalize vecnorm.pkl]
    [--thrust-offset 9.80665 --thrust-scale 9.80665 --rate-scale 6 6 3]
"""

from __future__ import annotations

import argparse
import sys

from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import PolicyError, load_policy
from swooper_rt.training.export import ExportError, export_files


def main(argv: list[str] | None = None) -> int:
    d = ActionScaling()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("model", help="SB3 PPO .zip")
    p.add_argument("out", help="output policy file (.npz)")
    p.add_argument("--vecnormalize", help="VecNormalize pickle saved with the model")
    p.add_argument("--thrust-offset", type=float, default=d.thrust_offset)
    p.add_argument("--thrust-scale", type=float, default=d.thrust_scale)
    p.add_argument("--rate-scale", type=float, nargs=3, default=list(d.rate_scale))
    a = p.parse_args(argv)
    scaling = ActionScaling(a.thrust_offset, a.thrust_scale, tuple(a.rate_scale))
    try:
        out = export_files(a.model, a.out, a.vecnormalize, scaling)
        pol = load_policy(out)
    except (ExportError, PolicyError, OSError, ValueError) as exc:
        print(f"export_sb3: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} (sha256 {pol.sha256[:12]}, self-test passed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
