"""The blind descent: brake, clear of the table (and of a dropped object), sink, touchdown."""

from __future__ import annotations

import math

from swooper_rt.config import GeofenceConfig, SafetyConfig
from swooper_rt.control.blind import (
    DROP_CLEARANCE_M,
    FENCE_MARGIN_M,
    BlindDescent,
    BlindScene,
    Stage,
    clear_spot,
)
from swooper_rt.estimation.inertial import InertialTracker

FENCE = GeofenceConfig()
HOME = (0.0, 0.0, 0.15)


def scene(table=None, last_object=None) -> BlindScene:
    return BlindScene(HOME, table, last_object, FENCE)


def test_a_spot_clear_of_everything_is_kept() -> None:
    assert clear_spot((0.1, 0.2), scene((1.0, 0.0, 0.8)), 0.75, False) == (0.1, 0.2)
    assert clear_spot((0.1, 0.2), scene(), 0.75, False) == (0.1, 0.2)


def test_over_the_table_the_spot_moves_out_along_the_line_from_its_middle() -> None:
    x, y = clear_spot((1.2, 0.1), scene((1.0, 0.0, 0.8)), 0.75, False)
    assert math.hypot(x - 1.0, y) == 0.75
    assert math.isclose(y / (x - 1.0), 0.1 / 0.2)  # radially out: away from the middle


def test_over_the_middle_of_the_table_it_moves_toward_home() -> None:
    x, y = clear_spot((1.0, 0.0), scene((1.0, 0.0, 0.8)), 0.75, False)
    assert math.isclose(x, 0.25) and abs(y) < 1e-12


def test_a_dropped_object_and_the_objects_last_place_are_kept_clear_of_too() -> None:
    table = (0.85, 0.05, 0.8)
    at = (1.7, 0.05)  # clear of the table already, but the object fell right here
    x, y = clear_spot(at, scene(table), 0.75, True)
    assert math.hypot(x - at[0], y - at[1]) >= DROP_CLEARANCE_M - 1e-9
    assert math.hypot(x - table[0], y - table[1]) >= 0.75 - 1e-9
    last = (1.6, 0.0, 0.1)  # the object's last tracked place, on the floor
    x, y = clear_spot((1.65, 0.0), scene(table, last), 0.75, False)
    assert math.hypot(x - last[0], y - last[1]) >= DROP_CLEARANCE_M - 1e-9


def test_the_spot_stays_inside_the_geofence() -> None:
    x, _ = clear_spot((2.9, 0.0), scene((2.8, 0.0, 0.8)), 0.75, False)
    assert x <= FENCE.max[0] - FENCE_MARGIN_M + 1e-12


def tracker(pos, vel, impact=False) -> InertialTracker:
    ins = InertialTracker()
    ins.position, ins.velocity, ins.impact = pos, vel, impact
    return ins


def test_brake_clear_sink_touchdown() -> None:
    """Lost fast over the table with the gripper closed: it brakes holding its height, lets
    go, moves out level, sinks fast then slow, and an impact near the ground ends it."""
    cfg = SafetyConfig(blind_clearance_m=0.75)
    blind = BlindDescent(cfg, 30.0)
    table = (0.85, 0.05, 0.8)
    sc = scene(table)
    step = blind.step(0.0, tracker((0.9, 0.05, 1.0), (1.2, 0.0, 0.0)), -1.0, sc)
    assert step.stage == Stage.BRAKE and step.command.gripper == -1.0 and step.over is None
    assert step.command.rates[1] < 0.0 or step.command.thrust > 0.0  # pitching back to brake
    step = blind.step(0.5, tracker((1.0, 0.05, 1.0), (0.05, 0.0, 0.0)), -1.0, sc)
    assert step.stage == Stage.CLEAR and step.command.gripper == 1.0  # braked: let go
    sx, sy = blind.spot
    assert math.hypot(sx - table[0], sy - table[1]) >= 0.75 - 1e-9
    step = blind.step(2.0, tracker((sx, sy, 1.0), (0.0, 0.0, 0.0)), -1.0, sc)
    assert step.stage == Stage.SINK
    fast = blind._guidance(sx, sy, 0.9, 0.0, 0.0)[2]
    slow = blind._guidance(sx, sy, 0.3, 0.0, 0.0)[2]
    assert fast == -2 * cfg.blind_descent_mps and slow == -cfg.blind_descent_mps
    # a hit high up is not a touchdown; near the ground it is
    high = blind.step(2.5, tracker((sx, sy, 0.9), (0.0, 0.0, -0.6), impact=True), 1.0, sc)
    assert high.over is None
    low = blind.step(4.0, tracker((sx, sy, 0.2), (0.0, 0.0, -0.3), impact=True), 1.0, sc)
    assert low.over == "touchdown"


def test_resting_on_something_ends_the_descent() -> None:
    cfg = SafetyConfig()
    blind = BlindDescent(cfg, 30.0)
    sc = scene()
    t = 0.0
    over = None
    while over is None and t < 10.0:  # braked at once, nothing to clear: sinks, then rests
        over = blind.step(t, tracker((0.0, 0.0, 0.8), (0.0, 0.0, 0.0)), 1.0, sc).over
        t += 1 / 30
    assert over == "touchdown" and 2.0 < t < 3.5


def test_the_time_limit_ends_a_descent_that_never_touches_down() -> None:
    cfg = SafetyConfig(blind_descent_max_s=2.0)
    blind = BlindDescent(cfg, 30.0)
    t, over = 0.0, None
    while over is None:
        over = blind.step(t, tracker((0.0, 0.0, 1.0), (0.0, 0.0, -0.3)), 1.0, scene()).over
        t += 1 / 30
    assert over == "time limit" and math.isclose(t, 2.0 + 2 / 30, abs_tol=1 / 30)
