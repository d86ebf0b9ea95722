"""A stop (SIGTERM) in every flying phase of lockstep HIL missions: does the drone land?

    python tools/stop_sweep.py [--scenarios table1_a,table1_e] [--seeds 4]

For each scenario, phase (TAKEOFF..TERMINAL) and seed, one mission gets a real SIGTERM
when it first reaches the phase; prints how many landed safely, crashes, the touchdown
speeds and the time from the signal to the end of the run (simulated seconds).
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
from pathlib import Path

from swooper_rt.config import load_config
from swooper_rt.control.phases import Phase
from swooper_rt.hil.runner import run_mission
from swooper_rt.hil.scenario import find_scenario, load_scenario

PHASES = (Phase.TAKEOFF, Phase.HOVER, Phase.APPROACH, Phase.GRASP, Phase.LIFT, Phase.TERMINAL)


def one(cfg, scenario, phase: Phase, seed: int) -> dict:
    box: dict = {}

    def setup(rt, twin) -> None:
        box["twin"] = twin

        def sink(r) -> None:
            if r.phase == phase and "t" not in box:
                box["t"] = r.t
                os.kill(os.getpid(), signal.SIGTERM)
            if "t" in box:
                box["end"] = r.t

        rt.loop.sinks = [*rt.loop.sinks, sink]

    r = run_mission(cfg, scenario, seed=seed, setup=setup)
    touch = [e.details.get("speed_mps") for e in box["twin"].events if e.kind == "touchdown"]
    return {
        "sent": "t" in box,
        "safe": r.stopped_safely,
        "crashed": r.crashed,
        "touchdown_mps": touch[-1] if touch else None,
        "end_s": box["end"] - box["t"] if "t" in box else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="table1_a,table1_e")
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args()
    cfg = load_config(Path(__file__).resolve().parent.parent / "config" / "hil.yaml")
    rows = [
        one(cfg, load_scenario(find_scenario(name)), phase, seed)
        for name in args.scenarios.split(",")
        for phase in PHASES
        for seed in range(args.seeds)
    ]
    sent = [r for r in rows if r["sent"]]
    touch = [r["touchdown_mps"] for r in sent if r["touchdown_mps"] is not None]
    ends = [r["end_s"] for r in sent]
    print(
        f"{len(sent)} stops in flight: {sum(r['safe'] for r in sent)} landed safely, "
        f"{sum(r['crashed'] for r in sent)} crashed; touchdown {min(touch):.2f}-{max(touch):.2f} "
        f"m/s; signal to end of run median {statistics.median(ends):.1f} s, max {max(ends):.1f} s"
    )
    return 0 if all(r["safe"] for r in sent) else 1


if __name__ == "__main__":
    raise SystemExit(main())
