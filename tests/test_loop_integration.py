"""The whole loop in lockstep on the point-mass plant: timing, phase sequence, failsafe ladder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swooper_rt.config import Config, load_config
from swooper_rt.control.phases import Phase
from swooper_rt.control.safety import Level
from tests.pointmass import fly_until, point_mass_runtime


def fake_config(config_dir) -> Config:
    cfg = load_config(config_dir / "hil.yaml")
    return dataclasses.replace(
        cfg,
        ote=dataclasses.replace(cfg.ote, hover_throttle=0.3),
    )


def run_mission(cfg: Config, dropouts=(), until: float = 25.0, hover_throttle: float = 0.3):
    rt, clock, plant = point_mass_runtime(cfg, dropouts, hover_throttle)
    results = []
    rt.loop.sinks.append(results.append)
    disarmed_at: list[float] = []

    def done(r) -> bool:
        """Past ``until``, or 0.1 s after disarming (the FC link resends RC at its rate)."""
        if r.phase == Phase.DISARMED and r.t > 1.0 and not disarmed_at:
            disarmed_at.append(r.t)
        return r.t >= until or bool(disarmed_at and r.t >= disarmed_at[0] + 0.1)

    fly_until(rt, clock, done)
    return rt, results, plant


def phases(results) -> list[Phase]:
    seq: list[Phase] = []
    for r in results:
        if not seq or seq[-1] != r.phase:
            seq.append(r.phase)
    return seq


@pytest.fixture(scope="module")
def nominal(request):
    from tests.conftest import CONFIG_DIR

    return run_mission(fake_config(CONFIG_DIR))


def test_tick_timing_is_exact_in_lockstep(nominal) -> None:
    rt, results, _ = nominal
    ts = np.array([r.t for r in results])
    periods = np.diff(ts)
    np.testing.assert_allclose(periods, 1 / 30, atol=1e-9)
    assert rt.loop.stats.missed_deadlines == 0
    assert rt.loop.stats.step_errors == 0
    # absolute deadlines: tick k at exactly k / 30 s
    np.testing.assert_allclose(ts, ts[0] + np.arange(len(ts)) / 30, atol=1e-9)


def test_phase_sequence_and_grasp(nominal) -> None:
    rt, results, plant = nominal
    seq = phases(results)
    assert seq == [
        Phase.IDLE, Phase.ARMED, Phase.TAKEOFF, Phase.HOVER, Phase.APPROACH, Phase.GRASP,
        Phase.LIFT,
        Phase.TERMINAL, Phase.LAND, Phase.DISARMED,
    ], seq  # fmt: skip
    assert rt.core.mission.grasped and rt.core.mission.lift_done
    pilots = {r.pilot for r in results if r.phase in (Phase.APPROACH, Phase.LIFT)}
    assert pilots == {"classical"}
    assert {r.pilot for r in results if r.phase == Phase.HOVER} == {"fallback"}
    assert all(r.level == Level.NOMINAL for r in results)
    # the RC channels were decoded by the plant's FC: disarmed at the end
    assert results[-1].armed is False and plant.armed is False


def test_mocap_dropout_climbs_the_ladder(config_dir) -> None:
    cfg = fake_config(config_dir)
    # permanent dropout starting during the hover
    _, results, plant = run_mission(cfg, dropouts=[(4.0, 1e9)], until=20.0)
    levels = [r.level for r in results]
    assert Level.BLIND_DESCENT in levels
    first_blind = next(r for r in results if r.level == Level.BLIND_DESCENT)
    assert (
        4.0 + cfg.safety.mocap_lost_s - 0.05 <= first_blind.t <= 4.0 + cfg.safety.mocap_lost_s + 0.1
    )
    assert {r.pilot for r in results if r.level == Level.BLIND_DESCENT} <= {"blind", "off"}
    # it descends and ends disarmed on the ground, without hitting hard
    assert results[-1].armed is False
    assert plant.p[2] < 0.05


def test_short_dropout_recovers(config_dir) -> None:
    cfg = fake_config(config_dir)
    rt, results, _ = run_mission(cfg, dropouts=[(3.5, 3.62)])
    assert max(r.level for r in results) <= Level.NOMINAL + 0
    assert rt.core.mission.lift_done


def test_step_exception_is_contained(config_dir) -> None:
    cfg = fake_config(config_dir)
    rt, _, _ = point_mass_runtime(cfg)

    class Exploding:
        """The core, except that its step raises."""

        def __init__(self, core) -> None:
            self._core = core

        def step(self, *a, **k):
            raise RuntimeError("injected")

        def __getattr__(self, name: str):
            return getattr(self._core, name)

    rt.loop.core = Exploding(rt.core)  # type: ignore[assignment]
    out = rt.loop.tick(0.0)
    assert out is None and rt.loop.stats.step_errors == 1
    # the FC still got a complete, disarmed channel set
    assert len(rt.fc.channels) == cfg.drivers.fc.n_channels
    assert rt.fc.channels[cfg.drivers.fc.arm_channel] == cfg.drivers.fc.disarm_us


def test_a_failing_sink_or_driver_output_is_counted_and_reported(config_dir) -> None:
    """A telemetry sink or a driver output that raises costs nothing but a count: the tick
    still returns its result, and the run's timing summary reports both counts."""
    cfg = fake_config(config_dir)
    rt, _, _ = point_mass_runtime(cfg)

    def broken_sink(r) -> None:
        raise ValueError("injected sink failure")

    rt.loop.sinks.append(broken_sink)
    assert rt.loop.tick(0.0) is not None
    set_rc = rt.fc.set_rc

    def failing_set_rc(channels) -> None:
        raise OSError("injected write failure")

    rt.fc.set_rc = failing_set_rc  # type: ignore[method-assign]
    assert rt.loop.tick(1 / 30) is not None
    rt.fc.set_rc = set_rc  # type: ignore[method-assign]
    summary = rt.loop.stats.summary()
    assert summary["sink_errors"] == 2 and summary["driver_errors"] == 1
    assert summary["ticks"] == 2 and summary["step_errors"] == 0
