"""The rerun view's pure parts: the camera that frames home, table and terminal, the
tracking split, the grasp pass, the gripper's state names, the moment the camera is
framed, and the mission timeline shared by the sinks."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from swooper_rt.telemetry.readout import (
    FRAMING_WAIT_S,
    FramingWatch,
    GraspPass,
    TrackingSplit,
)
from swooper_rt.telemetry.snapshot import MissionTimeline
from swooper_rt.telemetry.view import (
    FIELD_OF_VIEW_RAD,
    SCENE_ASPECT,
    SETPOINT_STEP_MPS,
    Framing,
    GripperState,
    camera_for,
    framing_points,
    gripper_state,
    is_setpoint_step,
)

DT = 1 / 30


def in_view(eye, target, point) -> tuple[float, float]:
    """The point's (horizontal, vertical) tangent in the camera's frame, over the limit."""
    e, c, p = (np.asarray(v, dtype=float) for v in (eye, target, point))
    forward = (c - e) / np.linalg.norm(c - e)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = p - e
    depth = float(d @ forward)
    assert depth > 0, "behind the camera"
    tan_v = math.tan(FIELD_OF_VIEW_RAD / 2)
    return abs(float(d @ right)) / depth / (tan_v * SCENE_ASPECT), abs(
        float(d @ up)
    ) / depth / tan_v


@pytest.mark.parametrize("heading_deg", [0.0, 90.0, -135.0])
def test_camera_keeps_home_table_and_terminal_in_view_from_the_paths_right(heading_deg):
    h = math.radians(heading_deg)
    home = (0.3, -0.2, 0.15)
    obj = (home[0] + 0.85 * math.cos(h), home[1] + 0.85 * math.sin(h), 1.0 - 0.16)
    terminal = (home[0] + 1.65 * math.cos(h), home[1] + 1.65 * math.sin(h), 1.15)
    f = Framing(home, obj, terminal, 0.0, 1.0, (0.4, 0.4))
    eye, target = camera_for(f)
    worst = 0.0
    for p in framing_points(f):
        horizontal, vertical = in_view(eye, target, p)
        assert horizontal <= 1.0 and vertical <= 1.0, p
        worst = max(worst, horizontal, vertical)
    assert worst > 0.8  # framed, not lost in the distance
    # the eye is to the right of the path from home to the terminal, and above it
    sx, sy = eye[0] - target[0], eye[1] - target[1]
    assert math.cos(h) * sy - math.sin(h) * sx < 0 and eye[2] > target[2]


def test_camera_without_object_or_terminal_frames_home():
    eye, target = camera_for(Framing((1.0, 2.0, 0.15)))
    for p in framing_points(Framing((1.0, 2.0, 0.15))):
        assert max(in_view(eye, target, p)) <= 1.0


def test_setpoint_step_is_faster_than_the_drone_flies():
    assert is_setpoint_step(0.85, DT)  # hover point -> grasp point
    assert not is_setpoint_step(0.055, DT)  # a grasp point carried at 1.65 m/s
    assert not is_setpoint_step(SETPOINT_STEP_MPS * DT * 0.99, DT)


def test_gripper_state_names_the_open_and_closed_ends():
    assert gripper_state(1.0, -0.2) == GripperState.OPEN
    assert gripper_state(-0.86, -0.2) == GripperState.CLOSED
    assert gripper_state(0.3, -0.2) == GripperState.MOVING


def test_tracking_split_draws_a_step_apart_and_names_who_tracks():
    split = TrackingSplit()
    hover, grasp = np.array([0.0, 0.0, 1.0]), np.array([0.85, 0.05, 1.0])
    p = np.array([0.0, 0.0, 1.02])
    idle = split.update(0.0, "IDLE", "off", p, p)
    assert all(math.isnan(v) for v in (idle.goal, idle.setpoint, idle.step))
    held = split.update(DT, "HOVER", "fallback", p, hover)
    assert held.setpoint == pytest.approx(0.02) and math.isnan(held.goal)
    stepped = split.update(2 * DT, "APPROACH", "policy", p, grasp)
    assert stepped.step == pytest.approx(float(np.linalg.norm(grasp - hover)))
    assert math.isnan(stepped.goal) and math.isnan(stepped.setpoint)  # the lines break there
    flying = split.update(3 * DT, "APPROACH", "policy", p, grasp)
    assert flying.goal == pytest.approx(float(np.linalg.norm(p - grasp))) and math.isnan(
        flying.step
    )
    # the fallback flying a pilot phase (a bad pilot action) tracks a setpoint, not a goal
    backup = split.update(4 * DT, "APPROACH", "fallback", p, grasp)
    assert math.isnan(backup.goal) and backup.setpoint == pytest.approx(flying.goal)


def test_grasp_pass_reports_the_distance_to_go_then_the_closest_pass():
    g = GraspPass()
    assert g.update("HOVER", 0.9, 0.0) == "grasp point"
    assert g.update("APPROACH", 0.5, 0.8) == "grasp point: 50 cm to go"
    assert g.update("GRASP", 0.012, 1.27) == "grasp point: 1 cm to go"
    assert g.update("GRASP", 0.03, 1.3) == "grasp point: passed 1.2 cm off at 1.27 m/s"
    assert g.update("LIFT", 0.5, 1.0) == "grasp point: passed 1.2 cm off at 1.27 m/s"


def test_framing_waits_for_home_object_and_terminal_but_not_forever():
    w = FramingWatch(0.0, 1.0, (0.4, 0.4))
    home, obj = np.array([0.0, 0.0, 0.15]), np.array([0.85, 0.05, 0.85])
    w.see(0.0, None, None, None)
    assert not w.ready(0.0) and not w.late(0.0)
    w.see(0.1, home, None, None)
    assert not w.ready(0.1)
    assert w.ready(0.1 + FRAMING_WAIT_S)  # the object never came: frame home
    w.see(0.2, home + 1.0, obj, np.array([1.65, 0.05, 1.15]))
    assert w.ready(0.2) and w.framing().home == (0.0, 0.0, 0.15)  # home is the first pose
    blind = FramingWatch(0.0, 1.0, (0.4, 0.4))
    blind.see(5.0, None, None, None)
    assert not blind.late(5.0 + FRAMING_WAIT_S / 2) and blind.late(5.0 + FRAMING_WAIT_S)


class _Tick:
    def __init__(self, t: float) -> None:
        self.t = t


def test_mission_timeline_counts_from_the_first_tick_and_stamps_each_tick_once():
    tl = MissionTimeline()
    first, second = _Tick(1361.25), _Tick(1361.25 + DT)
    before = time.time()
    m0, w0 = tl.stamp(first)
    assert m0 == 0.0 and tl.origin == 1361.25 and before <= w0 <= time.time()
    m1, w1 = tl.stamp(second)
    assert m1 == pytest.approx(DT) and w1 >= w0
    assert tl.stamp(second) == (m1, w1)  # a second sink reads the same stamp
