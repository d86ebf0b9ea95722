"""Simulated sensors and twin drivers: IMU, mocap rate, latency, noise, dropouts, determinism."""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

pytest.importorskip("pybullet")

from swooper_rt.betaflight.rc import RcEncoder
from swooper_rt.clock import SimClock
from swooper_rt.config import CONFIG_DIR, Config, RateProfileConfig, load_config
from swooper_rt.drivers.base import FlightController, Gripper, MocapSource
from swooper_rt.drivers.plant import PlantFlightController, PlantGripper, PlantMocap
from swooper_rt.frames import GRAVITY
from swooper_rt.hil.scenario import DropoutWindow, Scenario, find_scenario, load_scenario
from swooper_rt.hil.scripted import ScriptedPilot
from swooper_rt.hil.twin import Twin
from swooper_rt.rotations import quat_to_rotmat
from swooper_rt.samples import Inbox

pytestmark = pytest.mark.hil


def config(**hil) -> Config:
    cfg = load_config(CONFIG_DIR / "hil.yaml")
    return dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, **hil))


def scenario(**perturbations) -> Scenario:
    sc = load_scenario(find_scenario("default"))
    pert = dataclasses.replace(sc.spec.perturbations, **perturbations)
    return Scenario(dataclasses.replace(sc.spec, perturbations=pert), sc.obj, sc.source)


def test_imu_reads_plus_g_on_the_ground_and_in_hover() -> None:
    twin = Twin(config(imu_accel_noise=0.0, imu_accel_bias=0.0), scenario(), seed=1)
    twin.step_to(0.5)
    _, acc = twin.imu_sample()
    assert acc == pytest.approx([0.0, 0.0, GRAVITY], abs=0.05)
    pilot = ScriptedPilot(twin)
    pilot.start_in_hover((0.0, -2.0, 2.0))
    pilot.run(0.5)
    _, acc = twin.imu_sample()
    assert acc == pytest.approx([0.0, 0.0, GRAVITY], abs=0.05)
    twin.close()


def test_imu_reads_zero_in_free_fall_and_gyro_is_body_frame() -> None:
    twin = Twin(config(imu_accel_noise=0.0, imu_accel_bias=0.0, imu_gyro_noise=0.0,
                       imu_gyro_bias=0.0), scenario(), seed=1)  # fmt: skip
    twin.place_drone((0.0, -2.0, 4.0), yaw=1.0)
    twin.step_to(twin.physics_time + 0.2)
    twin.imu_sample()  # a sample is the mean since the previous one: read over one step
    twin.step_to(twin.physics_time + twin.dt)
    gyro, acc = twin.imu_sample()
    # only linear drag acts: |specific force| = c v / m along -v in the body frame
    drag = twin.airframe.drag_n_per_mps[2] * abs(twin.truth().velocity[2]) / twin.airframe.mass_kg
    assert acc == pytest.approx([0.0, 0.0, drag], abs=0.02)
    assert gyro == pytest.approx(np.zeros(3), abs=1e-6)
    twin.close()


def test_an_imu_sample_is_the_mean_since_the_previous_one() -> None:
    """The velocity change and the rotation between two samples are what the physics did:
    integrating the samples gives them back (a touchdown's one-step stop included)."""
    twin = Twin(config(imu_accel_noise=0.0, imu_accel_bias=0.0, imu_gyro_noise=0.0,
                       imu_gyro_bias=0.0), scenario(), seed=1)  # fmt: skip
    twin.place_drone((0.0, 0.0, 0.4), yaw=0.3)
    twin.imu_sample()
    t0, v0 = twin.physics_time, twin.truth().velocity
    twin.step_to(t0 + 0.5)  # falls onto the ground and stops there
    _, acc = twin.imu_sample()
    dt = twin.physics_time - t0
    rot = quat_to_rotmat(twin.truth().quaternion)
    felt = rot @ np.asarray(acc) - [0.0, 0.0, GRAVITY]
    np.testing.assert_allclose(felt * dt, twin.truth().velocity - v0, atol=1e-6)
    twin.close()


def test_imu_noise_and_bias_statistics() -> None:
    twin = Twin(config(imu_gyro_noise=0.02, imu_gyro_bias=0.0, imu_accel_noise=0.3,
                       imu_accel_bias=0.0), scenario(), seed=5)  # fmt: skip
    twin.step_to(0.2)
    gy, ac = zip(*(twin.imu_sample() for _ in range(4000)), strict=True)
    assert np.std(np.array(gy), axis=0) == pytest.approx([0.02] * 3, rel=0.06)
    assert np.std(np.array(ac), axis=0) == pytest.approx([0.3] * 3, rel=0.06)
    assert np.mean(np.array(ac), axis=0) == pytest.approx([0, 0, GRAVITY], abs=0.03)
    biased = Twin(config(imu_gyro_noise=0.0, imu_gyro_bias=0.05), scenario(), seed=5)
    a, _ = biased.imu_sample()
    b, _ = biased.imu_sample()
    assert np.all(a == b) and np.linalg.norm(a) > 0.0
    twin.close()
    biased.close()


def test_mocap_noise_statistics_on_the_resting_object() -> None:
    twin = Twin(config(mocap_noise_m=0.002), scenario(), seed=2)
    twin.step_to(0.5)
    truth = twin.truth().object_position
    pos = np.array([twin.mocap_sample("object", 70)[1] for _ in range(3000)])
    assert np.mean(pos, axis=0) == pytest.approx(truth, abs=2e-4)
    assert np.std(pos, axis=0) == pytest.approx([0.002] * 3, rel=0.06)
    twin.close()


def run_lockstep(twin: Twin, cfg: Config, seconds: float, pilot=None) -> tuple[Inbox, dict]:
    """Run the twin drivers on a SimClock from the twin's start time for ``seconds``,
    collecting everything delivered."""
    clock = SimClock(start=twin.start_time)
    clock.add_advance_hook(lambda t0, t1: twin.step_to(t1))
    inbox = Inbox(limit=100000)
    mocap, fc, grip = (
        PlantMocap(twin, cfg),
        PlantFlightController(twin, cfg),
        PlantGripper(twin, cfg),
    )
    collected: dict = {"mocap": [], "imu": [], "status": [], "widths": []}

    async def control() -> None:
        with clock.participant():
            k = 0
            while True:
                await clock.sleep_until(twin.start_time + k / 30.0)
                m, i, s = inbox.drain()
                collected["mocap"] += m
                collected["imu"] += i
                if s is not None:
                    collected["status"].append(s)
                if pilot is not None:
                    pilot(clock.now(), fc, grip)
                collected["widths"].append((clock.now(), grip.width))
                k += 1

    async def main() -> dict:
        info = await fc.start()
        await mocap.start()
        tasks = [
            asyncio.create_task(c)
            for c in (mocap.run(inbox, clock), fc.run(inbox, clock), control())
        ]
        await clock.run(until=twin.start_time + seconds)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await mocap.close()
        await fc.close()
        return {"info": info, "mocap_stats": mocap.stats, "fc_stats": fc.stats}

    collected.update(asyncio.run(main()))
    return inbox, collected


def test_drivers_satisfy_the_protocols() -> None:
    cfg = config()
    twin = Twin(cfg, scenario(), seed=0)
    assert isinstance(PlantMocap(twin, cfg), MocapSource)
    assert isinstance(PlantFlightController(twin, cfg), FlightController)
    assert isinstance(PlantGripper(twin, cfg), Gripper)
    twin.close()


def test_mocap_rate_and_latency_on_a_simclock() -> None:
    cfg = config(mocap_latency_s=0.02)
    cfg = dataclasses.replace(
        cfg,
        drivers=dataclasses.replace(
            cfg.drivers, mocap=dataclasses.replace(cfg.drivers.mocap, latency_s=0.005)
        ),
    )
    twin = Twin(cfg, scenario(), seed=0)
    _, got = run_lockstep(twin, cfg, 2.0)
    for body in (cfg.drivers.mocap.drone_body, cfg.drivers.mocap.object_body):
        samples = [s for s in got["mocap"] if s.body == body]
        t_src = np.array([s.t_source for s in samples])
        assert np.diff(t_src) == pytest.approx(np.full(len(t_src) - 1, 1 / 150))
        assert len(samples) == pytest.approx(150 * 2.0, abs=6)
        assert [s.t - s.t_source for s in samples] == pytest.approx([0.015] * len(samples))
    twin.close()


def test_mocap_dropout_silences_only_the_named_body() -> None:
    cfg = config()
    twin = Twin(cfg, scenario(mocap_dropouts=[DropoutWindow("drone", 0.5, 0.8)]), seed=0)
    _, got = run_lockstep(twin, cfg, 1.2)
    drone = [s.t_source for s in got["mocap"] if s.body == cfg.drivers.mocap.drone_body]
    obj = [s.t_source for s in got["mocap"] if s.body == cfg.drivers.mocap.object_body]
    assert not any(0.5 <= t < 0.8 for t in drone)
    assert any(0.5 <= t < 0.8 for t in obj)
    assert got["mocap_stats"]["dropped_dropout"] == pytest.approx(0.3 * 150, abs=2)
    twin.close()


def test_fc_driver_arms_flies_and_reports_on_a_simclock() -> None:
    cfg = config()
    twin = Twin(cfg, scenario(), seed=0)
    enc = RcEncoder(cfg.rates, cfg.drivers.fc)
    h = twin.hover_throttle()

    def pilot(t: float, fc: PlantFlightController, grip: PlantGripper) -> None:
        armed = t >= 0.2
        fc.set_rc(enc.encode(h + 0.1 if t >= 0.5 else 0.0, np.zeros(3), armed))
        grip.command(-1.0 if t >= 1.0 else 1.0, t)

    _, got = run_lockstep(twin, cfg, 1.5, pilot)
    assert got["info"]["variant"] == "BTFL"
    assert RateProfileConfig(**got["info"]["rate_profile"]) == cfg.rates
    imu_t = np.array([s.t for s in got["imu"]])
    assert np.diff(imu_t) == pytest.approx(np.full(len(imu_t) - 1, 1 / cfg.drivers.fc.imu_rate_hz))
    assert [s.armed for s in got["status"]][:1] == [False] and got["status"][-1].armed
    assert got["fc_stats"]["rc_frames"] == pytest.approx(1.5 * cfg.drivers.fc.rc_rate_hz, abs=2)
    assert twin.truth().position[2] > twin.airframe.skid_depth_m + 0.1
    closing = [w for t, w in got["widths"] if 1.0 < t < 1.1]
    assert closing and all(-1.0 < w < 1.0 for w in closing)
    assert got["widths"][-1][1] == -1.0
    twin.close()


def trace(seed: int) -> list:
    cfg = config()
    twin = Twin(cfg, scenario(), seed=seed)
    pilot = ScriptedPilot(twin)
    pilot.arm()
    h = twin.hover_throttle()
    out = []
    for k in range(60):
        pilot.send(h + 0.05, (0.2 * np.sin(k / 5), 0.0, 0.1))
        pilot.run(1 / 30)
        out.append((twin.truth().position.tolist(), *(a.tolist() for a in twin.imu_sample())))
        out.append(twin.mocap_sample("drone", k)[1].tolist())
    twin.close()
    return out


def test_same_seed_same_run_other_seed_other_noise() -> None:
    a, b, c = trace(11), trace(11), trace(12)
    assert a == b
    assert a != c


def test_twin_runs_on_a_clock_that_does_not_start_at_zero() -> None:
    cfg = config(mocap_latency_s=0.01)
    start = 1234.5
    sc = scenario(mocap_dropouts=[DropoutWindow("object", 0.2, 0.4)])
    twin = Twin(cfg, sc, seed=0, start_time=start)
    enc = RcEncoder(cfg.rates, cfg.drivers.fc)

    def pilot(t: float, fc: PlantFlightController, grip: PlantGripper) -> None:
        fc.set_rc(enc.encode(twin.hover_throttle() + 0.1 if t > start + 0.2 else 0.0,
                             np.zeros(3), t > start + 0.1))  # fmt: skip

    _, got = run_lockstep(twin, cfg, 1.0, pilot)
    t_src = [s.t_source for s in got["mocap"] if s.body == cfg.drivers.mocap.drone_body]
    assert t_src[0] == pytest.approx(start) and t_src[-1] <= start + 1.0
    obj = [s.t_source - start for s in got["mocap"] if s.body == cfg.drivers.mocap.object_body]
    assert not any(0.2 <= t < 0.4 for t in obj)
    assert got["imu"][0].t == pytest.approx(start)
    assert twin.physics_time == pytest.approx(start + 1.0, abs=twin.dt)
    takeoff = [e.t for e in twin.events if e.kind == "takeoff"]
    assert takeoff and start + 0.2 < takeoff[0] < start + 1.0
    twin.close()


def test_realtime_wallclock_with_rebase_delivers_and_flies() -> None:
    """A short realtime run: drivers on a WallClock, physics stepped by a task."""
    from swooper_rt.clock import WallClock

    cfg = config()
    twin = Twin(cfg, scenario(), seed=0)
    enc = RcEncoder(cfg.rates, cfg.drivers.fc)
    mocap, fc = PlantMocap(twin, cfg), PlantFlightController(twin, cfg)
    inbox = Inbox(limit=100000)

    async def main() -> None:
        clock = WallClock()
        twin.rebase(clock.now())
        t0 = twin.start_time

        async def physics() -> None:
            while True:
                await clock.sleep(twin.dt)
                twin.step_to(clock.now())

        async def control() -> None:
            while True:
                t = clock.now() - t0
                fc.set_rc(enc.encode(0.0, np.zeros(3), t > 0.05))
                await clock.sleep(1 / 30)

        tasks = [
            asyncio.create_task(c)
            for c in (physics(), mocap.run(inbox, clock), fc.run(inbox, clock), control())
        ]
        await asyncio.sleep(0.3)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(main())
    m, imu, status = inbox.drain()
    assert m and imu and status is not None and status.armed
    assert all(s.t_source >= twin.start_time for s in m)
    assert twin.physics_time > twin.start_time + 0.2
    twin.close()
