"""Airframe, object and scenario files of the HIL twin: values, geometry, and located errors."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from swooper_rt.config import CONFIG_DIR, ConfigError, MissionConfig
from swooper_rt.frames import GRAVITY
from swooper_rt.hil.airframe import load_airframe
from swooper_rt.hil.objects import load_object
from swooper_rt.hil.scenario import find_scenario, load_scenario, load_scenarios

pytestmark = pytest.mark.hil

AIRFRAME = CONFIG_DIR / "airframe" / "swooper.yaml"
TABLE1 = [
    ((0.85, 0.05, -0.15), 0.0),
    ((0.95, -0.10, -0.15), -20.0),
    ((0.75, 0.15, -0.20), 20.0),
    ((1.20, -0.50, -0.30), -40.0),
    ((1.05, 0.70, -0.40), 40.0),
]


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_airframe_matches_the_paper_and_its_hover_throttle_balances_weight() -> None:
    a = load_airframe(AIRFRAME)
    assert a.mass_kg == pytest.approx(0.598)
    assert 4 * a.max_thrust_per_motor_n == pytest.approx(2.8 * 0.598 * GRAVITY)
    h = a.hover_throttle()
    motor = a.motor_idle + (1 - a.motor_idle) * h
    assert 4 * a.max_thrust_per_motor_n * a.thrust_fraction(motor) == pytest.approx(a.weight_n)
    heavier = a.hover_throttle(mass_kg=0.598 + 0.090)
    assert heavier > h


def test_quadratic_thrust_curve_inverts() -> None:
    a = load_airframe(AIRFRAME)
    q = dataclasses.replace(a, thrust_curve_quadratic=0.4)
    for f in (0.05, 0.3, 0.8):
        assert q.thrust_fraction(q.motor_output_for_fraction(f)) == pytest.approx(f)


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        ("mass_kg: heavy", "mass_kg"),
        ("inertia_kgm2: [1.0e-3, 1.0e-3]", "inertia_kgm2"),
        ("motor_idle: 0.9", "motor_idle"),
        ("gripper:\n  close_time_s: fast", "gripper.close_time_s"),
        ("propeller: 5", "propeller"),
        ("skid_depth_m: 0.05", "skid_depth_m"),
    ],
)
def test_airframe_errors_name_file_and_key(tmp_path: Path, edit: str, key: str) -> None:
    import yaml

    frame, change = yaml.safe_load(AIRFRAME.read_text()), yaml.safe_load(edit)
    for k, v in change.items():  # the edit replaces the key (a repeated key is its own error)
        frame[k] = (
            {**frame[k], **v} if isinstance(v, dict) and isinstance(frame.get(k), dict) else v
        )
    p = write(tmp_path, "bad_frame.yaml", yaml.safe_dump(frame))
    with pytest.raises(ConfigError) as err:
        load_airframe(p)
    assert err.value.file == "bad_frame.yaml"
    assert err.value.key == key


def test_shipped_objects_have_the_papers_sizes() -> None:
    sizes = {
        "foam_block": ((0.08, 0.02, 0.14), 0.007),
        "cup": ((0.075, 0.075, 0.085), 0.005),
        "rubber_toy": ((0.08, 0.07, 0.12), 0.041),
        "pouch": ((0.19, 0.065, 0.15), 0.090),
    }
    for name, (size, mass) in sizes.items():
        o = load_object(name)
        assert o.name == name
        assert sorted(o.size_m) == pytest.approx(sorted(size))
        assert o.mass_kg == pytest.approx(mass)
        assert o.grasp_width_m < load_airframe(AIRFRAME).gripper.max_opening_m


def test_table1_set_lists_the_five_cases_in_order() -> None:
    items = load_scenarios(find_scenario("table1"))
    assert [s.name for s in items] == [f"table1_{c}" for c in "abcde"]
    for s, (pos, yaw) in zip(items, TABLE1, strict=True):
        assert s.spec.object_position_m == pytest.approx(pos)
        assert s.spec.object_yaw_deg == yaw
        assert s.obj.name == "foam_block"
    default = load_scenario(find_scenario("default"))
    assert default.spec.object_position_m == items[0].spec.object_position_m


def test_scenario_geometry_follows_the_hover_yaw_frame(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        "turned.yaml",
        "object_position_m: [1.0, 0.2, -0.3]\nobject_yaw_deg: 10\n"
        "hover_xy_m: [0.5, -0.5]\nhover_yaw_deg: 90\nterminal_m: [0.0, 0.5, 0.2]\n",
    )
    s = load_scenario(p)
    mission = MissionConfig(hover_height_m=1.2)
    obj, yaw = s.object_pose(mission)
    assert obj == pytest.approx([0.5 - 0.2, -0.5 + 1.0, 1.2 - 0.3])
    assert yaw == pytest.approx(math.radians(100))
    assert s.terminal_point(mission) == pytest.approx(obj + np.array([0.0, 0.5, 0.2]))
    lay = s.layout(mission)
    assert lay.drone_xy == (0.5, -0.5)
    assert lay.table_top_z(s.obj) == pytest.approx(obj[2] - s.obj.height_m / 2)


def test_default_terminal_comes_from_the_mission() -> None:
    s = load_scenario(find_scenario("default"))
    m = MissionConfig(terminal_offset_m=(0.8, 0.0, 0.3))
    obj, _ = s.object_pose(m)
    assert s.terminal_point(m) == pytest.approx(obj + np.array([0.8, 0.0, 0.3]))


def test_inline_object(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        "inline.yaml",
        "object_position_m: [0.9, 0.0, -0.2]\n"
        "object: {name: bottle, shape: cylinder, size_m: [0.06, 0.06, 0.2], mass_kg: 0.05}\n",
    )
    s = load_scenario(p)
    assert s.obj.name == "bottle" and s.obj.shape == "cylinder"
    assert s.obj.grasp_width_m == pytest.approx(0.06)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("object_position_m: [1.0, 0.0]\n", "object_position_m"),
        ("object_position_m: [1.0, 0.0, x]\n", "object_position_m[2]"),
        ("object_yaw_deg: 270\n", "object_yaw_deg"),
        ("object: sofa\n", "object"),
        ("object: {shape: sphere}\n", "object.shape"),
        ("object: {mass_kg: -1}\n", "object.mass_kg"),
        ("perturbations: {mass_factor: 5}\n", "perturbations.mass_factor"),
        ("perturbations: {latency: 0.1}\n", "perturbations.latency"),
        (
            "perturbations: {mocap_dropouts: [{body: drone, start_s: 2, end_s: 1}]}\n",
            "perturbations.mocap_dropouts[0].end_s",
        ),
        (
            "perturbations: {mocap_dropouts: [{body: cat}]}\n",
            "perturbations.mocap_dropouts[0].body",
        ),
    ],
)
def test_scenario_errors_name_file_and_key(tmp_path: Path, text: str, key: str) -> None:
    p = write(tmp_path, "broken.yaml", text)
    with pytest.raises(ConfigError) as err:
        load_scenario(p)
    assert err.value.file == "broken.yaml"
    assert err.value.key == key


def test_object_below_ground_is_located(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, "deep.yaml", "object_position_m: [1.0, 0.0, -0.98]\n"))
    with pytest.raises(ConfigError) as err:
        s.check(MissionConfig(hover_height_m=1.0))
    assert (err.value.file, err.value.key) == ("deep.yaml", "object_position_m[2]")


def test_set_errors_name_the_set_file(tmp_path: Path) -> None:
    write(tmp_path, "one.yaml", "object_position_m: [1.0, 0.0, -0.2]\n")
    p = write(tmp_path, "set.yaml", "scenarios: [one.yaml, missing.yaml]\n")
    with pytest.raises(ConfigError) as err:
        load_scenarios(p)
    assert (err.value.file, err.value.key) == ("set.yaml", "scenarios[1]")
    with pytest.raises(ConfigError) as err:
        load_scenario(write(tmp_path, "set2.yaml", "scenarios: [one.yaml]\n"))
    assert err.value.file == "set2.yaml"
