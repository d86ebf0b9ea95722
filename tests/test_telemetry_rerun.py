"""Rerun telemetry: a lockstep HIL mission saved with --rerun-save reads back with the scene,
the state lanes, the time series, the events and the stored blueprint (panels, views,
camera, names); the replayed log converts to the same recording; the sink's call is off
the tick."""

from __future__ import annotations

import math
import re

import numpy as np
import pyarrow as pa
import pytest
from rerun.blueprint import PanelState
from rerun.blueprint.components import LinkAxis
from rerun.blueprint.encodings import TextLogColumnKind
from rerun.chunk import RrdReader

from swooper_rt.cli import main as cli_main
from swooper_rt.telemetry.recorder import read_log
from swooper_rt.telemetry.rerun_sink import SERIES, RerunSink, measure_call_overhead
from swooper_rt.telemetry.view import (
    PLOTS,
    STATE_LANES,
    TIMELINE,
    WALL_TIMELINE,
    Framing,
    camera_for,
)
from tests.conftest import CONFIG_DIR
from tests.test_loop_integration import fake_config
from tests.test_recorder import fly

SCENE = [
    "/world", "/world/drone", "/world/drone/axes", "/world/drone/gripper",
    "/world/drone/label", "/world/home", "/world/object", "/world/table",
    "/world/grasp_point", "/world/grasp_point/label", "/world/terminal", "/world/setpoint",
    "/world/velocity", "/events", *(f"/{lane}" for lane in STATE_LANES),
    *(f"/world/trajectory/{p}" for p in ("TAKEOFF", "HOVER", "APPROACH", "GRASP", "LIFT", "LAND")),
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


def column(path, entity: str, name: str) -> list[tuple[float, object]]:
    """``(mission time s, value)`` of one component of one entity, in time order."""
    got = []
    for c in RrdReader(path).stream().to_chunks():
        if c.entity_path != entity or c.is_static:
            continue
        rb = c.to_record_batch()
        if name not in rb.schema.names:
            continue
        ts = rb.column(TIMELINE).cast(pa.int64()).to_pylist()
        got += [(t / 1e9, v) for t, v in zip(ts, rb.column(name).to_pylist(), strict=True)]
    return sorted(got, key=lambda x: x[0])


def stored_blueprints(path) -> list[dict[str, dict[str, object]]]:
    """Every blueprint store in the file: entity path -> component -> last value."""
    reader = RrdReader(path)
    out = []
    for store in reader.blueprints():
        entities: dict[str, dict[str, object]] = {}
        for c in reader.stream(store=store).to_chunks():
            rb = c.to_record_batch()
            for f in rb.schema:
                if ":" in f.name:
                    entities.setdefault(c.entity_path, {})[f.name] = rb.column(f.name).to_pylist()[
                        -1
                    ]
        out.append(entities)
    return out


def framed_blueprint(path) -> dict[str, dict[str, object]]:
    """The one stored blueprint with a fixed camera (the view the recording opens with)."""
    framed = [b for b in stored_blueprints(path) if any(e.endswith("/EyeControls3D") for e in b)]
    assert len(framed) == 1
    return framed[0]


def views(bp) -> dict[str, dict[str, object]]:
    """View display name -> {class, origin, contents, path}."""
    out = {}
    for entity, comps in bp.items():
        if "ViewBlueprint:display_name" in comps:
            contents = bp.get(f"{entity}/ViewContents", {}).get("ViewContents:query")
            out[comps["ViewBlueprint:display_name"][0]] = {
                "class": comps["ViewBlueprint:class_identifier"][0],
                "origin": comps["ViewBlueprint:space_origin"][0],
                "contents": contents,
                "path": entity,
            }
    return out


def test_saved_mission_has_the_scene_lanes_series_and_events(saved):
    rrd, log = saved
    n = len(read_log(log))
    st = RrdReader(rrd).store()
    summary = str(st.summary())
    for path in SCENE:
        assert f"{path} " in summary, path
    rows = entity_rows(rrd)
    assert rows["/world/drone"] == n - 1  # every tick but the first (no estimate yet)
    for path in SERIES:
        assert rows[f"/{path}"] == n, path  # every tick, NaN where a line does not apply
    assert rows["/events"] >= 5
    schema = str(st.schema())
    assert TIMELINE in schema and WALL_TIMELINE in schema


def test_state_lanes_name_the_phase_pilot_safety_and_gripper(saved):
    rrd, _ = saved
    lanes = {
        lane: [v[0] for _, v in column(rrd, f"/{lane}", "StateChange:state")]
        for lane in STATE_LANES
    }
    assert lanes["phase"] == [
        "IDLE", "ARMED", "TAKEOFF", "HOVER", "APPROACH", "GRASP", "LIFT", "TERMINAL", "LAND",
        "DISARMED",
    ]  # fmt: skip
    assert lanes["pilot"] == ["off", "fallback", "policy", "fallback", "off"]
    assert lanes["safety"] == ["NOMINAL"]
    assert "closed" in lanes["gripper"] and lanes["gripper"][0] == lanes["gripper"][-1] == "open"
    # the drone's label carries both names
    labels = [v[0] for _, v in column(rrd, "/world/drone/label", "Points3D:labels")]
    assert "APPROACH · policy" in labels and "LAND · fallback" in labels


def test_tracking_plot_draws_setpoint_steps_apart_from_tracking(saved):
    rrd, log = saved
    flight = read_log(log)
    phase = flight.ticks["phase"]
    start = int(np.argmax(phase == "APPROACH"))
    t_approach = float(flight.ticks["mission_t"][start])
    steps = {round(t, 6): v[0] for t, v in column(rrd, "/plots/tracking/step", "Scalars:scalars")}
    goal = {round(t, 6): v[0] for t, v in column(rrd, "/plots/tracking/goal", "Scalars:scalars")}
    jump = float(
        np.linalg.norm(np.diff(flight.ticks["desired_position"][start - 1 : start + 1], axis=0))
    )
    assert jump > 0.5  # the setpoint moves from the hover point to the grasp point
    key = round(t_approach, 6)
    assert steps[key] == pytest.approx(jump) and math.isnan(goal[key])  # a step, not tracking
    marked = [v for v in steps.values() if math.isfinite(v)]
    assert 3 <= len(marked) <= 8 and all(v > 0.05 for v in marked)
    # the goal distance closes to within the grasp tolerance while the policy flies
    flown = [v for v in goal.values() if math.isfinite(v)]
    assert min(flown) < 0.05 < max(flown)


def test_stored_blueprint_opens_ready_to_watch(saved):
    rrd, _ = saved
    bp = framed_blueprint(rrd)
    collapsed = [PanelState.Collapsed.value]
    for panel in ("/blueprint_panel", "/selection_panel"):
        assert bp[panel]["PanelBlueprint:state"] == collapsed, panel
    assert bp["/time_panel"]["TimePanelBlueprint:state"] == collapsed
    assert bp["/time_panel"]["TimePanelBlueprint:timeline"] == [TIMELINE]
    v = views(bp)
    assert v["scene"]["class"] == "3D" and v["scene"]["origin"] == "/world"
    lanes = v["phase, pilot, safety, gripper"]
    assert lanes["class"] == "StateTimeline"
    assert lanes["contents"] == [f"/{lane}" for lane in STATE_LANES]
    assert v["events"]["class"] == "TextLog"
    columns = bp[v["events"]["path"] + "/TextLogColumns"]["TextLogColumns:text_log_columns"]
    kinds = [TextLogColumnKind.LogLevel.value, TextLogColumnKind.Body.value]
    assert [c["kind"] for c in columns] == kinds  # no entity path
    plots = {name: d for name, d in v.items() if d["class"] == "TimeSeries"}
    assert set(plots) == {p.title for p in PLOTS}
    for p in PLOTS:
        assert re.search(r"\(.+\)", p.title), f"{p.title}: no unit"
        assert plots[p.title]["contents"] == [f"/{s.path}" for s in p.series]
        axis = bp[plots[p.title]["path"] + "/TimeAxis"]["TimeAxis:link"]
        assert axis == [LinkAxis.LinkToGlobal.value]  # one time axis for all plots
    period = bp[plots["loop period (ms)"]["path"] + "/ScalarAxis"]["ScalarAxis:range"]
    assert period[0] == pytest.approx([0.0, 2000.0 / 30])  # its own axis, in ms
    for p in PLOTS:  # every line of a plot has its own name
        names = [n for s in p.series for n in s.names]
        assert len(names) == len(set(names)) and all(names), p.title
    rates = [n for p in PLOTS if "rate" in p.title for s in p.series for n in s.names]
    assert sorted(rates) == sorted(
        f"{axis} {what}" for axis in ("roll", "pitch", "yaw") for what in ("commanded", "measured")
    )


def test_stored_camera_frames_home_table_and_terminal(saved):
    rrd, log = saved
    flight = read_log(log)
    bp = framed_blueprint(rrd)
    eye = next(c for e, c in bp.items() if e.endswith("/EyeControls3D"))
    t = flight.ticks
    home = t["position"][int(np.argmax(t["estimate_valid"] > 0))]
    obj = t["object_position"][int(np.argmax(t["object_valid"] > 0))]
    terminal = t["terminal"][0]
    from swooper_rt.config import load_config

    cfg = load_config(CONFIG_DIR / "hil.yaml")
    want_eye, want_target = camera_for(
        Framing(
            tuple(home), tuple(obj), tuple(terminal), cfg.mission.ground_height_m,
            cfg.mission.hover_height_m, tuple(cfg.telemetry.table_footprint_m),
        )
    )  # fmt: skip
    np.testing.assert_allclose(eye["EyeControls3D:position"][0], want_eye, atol=1e-5)
    np.testing.assert_allclose(eye["EyeControls3D:look_target"][0], want_target, atol=1e-5)
    assert eye["EyeControls3D:eye_up"][0] == [0.0, 0.0, 1.0]


def test_mission_timeline_starts_at_zero_and_matches_the_log(saved):
    rrd, log = saved
    flight = read_log(log)
    got = column(rrd, "/world/drone", "Transform3D:translation")
    valid = flight.ticks["estimate_valid"] > 0
    np.testing.assert_allclose([p[0] for _, p in got], flight.ticks["position"][valid], atol=1e-6)
    np.testing.assert_allclose([t for t, _ in got], flight.ticks["mission_t"][valid], atol=1e-9)
    assert flight.ticks["mission_t"][0] == 0.0


def test_replayed_log_converts_to_the_same_recording(saved, tmp_path):
    rrd, log = saved
    replayed = tmp_path / "replayed.rrd"
    assert cli_main(["replay", str(log), "--rerun-save", str(replayed)]) == 0
    assert entity_rows(replayed) == entity_rows(rrd)
    for entity, name in (
        ("/phase", "StateChange:state"),
        ("/plots/speed", "Scalars:scalars"),
        ("/world/grasp_point/label", "Points3D:labels"),
    ):
        assert column(replayed, entity, name) == column(rrd, entity, name), entity
    live, again = framed_blueprint(rrd), framed_blueprint(replayed)
    assert sorted(views(live)) == sorted(views(again))
    eye = [next(c for e, c in b.items() if e.endswith("/EyeControls3D")) for b in (live, again)]
    assert eye[0] == eye[1]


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


def test_a_flight_too_short_to_frame_still_stores_a_blueprint(tmp_path):
    cfg = fake_config(CONFIG_DIR)
    first = fly(cfg, [], until=0.1, dropouts=[(0.0, 1.0)])[:1]  # no pose yet: no home to frame
    from swooper_rt.telemetry.rerun_sink import open_stream

    rrd = tmp_path / "short.rrd"
    sink = RerunSink(open_stream(save=str(rrd)), cfg, queue_size=64)
    sink(first[0])
    sink.close()
    stored = stored_blueprints(rrd)
    assert len(stored) == 1 and "/time_panel" in stored[0]
    assert not any(e.endswith("/EyeControls3D") for e in stored[0])  # rerun's own camera
