"""Rerun telemetry: a lockstep HIL mission saved with --rerun-save reads back with the scene,
the time series, the events and the blueprint; the sink's call is off the tick."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from swooper_rt.cli import main as cli_main
from swooper_rt.telemetry.recorder import read_log
from swooper_rt.telemetry.rerun_sink import SERIES, RerunSink, measure_call_overhead
from tests.conftest import CONFIG_DIR
from tests.test_loop_integration import fake_config
from tests.test_recorder import fly

SCENE = [
    "/world", "/world/drone", "/world/drone/axes", "/world/drone/gripper", "/world/object",
    "/world/table", "/world/grasp_point", "/world/terminal", "/world/trajectory",
    "/world/velocity", "/events",
]  # fmt: skip


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    d = tmp_path_factory.mktemp("rrd")
    rrd, log = d / "mission.rrd", d / "log"
    code = cli_main(["--hil", "--rerun-save", str(rrd), "--log", str(log)])
    assert code == 0
    return rrd, log


def entity_rows(path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def test_saved_mission_has_the_scene_series_and_events(saved):
    rrd, log = saved
    n = len(read_log(log))
    st = RrdReader(rrd).store()
    summary = str(st.summary())
    for path in SCENE:
        assert f"{path} " in summary, path
    rows = entity_rows(rrd)
    assert rows["/world/drone"] == n  # every tick, nothing dropped in lockstep
    for path in SERIES:
        if path != "/plots/battery_v":
            assert rows[f"/{path}"] >= n - 1, path
    assert rows["/events"] >= 5
    assert "mission" in str(st.schema())


def test_saved_mission_has_the_default_blueprint(saved):
    rrd, _ = saved
    assert [b.kind for b in RrdReader(rrd).blueprints()] == ["blueprint"]


def test_drone_pose_matches_the_recorded_estimate(saved):
    rrd, log = saved
    flight = read_log(log)
    chunks = [c for c in RrdReader(rrd).stream().to_chunks() if c.entity_path == "/world/drone"]
    got = []
    for c in chunks:
        rb = c.to_record_batch()
        mission = rb.column("mission").cast(pa.int64()).to_pylist()  # ns
        trans = rb.column("Transform3D:translation").to_pylist()
        got += [(m, t[0]) for m, t in zip(mission, trans, strict=True)]
    got.sort(key=lambda x: x[0])
    pos = np.array([g[1] for g in got])
    np.testing.assert_allclose(pos, flight.ticks["position"], atol=1e-6)
    np.testing.assert_allclose(np.array([g[0] for g in got]) / 1e9, flight.ticks["t"], atol=1e-9)


def test_call_overhead_is_measured_and_drops_are_counted(tmp_path):
    cfg = fake_config(CONFIG_DIR)
    results = fly(cfg, [], until=4.0)
    from swooper_rt.telemetry.rerun_sink import open_stream

    sink = RerunSink(open_stream(save=str(tmp_path / "b.rrd")), cfg, queue_size=2)
    over = measure_call_overhead(sink, results, repeat=3)
    sink.close()
    c = sink.counters
    assert over.n == 3 * len(results) == c.offered
    assert c.queued + c.dropped == c.offered and c.consumed == c.queued
    assert over.median_us > 0 and over.p99_us >= over.median_us
