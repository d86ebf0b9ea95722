"""Unflyable points are refused before anything moves: ground commands, configs, scenarios.

One set of rules (swooper_rt/geometry.py) serves the mission's commands, the config check
and the scenario check; the property tests check that whatever the mission accepts lies
above the floor, inside the geofence and within reach, for any target.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swooper_rt.config import ConfigError, MissionConfig, SafetyConfig, load_config
from swooper_rt.control.commands import Command, OperatorCommand
from swooper_rt.control.mission import Mission
from swooper_rt.control.phases import Phase
from swooper_rt.geometry import (
    FENCE_MARGIN_M,
    FLOOR_CLEARANCE_M,
    Airspace,
    config_problems,
    grasp_plan,
    grasp_problem,
)
from tests.test_mission import OBJ, _to_hover, est, obj

ROOT = Path(__file__).resolve().parent.parent
MCFG = MissionConfig()
SCFG = SafetyConfig()
AIR = Airspace.of(MCFG, SCFG)


def hovering() -> Mission:
    m = Mission(MCFG, airspace=AIR)
    _to_hover(m)
    assert m.phase == Phase.HOVER
    return m


@pytest.mark.parametrize(
    ("target", "words"),
    [
        ((0.8, 0.0, -1.5, 0.0), "below the floor"),  # the case
        ((50.0, 0.0, 0.5, 0.0), "outside the geofence"),
        ((0.8, 0.0, 2.95, 0.0), "outside the geofence"),  # the grasp point above the fence
        ((2.6, 0.0, 0.5, 0.0), "terminal point"),  # terminal (object + 0.8 m) beyond the fence
    ],
)
def test_ground_grasp_command_to_an_unflyable_target_is_refused(target, words) -> None:
    m = hovering()
    reply = m.command(OperatorCommand(Command.GRASP, target))
    assert not reply.accepted and words in reply.reason, reply.reason
    m.step(3.2, est([0, 0, 1]), OBJ, 1)
    assert m.phase == Phase.HOVER  # nothing moved


def test_a_target_beyond_the_reach_is_refused() -> None:
    m = Mission(MCFG, airspace=Airspace(0.0, (-30, -30, -0.1), (30, 30, 3), 3.0))
    _to_hover(m)
    reply = m.command(OperatorCommand(Command.GRASP, (5.0, 0.0, 0.5, 0.0)))
    assert not reply.accepted and "beyond the reach" in reply.reason


def test_a_tracked_object_out_of_reach_is_not_approached() -> None:
    m = hovering()
    assert m.command(OperatorCommand(Command.GRASP)).accepted
    m.step(3.1, est([0, 0, 1]), obj([0.8, 0.0, -1.0]), 1)  # tracked under the floor
    assert m.phase == Phase.HOVER
    assert any("grasp refused" in e and "below the floor" in e for e in m.take_events())


def test_an_object_carried_out_of_the_geofence_aborts_the_approach() -> None:
    m = hovering()
    m.command(OperatorCommand(Command.GRASP))
    m.step(3.1, est([0, 0, 1]), OBJ, 1)
    assert m.phase == Phase.APPROACH
    m.step(3.2, est([0.1, 0, 1]), obj([3.5, 0.0, 0.7]), 1)
    assert m.phase == Phase.ABORT and "out of reach" in m.reason


coord = st.floats(-60.0, 60.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(x=coord, y=coord, z=coord)
def test_every_accepted_target_is_flyable(x: float, y: float, z: float) -> None:
    m = hovering()
    reply = m.command(OperatorCommand(Command.GRASP, (x, y, z, 0.0)))
    plan = grasp_plan((x, y, z), MCFG)
    if not reply.accepted:
        assert reply.reason.startswith("target refused")
        return
    for p in (plan.grasp_point, plan.terminal):
        assert p[2] >= MCFG.ground_height_m + FLOOR_CLEARANCE_M
        for i in range(3):
            assert SCFG.geofence.min[i] + FENCE_MARGIN_M <= p[i] <= SCFG.geofence.max[i]
    assert math.hypot(plan.grasp_point[0], plan.grasp_point[1]) <= MCFG.max_reach_m
    assert plan.object_position[2] > MCFG.ground_height_m


@settings(max_examples=200, deadline=None)
@given(x=coord, y=coord, z=coord)
def test_mission_and_geometry_agree(x: float, y: float, z: float) -> None:
    m = hovering()
    accepted = m.command(OperatorCommand(Command.GRASP, (x, y, z, 0.0))).accepted
    assert accepted == (grasp_problem(AIR, grasp_plan((x, y, z), MCFG), (0, 0, 1)) is None)


# ----------------------------------------------------------------------------- config


def write(tmp: Path, text: str) -> Path:
    (tmp / "c.yaml").write_text("base: " + str(ROOT / "config" / "hil.yaml") + "\n" + text)
    return tmp / "c.yaml"


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("mission:\n  grasp_offset_m: [0, 0, -1]\n", "mission.grasp_offset_m[2]"),
        ("safety:\n  arm_max_tilt_deg: 40\n  max_tilt_deg: 30\n", "safety.arm_max_tilt_deg"),
        ("safety:\n  max_tilt_deg: 30\nfallback:\n  max_tilt_deg: 35\n", "fallback.max_tilt_deg"),
        ("safety:\n  geofence: {min: [-3, -3, 0.5], max: [3, 3, 3]}\n", "safety.geofence.min[2]"),
        (
            "safety:\n  geofence: {min: [-3, -3, -0.1], max: [3, 3, 1.0]}\n",
            "mission.hover_height_m",
        ),
        ("mission:\n  terminal_offset_m: [0.8, 0, -5]\n", "mission.terminal_offset_m[2]"),
        ("mission:\n  terminal_offset_m: [15, 0, 0.3]\n", "mission.terminal_offset_m"),
        ("safety:\n  arm_max_speed_mps: 1.0\n  max_speed_mps: 0.5\n", "safety.arm_max_speed_mps"),
    ],
)
def test_inconsistent_limits_are_config_errors_naming_the_key(
    tmp_path: Path, text: str, key: str
) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(write(tmp_path, text))
    assert err.value.key == key and err.value.file == "c.yaml", str(err.value)


def test_shipped_configs_have_no_geometry_problem() -> None:
    for name in ("drone.yaml", "hil.yaml"):
        assert config_problems(load_config(ROOT / "config" / name)) == []


# ----------------------------------------------------------------------------- scenarios


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        ("object_position_m: [20, 0, -0.15]\n", "object_position_m", "geofence"),
        ("object_position_m: [0.0, 0.0, -0.15]\n", "object_position_m", "take-off column"),
        ("object_position_m: [0.85, 0, -0.15]\nterminal_m: [0, 0, -5]\n", "terminal_m", "floor"),
        ("object_position_m: [0.85, 0, -0.15]\nhover_xy_m: [2.95, 0]\n", "hover_xy_m", "geofence"),
        ("object_position_m: [2.5, 0, -0.15]\n", "object_position_m", "reach"),
    ],
)
def test_unflyable_scenarios_fail_check_and_hil_with_exit_2(
    tmp_path: Path, text: str, key: str, words: str
) -> None:
    pytest.importorskip("pybullet")
    from swooper_rt.hil.scenario import load_scenario

    path = tmp_path / "bad.yaml"
    path.write_text(text)
    cfg = load_config(ROOT / "config" / "hil.yaml")
    if "reach" in words:
        cfg = load_config(write(tmp_path, "mission:\n  max_reach_m: 2.0\n"))
    with pytest.raises(ConfigError) as err:
        load_scenario(path).check(cfg.mission, cfg.safety)
    assert err.value.key == key and words in err.value.message, str(err.value)
    if "reach" in words:
        return
    for args in (["--hil", "--scenario", str(path)], ["check", "--scenario", str(path)]):
        p = subprocess.run(
            [sys.executable, "-m", "swooper_rt.cli", *args],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=ROOT,
        )
        assert p.returncode == 2, p.stderr[-2000:]
        assert f"bad.yaml: {key}:" in p.stderr and "Traceback" not in p.stderr


def test_shipped_scenarios_pass_the_geometry_check() -> None:
    pytest.importorskip("pybullet")
    from swooper_rt.hil.scenario import SCENARIOS_DIR, load_scenarios

    cfg = load_config(ROOT / "config" / "hil.yaml")
    n = 0
    for path in sorted(SCENARIOS_DIR.glob("*.yaml")):
        for sc in load_scenarios(path):
            sc.check(cfg.mission, cfg.safety)
            n += 1
    assert n > 20


def test_the_default_airspace_agrees_with_the_numbers() -> None:
    assert AIR.flight_point_problem((0.0, 0.0, 1.0)) is None
    assert "below the floor" in (AIR.flight_point_problem((0, 0, 0.1)) or "")
    assert "not a finite" in (AIR.flight_point_problem((0, math.nan, 1)) or "")
    np.testing.assert_allclose(grasp_plan((1, 0, 0.5), MCFG).grasp_point, (1, 0, 0.66))
