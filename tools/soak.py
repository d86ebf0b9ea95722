#!/usr/bin/env python3
"""Soak: realtime HIL missions back to back (docs/soak.md).

python tools/soak.py --minutes 60 [--json] [--out FILE] [--scenarios table1] [--seed 0]
python tools/soak.py --report FILE     table and verdict of a saved (also partial) report

Prints one table row per mission as it ends, then the verdict against the targets
(no tick period more than 5 ms late, RSS growth < 5 MB/hour after the first
mission). ``--out`` is rewritten after every mission (a partial run is readable);
``--json`` prints the whole report as one JSON object at the end.
Exit 0 verdict PASS, 1 FAIL, 2 bad config or scenario set.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from swooper_rt.config import ConfigError, default_config_path, find_config, load_config  # noqa: E402
from swooper_rt.evaluation.sets import load_scenario_set  # noqa: E402
from swooper_rt.soak import (  # noqa: E402
    TABLE_HEADER,
    mission_row,
    report_from_json,
    report_text,
    run_soak,
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, help="soak duration (min)")
    p.add_argument("--report", type=Path, help="print the table and verdict of a saved report")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--out", type=Path, help="report JSON, rewritten after every mission")
    p.add_argument("--config", help="config file (default config/hil.yaml)")
    p.add_argument("--scenarios", default="table1", help="scenario set (default table1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first mission")
    p.add_argument("--controller", choices=("policy", "classical"))
    p.add_argument("--policy", help="policy file for --controller policy")
    p.add_argument("--max-missions", type=int, help="stop after this many missions")
    args = p.parse_args(argv)
    if args.report is not None:
        report = report_from_json(json.loads(args.report.read_text()))
        print(report_text(report) if not args.json else json.dumps(report.to_json()))
        return 0 if report.totals()["verdict"] == "PASS" else 1
    if args.minutes is None:
        p.error("--minutes is required (or --report FILE)")
    try:
        cfg = load_config(find_config(args.config) if args.config else default_config_path(True))
        scenarios = load_scenario_set(args.scenarios)
    except ConfigError as exc:
        print(f"soak: config error: {exc}", file=sys.stderr)
        return 2
    log = sys.stderr if args.json else sys.stdout
    print(TABLE_HEADER, file=log, flush=True)
    report = run_soak(
        cfg,
        scenarios,
        args.minutes,
        seed0=args.seed,
        controller=args.controller,
        policy_file=args.policy,
        max_missions=args.max_missions,
        out=args.out,
        on_mission=lambda m: print(mission_row(m), file=log, flush=True),
    )
    text = report_text(report)
    if args.json:
        print(text.split("\n\n", 1)[-1], file=sys.stderr)
        print(json.dumps(report.to_json()))
    else:
        print("\n" + text.split("\n\n", 1)[-1])
    return 0 if report.totals()["verdict"] == "PASS" else 1


if __name__ == "__main__":
    sys.exit(main())
