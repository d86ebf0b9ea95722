"""Benchmark: the tick-side cost of the telemetry sinks' ``__call__`` (µs per tick).

``python -m swooper_rt.telemetry.bench`` flies a lockstep fake-driver mission
to collect real :class:`TickResult` s, then times ``sink(result)`` for the
rerun sink (to a temporary .rrd) and the flight recorder (to a temporary
directory). Prints median / p99 / max µs and the drops.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np

from swooper_rt.app import build_runtime, choose_pilot
from swooper_rt.clock import SimClock
from swooper_rt.config import default_config_path, load_config
from swooper_rt.control.phases import Phase
from swooper_rt.hil.pointmass import PointMassPlant
from swooper_rt.telemetry.recorder import FlightRecorder
from swooper_rt.telemetry.rerun_sink import RerunSink, measure_call_overhead, open_stream


def fake_mission_results(until: float = 20.0) -> tuple[list, object]:
    cfg = load_config(default_config_path(True))
    cfg = dataclasses.replace(cfg, ote=dataclasses.replace(cfg.ote, hover_throttle=0.3))
    plant = PointMassPlant(cfg, hover_throttle=0.3)
    plant.object_position = np.array([0.9, 0.05, 0.65])
    results: list = []
    rt = build_runtime(
        cfg, SimClock(), plant, pilot=choose_pilot(cfg, "classical"), auto=True,
        sinks=[results.append],
    )  # fmt: skip

    async def main() -> None:
        await rt.start()
        await rt.run(stop_when=lambda r: r.t >= until or (r.phase == Phase.DISARMED and r.t > 1))

    asyncio.run(main())
    return results, cfg


def run(repeat: int = 5) -> dict[str, dict]:
    results, cfg = fake_mission_results()
    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as d:
        big = 100000
        rerun = RerunSink(open_stream(save=str(Path(d) / "b.rrd")), cfg, big)
        out["rerun"] = dataclasses.asdict(measure_call_overhead(rerun, results, repeat))
        rerun.close()
        rec = FlightRecorder(Path(d) / "log", {"format": "bench"}, big)
        out["recorder"] = dataclasses.asdict(measure_call_overhead(rec, results, repeat))
        rec.close()
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
