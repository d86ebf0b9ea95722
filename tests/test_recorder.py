"""Flight recorder: every tick to disk, numpy-readable, crash-safe under kill -9, never blocking."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from swooper_rt.app import build_runtime, choose_pilot
from swooper_rt.clock import SimClock
from swooper_rt.control.phases import Phase
from swooper_rt.hil.pointmass import PointMassPlant
from swooper_rt.telemetry.recorder import FlightRecorder, LogError, read_log
from swooper_rt.telemetry.snapshot import FIELDS, INDEX, ROW_WIDTH, TickSnapshot
from swooper_rt.telemetry.worker import BackgroundSink
from tests.conftest import CONFIG_DIR, ROOT
from tests.test_loop_integration import fake_config


def fly(cfg, sinks, until: float = 25.0, dropouts=()):
    """A lockstep point-mass mission (mocap silent over ``dropouts``, (start, end) s);
    returns the TickResults the loop produced."""
    plant = PointMassPlant(cfg, hover_throttle=0.3, dropouts=dropouts)
    plant.object_position = np.array([0.9, 0.05, 0.65])
    results: list = []
    rt = build_runtime(
        cfg, SimClock(), plant, pilot=choose_pilot(cfg, "classical"), auto=True,
        sinks=[*sinks, results.append],
    )  # fmt: skip

    async def main() -> None:
        await rt.start()
        await rt.run(stop_when=lambda r: r.t >= until or (r.phase == Phase.DISARMED and r.t > 1))

    asyncio.run(main())
    return results


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    cfg = fake_config(CONFIG_DIR)
    path = tmp_path_factory.mktemp("rec") / "flight"
    rec = FlightRecorder.open_dir(path, cfg, controller="classical")  # what fly() flies
    results = fly(cfg, [rec])
    rec.close()
    return path, results, rec


def test_every_tick_is_recorded_with_its_inputs(recorded):
    path, results, rec = recorded
    log = read_log(path)
    assert len(log) == len(results) == rec.counters.offered and rec.counters.dropped == 0
    np.testing.assert_array_equal(log.ticks["tick"], np.arange(len(results)))
    np.testing.assert_array_equal(log.ticks["t"], [r.t for r in results])
    np.testing.assert_array_equal(
        log.ticks["observation"], np.stack([r.observation for r in results])
    )
    np.testing.assert_array_equal(log.ticks["action"], np.stack([r.action for r in results]))
    np.testing.assert_array_equal(
        log.ticks["position"], np.stack([r.estimate.position for r in results])
    )
    np.testing.assert_array_equal(log.ticks["throttle"], [r.throttle for r in results])
    np.testing.assert_array_equal(log.ticks["level"], [int(r.level) for r in results])
    assert list(log.ticks["phase"]) == [r.phase.value for r in results]
    assert list(log.ticks["pilot"]) == [r.pilot for r in results]
    nch = len(results[0].channels)
    np.testing.assert_array_equal(log.ticks["channels"][:, :nch], [r.channels for r in results])
    mocap = [(i, s) for i, r in enumerate(results) for s in r.mocap]
    imu = [(i, s) for i, r in enumerate(results) for s in r.imu]
    assert len(mocap) > len(results) and len(imu) > len(results)
    np.testing.assert_array_equal(log.mocap["mocap_tick"], [i for i, _ in mocap])
    np.testing.assert_array_equal(log.mocap["mocap_t"], [s.t for _, s in mocap])
    np.testing.assert_array_equal(log.mocap["mocap_position"], [s.position for _, s in mocap])
    assert list(log.mocap["mocap_body"]) == [s.body for _, s in mocap]
    np.testing.assert_array_equal(log.imu["imu_gyro"], [s.gyro for _, s in imu])
    events = [e for r in results for e in r.events]
    assert list(log.text["event_text"]) == events and events
    assert log.complete and log.summary["ticks_written"] == len(results)
    np.testing.assert_array_equal(log.ticks["period_s"][1:], [r.period_s for r in results[1:]])


def test_meta_holds_config_and_versions(recorded):
    path, _, _ = recorded
    meta = json.loads((path / "meta.json").read_text())
    assert meta["format"] == "swooper-flight-log" and meta["numpy"] == np.__version__
    assert meta["config"]["control"]["rate_hz"] == 30.0
    assert meta["config"]["ote"]["hover_throttle"] == 0.3
    assert meta["fields"] == [[n, w] for n, w in FIELDS]
    assert meta["policy"] is None and meta["controller"] == "classical"


def test_chunks_are_plain_numpy_archives(recorded):
    path, results, _ = recorded
    chunks = sorted(path.glob("chunk-*.npz"))
    assert chunks
    with np.load(chunks[0], allow_pickle=False) as z:
        assert z["observation"].shape[1] == 17 and z["t"][0] == results[0].t
    rows = read_log(path).rows()
    assert rows.shape == (len(results), ROW_WIDTH)
    np.testing.assert_array_equal(
        rows[:, INDEX["desired_position"]][-1], results[-1].desired_position
    )


def test_existing_log_is_not_overwritten(recorded):
    path, _, _ = recorded
    with pytest.raises(LogError, match="already holds a flight log"):
        FlightRecorder.open_dir(path, fake_config(CONFIG_DIR))


def test_unreadable_chunk_is_skipped_and_reported(tmp_path):
    cfg = fake_config(CONFIG_DIR)
    rec = FlightRecorder.open_dir(tmp_path / "f", cfg)
    fly(cfg, [rec], until=3.0)
    rec.close()
    n = len(read_log(tmp_path / "f"))
    (tmp_path / "f" / "chunk-999999.npz").write_bytes(b"PK\x03\x04 truncated")
    log = read_log(tmp_path / "f")
    assert len(log) == n and len(log.bad_chunks) == 1 and "chunk-999999" in log.bad_chunks[0]


def test_not_a_log_is_a_clear_error(tmp_path):
    with pytest.raises(LogError, match="not a flight log"):
        read_log(tmp_path)


class _Stuck(BackgroundSink):
    """A sink whose writer thread is stuck until released."""

    def __init__(self, size: int) -> None:
        self.release = threading.Event()
        super().__init__(size)

    def consume(self, snap: TickSnapshot) -> None:
        self.release.wait()


def test_full_queue_drops_and_counts_and_the_ticks_are_unchanged():
    cfg = fake_config(CONFIG_DIR)
    stuck = _Stuck(4)
    with_sink = fly(cfg, [stuck], until=6.0)
    without = fly(cfg, [], until=6.0)
    c = stuck.counters
    assert c.offered == len(with_sink) and c.queued + c.dropped == c.offered
    assert c.queued <= 5 and c.dropped >= len(with_sink) - 5
    assert [r.channels for r in with_sink] == [r.channels for r in without]
    assert [r.t for r in with_sink] == [r.t for r in without]
    stuck.release.set()
    stuck.close()
    assert stuck.counters.consumed == c.queued


REALTIME_RECORDER = """
import asyncio, sys
from swooper_rt.telemetry.recorder import FlightRecorder
from tests.conftest import CONFIG_DIR
from tests.test_ground_wiring import ground_runtime

rt, _ = ground_runtime(CONFIG_DIR)
rt.loop.sinks.append(FlightRecorder.open_dir(sys.argv[1], rt.cfg))
rt.core.set_autopilot(True)


async def main():
    await rt.start()
    await rt.run()

asyncio.run(main())
"""


def test_kill_9_loses_at_most_the_last_second(tmp_path):
    """A realtime 30 Hz fake-driver daemon with the recorder, killed mid-flight."""
    log_dir = tmp_path / "flight"
    script = tmp_path / "fly.py"
    script.write_text(REALTIME_RECORDER)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, str(script), str(log_dir)], cwd=ROOT, env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not list(log_dir.glob("chunk-*.npz")):
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "no chunk written"
            time.sleep(0.05)
        time.sleep(3.0)
        assert proc.poll() is None
        killed_at = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    log = read_log(log_dir)
    assert not log.complete and log.bad_chunks == []
    assert len(log) > 60
    np.testing.assert_array_equal(log.ticks["tick"], np.arange(len(log)))
    assert set(log.ticks["phase"]) - {"IDLE", "ARMED"}, "killed while flying"
    # the realtime loop ticks on the event loop's clock, time.monotonic(): the same clock as here
    assert log.ticks["t"][-1] >= killed_at - 1.0
