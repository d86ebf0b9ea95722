"""The twin's flight physics against hand-computed cases (pybullet, lockstep, no runtime)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("pybullet")

from swooper_rt.config import CONFIG_DIR, Config, load_config
from swooper_rt.frames import GRAVITY
from swooper_rt.hil.airframe import MOTOR_SPIN_YAW
from swooper_rt.hil.scenario import find_scenario, load_scenario
from swooper_rt.hil.scripted import ScriptedPilot
from swooper_rt.hil.twin import Twin

pytestmark = pytest.mark.hil

HIGH = (0.0, -2.0, 2.0)
"""A point in free air, away from table and object."""


def quiet_config(**hil) -> Config:
    cfg = load_config(CONFIG_DIR / "hil.yaml")
    base = {"command_latency_s": 0.0, "battery_sag_per_min": 0.0}
    return dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, **{**base, **hil}))


@pytest.fixture
def twin():
    t = Twin(quiet_config(), load_scenario(find_scenario("default")), seed=0)
    yield t
    t.close()


def vertical_accel(twin: Twin, seconds: float) -> float:
    """Least-squares slope of vz over ``seconds`` (m/s^2)."""
    ts, vz = [], []
    for _ in range(round(seconds / twin.dt)):
        twin.step_to(twin.physics_time + twin.dt + 1e-9)
        ts.append(twin.physics_time)
        vz.append(twin.truth().velocity[2])
    return float(np.polyfit(ts, vz, 1)[0])


def test_hover_throttle_holds_altitude(twin: Twin) -> None:
    pilot = ScriptedPilot(twin)
    pilot.start_in_hover(HIGH)
    assert vertical_accel(twin, 1.0) == pytest.approx(0.0, abs=0.02)
    assert twin.truth().position[2] == pytest.approx(HIGH[2], abs=0.01)


def test_more_throttle_accelerates_as_computed(twin: Twin) -> None:
    pilot = ScriptedPilot(twin)
    h = pilot.start_in_hover(HIGH)
    thr = h + 0.1
    pilot.send(thr)
    twin.fc.settle_motors(thr)
    af = twin.airframe
    u = af.motor_idle + (1 - af.motor_idle) * thr
    expected = 4 * af.max_thrust_per_motor_n * af.thrust_fraction(u) / af.mass_kg - GRAVITY
    # the speed stays small, so linear drag (0.06 N per m/s) changes this by < 2 %
    assert vertical_accel(twin, 0.3) == pytest.approx(expected, rel=0.03)


def test_free_fall_with_motors_off_follows_the_drag_solution(twin: Twin) -> None:
    z0 = 6.0
    twin.place_drone((0.0, -2.0, z0))
    t0 = twin.physics_time
    k = twin.airframe.drag_n_per_mps[2] / twin.airframe.mass_kg
    for t in (0.2, 0.5, 0.9):
        twin.step_to(t0 + t + 1e-9)
        tt = twin.physics_time - t0
        z_drag = z0 - GRAVITY / k * tt + GRAVITY / k**2 * (1 - math.exp(-k * tt))
        z_vacuum = z0 - GRAVITY * tt**2 / 2
        z = twin.truth().position[2]
        assert z == pytest.approx(z_drag, abs=0.005 + 0.01 * (z0 - z))
        assert abs(z - z_vacuum) <= abs(z_drag - z_vacuum) + 0.01


def rate_step_t90_model(twin: Twin, axis: int, step: float) -> float:
    """Time to 90 % of a body-rate step of the linear loop: P, I, D-on-gyro, motor lag, inertia."""
    af = twin.airframe
    pid = af.pid
    lever = 4 * af.motor_offset_m if axis < 2 else 4 * af.torque_per_thrust_m
    gain = lever * af.max_thrust_per_motor_n * (1 - af.motor_idle) / af.inertia_kgm2[axis]
    dt, t, w, w_prev, integ, x = 1e-5, 0.0, 0.0, 0.0, 0.0, 0.0
    while w < 0.9 * step:
        e = step - w
        integ += e * dt
        u = pid.kp[axis] * e + pid.ki[axis] * integ - pid.kd[axis] * (w - w_prev) / dt
        x += (u - x) * dt / af.motor_time_constant_s
        w_prev = w
        w += gain * x * dt
        t += dt
    return t


@pytest.mark.parametrize("axis", [0, 1])
def test_rate_step_reaches_90_percent_when_pid_and_motor_lag_imply(twin: Twin, axis: int) -> None:
    pilot = ScriptedPilot(twin)
    pilot.start_in_hover(HIGH)
    h = twin.hover_throttle()
    rates = [0.0, 0.0, 0.0]
    rates[axis] = 1.0
    pilot.send(h, rates)
    t0 = twin.physics_time
    while twin.truth().omega[axis] < 0.9:
        twin.step_to(twin.physics_time + twin.dt + 1e-9)
        assert twin.physics_time - t0 < 0.5, "rate never reached 90 %"
    measured = twin.physics_time - t0
    expected = rate_step_t90_model(twin, axis, 1.0)
    # the twin's loop sees the gyro of the previous physics step: one step of delay
    assert measured == pytest.approx(expected, abs=0.1 * expected + twin.dt)


def test_positive_yaw_rate_turns_left_with_the_clockwise_props(twin: Twin) -> None:
    pilot = ScriptedPilot(twin)
    pilot.start_in_hover(HIGH)
    pilot.send(twin.hover_throttle(), (0.0, 0.0, 1.0))
    pilot.run(0.05)
    cw = [i for i, s in enumerate(MOTOR_SPIN_YAW) if s > 0]
    ccw = [i for i, s in enumerate(MOTOR_SPIN_YAW) if s < 0]
    assert min(twin.fc.motor[cw]) > max(twin.fc.motor[ccw])
    pilot.run(1.5)
    tr = twin.truth()
    assert tr.omega[2] == pytest.approx(1.0, abs=0.1)
    yaw = math.atan2(
        2 * (tr.quaternion[0] * tr.quaternion[3] + tr.quaternion[1] * tr.quaternion[2]),
        1 - 2 * (tr.quaternion[2] ** 2 + tr.quaternion[3] ** 2),
    )
    assert yaw > 0.2


def test_motors_off_when_disarmed_on_the_ground(twin: Twin) -> None:
    z_ground = twin.truth().position[2]
    ScriptedPilot(twin).send(0.8, armed=False)
    twin.step_to(1.0)
    assert not twin.fc.armed
    assert twin.truth().position[2] == pytest.approx(z_ground, abs=0.002)
    assert not any(e.kind == "takeoff" for e in twin.events)


def test_takeoff_and_gentle_landing_events(twin: Twin) -> None:
    pilot = ScriptedPilot(twin)
    pilot.arm()
    h = twin.hover_throttle()
    for k in range(300):
        v_des = 0.5 if k < 75 else -0.3
        pilot.send(h + 0.1 * (v_des - twin.truth().velocity[2]))
        pilot.run(0.02)
        if any(e.kind == "landed" for e in twin.events):
            break
    kinds = [e.kind for e in twin.events]
    assert kinds[0] == "takeoff"
    assert "touchdown" in kinds and "landed" in kinds and "crash" not in kinds


def test_hard_ground_impact_is_a_crash(twin: Twin) -> None:
    twin.place_drone((0.0, -2.0, 1.5))
    twin.step_to(twin.physics_time + 1.0)
    crash = [e for e in twin.events if e.kind == "crash"]
    assert len(crash) == 1 and crash[0].details["where"] == "ground"
    assert crash[0].details["speed_mps"] > 4.0


@pytest.mark.parametrize("obj", ["foam_block", "cup"])
def test_scene_with_visual_shapes_builds_and_flies(obj: str) -> None:
    """The GUI's visual shapes (built here without a display) do not change the physics."""
    from swooper_rt.hil.objects import load_object
    from swooper_rt.hil.world import World

    twin = Twin(quiet_config(), load_scenario(find_scenario("default")), seed=0)
    lay, af = twin.layout, twin.airframe
    world = World(af, load_object(obj), lay, 240.0, visuals=True)
    world.set_drone_pose((0.0, -2.0, 2.0), (0, 0, 0, 1))
    for _ in range(48):
        world.apply_and_step([af.weight_n / 4] * 4, 0.0, (0.0, 0.0, 0.0))
    assert world.drone_state()[0][2] == pytest.approx(2.0, abs=1e-6)
    world.close()
    twin.close()


def test_mass_and_thrust_perturbations_move_the_hover_throttle() -> None:
    sc = load_scenario(find_scenario("default"))
    pert = dataclasses.replace(sc.spec.perturbations, mass_factor=1.15, thrust_gain_factor=0.9)
    heavy = type(sc)(dataclasses.replace(sc.spec, perturbations=pert), sc.obj, sc.source)
    nominal = Twin(quiet_config(), sc, seed=0)
    twin = Twin(quiet_config(), heavy, seed=0)
    af = twin.airframe
    f = 1.15 * af.weight_n / (4 * af.max_thrust_per_motor_n * 0.9)
    assert twin.hover_throttle() == pytest.approx((f - af.motor_idle) / (1 - af.motor_idle))
    pilot = ScriptedPilot(twin)
    pilot.start_in_hover(HIGH)
    assert vertical_accel(twin, 0.5) == pytest.approx(0.0, abs=0.02)
    nominal_pilot = ScriptedPilot(nominal)
    nominal_pilot.start_in_hover(HIGH)
    nominal_pilot.send(twin.hover_throttle())
    nominal_pilot.run(2 * nominal.dt)
    nominal.fc.settle_motors(twin.hover_throttle())
    assert vertical_accel(nominal, 0.3) == pytest.approx(GRAVITY * (1.15 / 0.9 - 1), rel=0.05)
    twin.close()
    nominal.close()
