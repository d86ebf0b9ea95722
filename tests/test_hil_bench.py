"""Benchmarks of the twin (pytest-benchmark): figures for docs/hil.md, no assertions on time.

Run: ``python -m pytest tests/test_hil_bench.py --benchmark-only``.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")
pytest.importorskip("pytest_benchmark")

from swooper_rt.config import CONFIG_DIR, load_config
from swooper_rt.hil.scenario import find_scenario, load_scenario
from swooper_rt.hil.scripted import ScriptedPilot
from swooper_rt.hil.twin import Twin

pytestmark = pytest.mark.hil

STEPS = 2400


def flying_twin(near_object: bool) -> tuple[Twin, ScriptedPilot]:
    cfg = load_config(CONFIG_DIR / "hil.yaml")
    twin = Twin(cfg, load_scenario(find_scenario("default")), seed=0)
    pilot = ScriptedPilot(twin)
    obj = np.array(twin.layout.object_position)
    start = obj + np.array([0.0, 0.0, 0.16]) if near_object else np.array([0.0, -2.0, 1.5])
    pilot.start_in_hover(start)
    return twin, pilot


@pytest.mark.parametrize("near_object", [False, True], ids=["free_air", "at_object"])
def test_bench_2400_physics_steps_with_fc_and_sensors(benchmark, near_object: bool) -> None:
    """10 s of flight as a mission loads the twin: 30 Hz RC, 150 Hz mocap of both bodies,
    150 Hz IMU polls."""

    def setup():
        twin, pilot = flying_twin(near_object)
        return (twin, pilot), {}

    def fly(twin: Twin, pilot: ScriptedPilot) -> None:
        h = twin.hover_throttle()
        t0 = twin.t
        for k in range(300):
            pilot.send(h, (0.0, 0.0, 0.0))
            twin.step_to(t0 + (k + 1) / 30.0)
            for j in range(5):
                twin.mocap_sample("drone", 5 * k + j)
                twin.mocap_sample("object", 5 * k + j)
                twin.imu_sample()
        twin.close()

    benchmark.pedantic(fly, setup=setup, rounds=3, iterations=1)
    benchmark.extra_info["physics_steps"] = STEPS


def test_bench_bare_physics_steps(benchmark) -> None:
    """The twin's step alone (FC model + pybullet + state reads), 2400 steps."""

    def setup():
        twin, pilot = flying_twin(False)
        pilot.send(twin.hover_throttle())
        return (twin,), {}

    def run(twin: Twin) -> None:
        twin.step_to(twin.t + STEPS * twin.dt)
        twin.close()

    benchmark.pedantic(run, setup=setup, rounds=3, iterations=1)
    benchmark.extra_info["physics_steps"] = STEPS
