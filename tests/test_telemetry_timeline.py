"""One timeline in every mode: a realtime HIL run (wall clock: the runtime's ``t`` is the
event loop's monotonic time) records ``mission_t`` from 0 at its first tick and the ticks'
wall time; the live rerun stream and the rerun recording converted from its flight log
carry the same two timelines."""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from swooper_rt.telemetry.recorder import read_log
from swooper_rt.telemetry.replay import log_to_rrd
from swooper_rt.telemetry.view import TIMELINE, WALL_TIMELINE


def times(path, entity: str) -> list[tuple[int, int]]:
    """``(mission ns, wall ns)`` of every row of ``entity``, in order."""
    out = []
    for c in RrdReader(str(path)).stream().to_chunks():
        if c.entity_path == entity and not c.is_static:
            rb = c.to_record_batch()
            mission = rb.column(TIMELINE).cast(pa.int64()).to_pylist()
            wall = rb.column(WALL_TIMELINE).cast(pa.int64()).to_pylist()
            out += list(zip(mission, wall, strict=True))
    return sorted(out)


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    pytest.importorskip("pybullet")
    import swooper_rt.hil.runner as runner
    from swooper_rt.cli import telemetry_sinks
    from swooper_rt.config import default_config_path, load_config
    from swooper_rt.hil.scenario import find_scenario, load_scenario

    d = tmp_path_factory.mktemp("realtime")
    cfg = load_config(default_config_path(True))
    cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, max_mission_s=2.0))
    args = argparse.Namespace(
        realtime=True, controller="classical", policy=None, rerun=False, rerun_connect=None,
        rerun_save=str(d / "live.rrd"), log=str(d / "log"),
    )  # fmt: skip
    sinks = telemetry_sinks(args, cfg)
    wall0, mono0 = time.time(), time.monotonic()
    try:
        runner.run_mission(
            cfg, load_scenario(find_scenario("default")), 0, "classical", realtime=True,
            sinks=sinks,
        )  # fmt: skip
    finally:
        for s in sinks:
            s.close()
    rerun_sink = next(s for s in sinks if s.name == "rerun")
    return d, (wall0, time.time()), mono0, rerun_sink.counters


def test_realtime_run_counts_mission_time_from_its_first_tick(realtime_run):
    d, (wall0, wall1), mono0, _ = realtime_run
    ticks = read_log(d / "log").ticks
    t, mission, wall = ticks["t"], ticks["mission_t"], ticks["wall_time"]
    assert abs(t[0] - mono0) < 30.0  # the runtime's own clock: monotonic, not zeroed
    assert mission[0] == 0.0
    np.testing.assert_allclose(mission, t - t[0], atol=1e-9)
    assert 1.5 <= mission[-1] <= 4.0  # the 2 s run
    assert wall0 <= wall[0] and wall[-1] <= wall1 and np.all(np.diff(wall) > 0)


def test_live_stream_and_replayed_log_show_the_same_timelines(realtime_run, tmp_path):
    d, _, _, counters = realtime_run
    flight = read_log(d / "log")
    live = times(d / "live.rrd", "/plots/speed")
    assert len(live) == counters.offered - counters.dropped  # one row per tick it kept
    assert live[0][0] == 0
    replayed = tmp_path / "replayed.rrd"
    log_to_rrd(flight, replayed)
    again = times(replayed, "/plots/speed")
    assert len(again) == len(flight)
    assert set(live) <= set(again)  # the same stamps, to the nanosecond
    np.testing.assert_allclose(
        np.array(again, dtype=float) / 1e9,
        np.column_stack([flight.ticks["mission_t"], flight.ticks["wall_time"]]),
        rtol=0, atol=2e-6,
    )  # fmt: skip
