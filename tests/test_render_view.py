"""Pictures of the view (tools/render_view.py, swooper_rt/telemetry/render.py): where rerun's
headless viewer can run (a GPU, or Mesa's software Vulkan), a saved flight renders to
non-empty pictures that change with the chosen mission time, and a live realtime HIL
stream shows the same zeroed timeline as its flight log. Skipped, with the viewer's own
reason, where it cannot start."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest
from PIL import Image

from swooper_rt.telemetry.render import (
    ViewerUnavailable,
    headless_viewer,
    main,
    moment_times,
    phase_spans,
)
from swooper_rt.telemetry.rerun_sink import RerunSink, open_stream
from swooper_rt.telemetry.view import TIMELINE
from tests.conftest import CONFIG_DIR
from tests.test_loop_integration import fake_config
from tests.test_recorder import fly

SIZE = (1000, 700)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A lockstep fake-driver mission (take-off to landing) saved as a rerun recording."""
    cfg = fake_config(CONFIG_DIR)
    rrd = tmp_path_factory.mktemp("render") / "flight.rrd"
    sink = RerunSink(open_stream(save=str(rrd)), cfg, queue_size=100000)
    fly(cfg, [sink])
    sink.close()
    return rrd


def test_moments_are_read_from_the_recorded_phases(recording):
    spans = phase_spans(recording)
    phases = [p for p, _, _ in spans]
    assert phases[:4] == ["IDLE", "ARMED", "TAKEOFF", "HOVER"] and "GRASP" in phases
    approach, grasp, end = moment_times(spans, ["approach", "grasp", "end"])
    a0, a1 = next((a, b) for p, a, b in spans if p == "APPROACH")
    assert a0 < approach < a1 < grasp < end == spans[-1][2]
    assert moment_times(spans, ["7.25"]) == [7.25]
    with pytest.raises(ValueError, match="lunch"):
        moment_times(spans, ["lunch"])


def test_a_bad_moment_is_a_usage_error_before_any_viewer(recording, tmp_path, capsys):
    assert main([str(recording), "--at", "lunch", "--out", str(tmp_path)]) == 2
    assert "lunch" in capsys.readouterr().err and not list(tmp_path.iterdir())


def test_rendered_pictures_are_not_empty_and_follow_the_time(recording, tmp_path, capsys):
    argv = [str(recording), "--at", "approach", "--at", "end", "--out", str(tmp_path)]
    code = main([*argv, "--size", "1000x700", "--notices-s", "0"])
    err = capsys.readouterr().err
    if code == 3:  # the viewer cannot run on this machine (no graphics adapter)
        pytest.skip(f"no headless rerun viewer here: {err.strip()}")
    assert code == 0, err
    pictures = []
    for name in ("approach", "end"):
        with Image.open(tmp_path / f"view-{name}.png") as im:
            assert im.size == SIZE and im.mode == "P"  # a 256-colour palette
            a = np.asarray(im.convert("L"), dtype=float)
        assert a.std() > 20  # a view, not a blank or black window
        pictures.append(a)
    # the scene (left half, above the events) moved with the time cursor
    left = (slice(40, 400), slice(0, SIZE[0] // 2))
    assert np.mean(np.abs(pictures[0][left] - pictures[1][left])) > 1.0


def test_live_realtime_view_and_the_flight_log_show_the_same_timeline(tmp_path):
    pytest.importorskip("pybullet")
    import swooper_rt.hil.runner as runner
    from swooper_rt.cli import telemetry_sinks
    from swooper_rt.config import default_config_path, load_config
    from swooper_rt.hil.scenario import find_scenario, load_scenario
    from swooper_rt.telemetry.recorder import read_log

    cfg = load_config(default_config_path(True))
    cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, max_mission_s=2.0))
    try:
        viewer = headless_viewer(None, SIZE)
        client = viewer.__enter__()
    except ViewerUnavailable as exc:
        pytest.skip(f"no headless rerun viewer here: {exc}")
    try:
        args = argparse.Namespace(
            realtime=True, controller="classical", policy=None, rerun=False,
            rerun_connect=client.url, rerun_save=None, log=str(tmp_path / "log"),
        )  # fmt: skip
        sinks = telemetry_sinks(args, cfg)
        try:
            runner.run_mission(
                cfg, load_scenario(find_scenario("default")), 0, "classical", realtime=True,
                sinks=sinks,
            )  # fmt: skip
        finally:
            for s in sinks:
                s.close()
        state = client.get_state()
    finally:
        viewer.__exit__(None, None, None)
    mission = [t for r in state.recordings for t in r.timelines if t.name == TIMELINE]
    assert len(mission) == 1
    ticks = read_log(tmp_path / "log").ticks
    assert mission[0].start == 0
    assert mission[0].end == pytest.approx(ticks["mission_t"][-1] * 1e9, abs=1e3)
