"""A stop (SIGTERM, SIGINT) never drops the drone: it lands first, then the run ends.

The in-process cases send a real signal to this process during a lockstep twin mission
(the handlers are the runtime's own); the subprocess cases signal a real
``swooper-rt --hil --realtime`` / ``--hil --wire`` process from the outside, as systemd
and a Ctrl-C do, and read its JSON result and flight log.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

from swooper_rt.config import load_config
from swooper_rt.control.core import TickResult
from swooper_rt.control.phases import Phase
from swooper_rt.hil.runner import run_mission
from swooper_rt.hil.scenario import find_scenario, load_scenario
from swooper_rt.stopping import SETTLE_S, StopControl, StopState

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.hil


# ----------------------------------------------------------------------------- pure


def _tick(phase: Phase, armed: bool, t: float) -> TickResult:
    class R:
        pass

    r = R()
    r.phase, r.armed, r.t = phase, armed, t
    return r  # type: ignore[return-value]


def test_stop_on_the_ground_is_immediate() -> None:
    asked: list[str] = []
    stop = StopControl(lambda t, why: asked.append(why) or False, lambda: 1.0, 20.0)
    assert not stop.done(_tick(Phase.IDLE, False, 0.9))
    stop.request("SIGTERM")
    assert asked == ["stop requested (SIGTERM)"]
    assert stop.state is StopState.NOW and stop.done(_tick(Phase.IDLE, False, 1.0))


def test_stop_in_the_air_waits_for_disarm_then_times_out_or_a_second_signal() -> None:
    stop = StopControl(lambda t, why: True, lambda: 10.0, 5.0)
    stop.request("SIGINT")
    assert stop.state is StopState.LANDING and stop.reason == "SIGINT"
    assert not stop.done(_tick(Phase.LAND, True, 12.0))
    assert not stop.done(_tick(Phase.DISARMED, False, 13.0))
    assert stop.done(_tick(Phase.DISARMED, False, 13.0 + SETTLE_S))
    late = StopControl(lambda t, why: True, lambda: 10.0, 5.0)
    late.request("SIGTERM")
    assert not late.done(_tick(Phase.LAND, True, 14.9))
    assert late.done(_tick(Phase.LAND, True, 15.1)) and late.timed_out
    twice = StopControl(lambda t, why: True, lambda: 10.0, 5.0)
    twice.request("SIGTERM")
    twice.request("SIGTERM")
    assert twice.done(_tick(Phase.LAND, True, 10.1)) and not twice.timed_out


# ----------------------------------------------------------------------------- in-process


def _signal_at(phase: Phase, sig: signal.Signals, times: int = 1):
    """A mission setup that sends ``sig`` to this process when the mission first reaches
    ``phase`` (from the tick's sink, i.e. between ticks); ``sent`` gets the time, then
    the drone's last estimated position."""
    sent: list = []

    def setup(rt, twin) -> None:
        def sink(r: TickResult) -> None:
            if sent:
                sent[1:] = [r.estimate.position]
            if r.phase == phase and not sent:
                sent.append(r.t)
                for _ in range(times):
                    os.kill(os.getpid(), sig)

        rt.loop.sinks = [*rt.loop.sinks, sink]

    return setup, sent


@pytest.mark.parametrize(
    ("phase", "sig"),
    [
        (Phase.TAKEOFF, signal.SIGTERM),
        (Phase.HOVER, signal.SIGTERM),
        (Phase.APPROACH, signal.SIGINT),
        (Phase.GRASP, signal.SIGTERM),
        (Phase.LIFT, signal.SIGTERM),  # carrying the object next to the table
        (Phase.TERMINAL, signal.SIGINT),
    ],
)
def test_signal_in_flight_lands_clear_of_the_table(
    config_dir: Path, phase: Phase, sig: signal.Signals
) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    setup, sent = _signal_at(phase, sig)
    r = run_mission(cfg, load_scenario(find_scenario("default")), seed=0, setup=setup)
    assert sent, "the mission never reached " + phase.value
    assert r.stopped_by == sig.name and r.stopped_safely, (r.reason, r.events[-15:])
    assert r.landed and not r.crashed and r.final_phase == "DISARMED"
    if phase != Phase.TERMINAL:
        assert not r.carried_to_terminal  # it stopped the mission, it did not finish it
    assert any(f"LAND: stop requested ({sig.name})" in e for e in r.events)
    x, y, _ = sent[-1]
    assert abs(x) < 0.2 and abs(y) < 0.2  # at home (the table stands at x = 0.85 m)


def test_second_signal_stops_at_once(config_dir: Path) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    setup, sent = _signal_at(Phase.HOVER, signal.SIGTERM, times=2)
    r = run_mission(cfg, load_scenario(find_scenario("default")), seed=0, setup=setup)
    assert sent and r.stopped_by == "SIGTERM"
    assert not r.stopped_safely  # dropped to the FC's failsafe, by request
    assert r.mission_time_s < sent[0] + 0.5


def test_signal_handlers_are_removed_after_the_run(config_dir: Path) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    run_mission(cfg, load_scenario(find_scenario("default")), seed=0)
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_a_run_off_the_main_thread_still_flies(config_dir: Path) -> None:
    cfg = load_config(config_dir / "hil.yaml")
    out: list = []
    th = threading.Thread(
        target=lambda: out.append(run_mission(cfg, load_scenario(find_scenario("default"))))
    )
    th.start()
    th.join(120)
    assert out and out[0].success


def test_a_signal_while_a_hil_run_starts_ends_it_on_the_ground(config_dir: Path) -> None:
    """A stop that comes while the drivers start (before the first tick) is the run's stop,
    not the default action of the signal (a killed process, no result, no flight log)."""
    cfg = load_config(config_dir / "hil.yaml")

    def setup(rt, twin) -> None:
        start = rt.mocap.start

        async def start_then_signal() -> None:
            os.kill(os.getpid(), signal.SIGTERM)
            await asyncio.sleep(0.05)  # a start that takes time (an FC link, a relay)
            await start()

        rt.mocap.start = start_then_signal

    r = run_mission(cfg, load_scenario(find_scenario("default")), seed=0, setup=setup)
    assert r.stopped_by == "SIGTERM" and r.stopped_safely, r.reason
    assert r.final_phase == "IDLE" and not r.grasped and not r.crashed
    assert r.timing.get("ticks", 0) == 0, r.timing


# ----------------------------------------------------------------------------- subprocess


def _signal_process(args: list[str], marker: str, sigs: list[signal.Signals], tmp: Path):
    """Start ``swooper-rt`` with ``args``, send ``sigs`` (0.3 s apart) once ``marker``
    appears in its log, and return (exit code, stdout, stderr, seconds from the first
    signal to the exit)."""
    err_path = tmp / "stderr.txt"
    with err_path.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "swooper_rt.cli", "-v", *args],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        try:
            deadline = time.monotonic() + 180
            while marker not in err_path.read_text():
                assert proc.poll() is None, err_path.read_text()[-3000:]
                assert time.monotonic() < deadline, "marker never seen"
                time.sleep(0.05)
            t0 = time.monotonic()
            for i, s in enumerate(sigs):
                if i:
                    time.sleep(0.3)
                proc.send_signal(s)
            out, _ = proc.communicate(timeout=120)
            return proc.returncode, out, err_path.read_text(), time.monotonic() - t0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.mark.slow
def test_sigterm_of_realtime_hil_lands_exits_0_and_writes_the_summary(tmp_path: Path) -> None:
    log = tmp_path / "flight"
    code, out, err, dt = _signal_process(
        ["--hil", "--realtime", "--json", "--log", str(log)],
        "TAKEOFF -> HOVER",
        [signal.SIGTERM],
        tmp_path,
    )
    assert code == 0, err[-3000:]
    r = json.loads(out)
    assert r["stopped_by"] == "SIGTERM" and r["landed"] and not r["crashed"]
    assert r["final_phase"] == "DISARMED"
    assert dt < 20.0  # a hover landing takes ~3 s; well inside stop_land_timeout_s
    summary = json.loads((log / "summary.json").read_text())
    assert summary["ticks_written"] > 0 and summary["ticks_dropped"] == 0


@pytest.mark.slow
def test_sigint_of_wire_hil_lands_and_exits_0(tmp_path: Path) -> None:
    code, out, err, _ = _signal_process(
        ["--hil", "--wire", "--json"], "TAKEOFF -> HOVER", [signal.SIGINT], tmp_path
    )
    assert code == 0, err[-3000:]
    r = json.loads(out)
    assert r["stopped_by"] == "SIGINT" and r["landed"] and not r["crashed"], r["events"][-10:]


@pytest.mark.slow
def test_second_sigterm_of_realtime_hil_stops_at_once_with_the_summary(tmp_path: Path) -> None:
    log = tmp_path / "flight"
    code, out, err, dt = _signal_process(
        ["--hil", "--realtime", "--json", "--log", str(log)],
        "HOVER -> APPROACH",
        [signal.SIGTERM, signal.SIGTERM],
        tmp_path,
    )
    assert code == 1, err[-3000:]  # not landed: the mission did not end well
    assert json.loads(out)["stopped_by"] == "SIGTERM"
    assert dt < 10.0
    assert (log / "summary.json").is_file()


@pytest.mark.slow
def test_sigterm_with_curve_keys_exits_0_with_the_summary(tmp_path: Path) -> None:
    """With the deployment's link (CURVE on) a stop ends cleanly, not in EBADF from select()."""
    from swooper_rt.ground.keys import create_keypair

    keys = tmp_path / "keys"
    keys.mkdir()
    create_keypair(keys, "drone")
    create_keypair(keys, "ground")
    cfg = tmp_path / "hil_curve.yaml"
    cfg.write_text(
        f"base: {ROOT / 'config' / 'hil.yaml'}\n"
        "ground:\n  command_bind: tcp://127.0.0.1:*\n  status_bind: tcp://127.0.0.1:*\n"
        f"  server_secret_key: {keys / 'drone.key_secret'}\n"
        f"  authorized_keys: [{keys / 'ground.key'}]\n"
    )
    log = tmp_path / "flight"
    code, out, err, _ = _signal_process(
        ["--config", str(cfg), "--hil", "--ground", "--json", "--log", str(log)],
        "CURVE on",
        [signal.SIGTERM],
        tmp_path,
    )
    assert code == 0, err[-3000:]
    assert "Bad file descriptor" not in err and "Traceback" not in err
    assert json.loads(out)["stopped_by"] == "SIGTERM"
    assert (log / "summary.json").is_file()


def test_the_daemon_lands_on_sigterm_and_returns_0() -> None:
    """The daemon's own path (``app.serve``: start, ready, fly until stopped) on the plant
    drivers over the point-mass plant, wall clock, a real SIGTERM from between two ticks."""
    from swooper_rt.app import serve
    from swooper_rt.clock import WallClock, run_realtime
    from swooper_rt.hil.pointmass import point_mass_runtime
    from swooper_rt.watchdog import Watchdog
    from tests.pointmass import fake_config

    rt, plant = point_mass_runtime(fake_config(), WallClock())
    seen: list = []
    first_tick: list[float] = []
    hovered: list[bool] = []

    def sink(r: TickResult) -> None:
        first_tick[:] = first_tick or [r.t]
        # the stop comes in HOVER, or after 30 s without it (so the test cannot hang)
        if not seen and (r.phase == Phase.HOVER or r.t - first_tick[0] > 30.0):
            seen.append(r.t)
            hovered.append(r.phase == Phase.HOVER)
            os.kill(os.getpid(), signal.SIGTERM)
        seen[1:] = [r] if seen else []

    rt.loop.sinks.append(sink)
    t0 = time.monotonic()
    assert run_realtime(serve(rt, Watchdog.from_env({}))) == 0
    assert hovered == [True]
    last = seen[-1]
    assert seen and last.phase == Phase.DISARMED and not last.armed
    assert plant.p[2] < 0.05 and time.monotonic() - t0 < 30
    assert rt.stop.reason == "SIGTERM" and not rt.stop.timed_out


def test_a_sigterm_while_the_daemon_starts_stops_it_cleanly() -> None:
    """A stop during the drivers' start (the FC link can take seconds) is not a kill: the
    daemon shuts down before its first tick and returns 0 (its sinks then close)."""

    from swooper_rt.app import serve
    from swooper_rt.clock import WallClock, run_realtime
    from swooper_rt.hil.pointmass import point_mass_runtime
    from swooper_rt.watchdog import Watchdog
    from tests.pointmass import fake_config

    rt, _ = point_mass_runtime(fake_config(), WallClock())
    start = rt.fc.start

    async def slow_start():
        os.kill(os.getpid(), signal.SIGTERM)
        await asyncio.sleep(0.2)
        return await start()

    rt.fc.start = slow_start  # type: ignore[method-assign]
    assert run_realtime(serve(rt, Watchdog.from_env({}))) == 0
    assert rt.loop.last is None  # not one tick


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_sigterm_stops_an_evaluation_with_a_clear_line(tmp_path: Path, workers: int) -> None:
    """``swooper-rt eval`` is a batch job: a stop ends it (the mission in flight lands in
    this process; a pool's unstarted trials are cancelled), exit 128 + 15, one line."""
    code, _, err, dt = _signal_process(
        ["eval", "--scenarios", "table1", "--trials", "4", "--seed", "0",
         "--workers", str(workers), "--no-progress", "--out", str(tmp_path / "ev")],
        "TAKEOFF -> HOVER",
        [signal.SIGTERM],
        tmp_path,
    )  # fmt: skip
    assert code == 128 + signal.SIGTERM, err[-3000:]
    assert "eval: stopped by SIGTERM after" in err and "of 20 missions" in err
    assert "Traceback" not in err
    assert not list((tmp_path / "ev").iterdir())  # nothing half-written
    assert dt < 30.0
