"""Mission phases, commands and the grasp logic on synthetic estimates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swooper_rt.config import MissionConfig
from swooper_rt.control.commands import Command, OperatorCommand
from swooper_rt.control.mission import Mission
from swooper_rt.control.phases import Phase
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import euler_zyx_to_quat
from swooper_rt.samples import ObjectEstimate, StateEstimate


def est(pos, vel=(0, 0, 0), yaw=0.0) -> StateEstimate:
    return StateEstimate(
        0, np.array(pos, float), np.array(vel, float), euler_zyx_to_quat(0, 0, yaw),
        np.array([0, 0, yaw]), np.zeros(3), np.array([0, 0, GRAVITY]), 0, 0, 150, True,
    )  # fmt: skip


def obj(pos, yaw=0.0, tilt=0.0, valid=True) -> ObjectEstimate:
    return ObjectEstimate(
        0, np.array(pos, float), euler_zyx_to_quat(0, 0, yaw), yaw, tilt, 0, valid
    )


CFG = MissionConfig()


def _assert_travels_home(out, frm: np.ndarray, z: float) -> None:
    """Level travel toward home (0, 0): a carrot at most 0.2 m ahead, at height ``z``,
    with a feed-forward velocity pointing home at the travel speed."""
    assert out.position[2] == pytest.approx(z)
    if np.linalg.norm(frm[:2]) <= 0.2:  # within a carrot of home: home itself, no feed-forward
        np.testing.assert_allclose(out.position[:2], [0.0, 0.0])
        np.testing.assert_allclose(out.velocity[:2], [0.0, 0.0])
        return
    home_dir = -frm[:2] / np.linalg.norm(frm[:2])
    step = out.position[:2] - frm[:2]
    assert 0.0 < float(np.linalg.norm(step)) <= 0.2 + 1e-9
    np.testing.assert_allclose(step / np.linalg.norm(step), home_dir, atol=1e-9)
    np.testing.assert_allclose(out.velocity[:2], CFG.travel_speed_mps * home_dir, atol=1e-9)


OBJ = obj([1.0, 0.0, 0.7], yaw=math.radians(100))


def test_command_rejections_name_the_phase() -> None:
    m = Mission(CFG)
    r = m.command(OperatorCommand(Command.TAKEOFF))
    assert not r.accepted and "IDLE" in r.reason
    r = m.command(OperatorCommand(Command.ARM), arm_ok=False, arm_reason="mocap not fresh")
    assert not r.accepted and "mocap not fresh" in r.reason
    with pytest.raises(ValueError):
        Command("fly")  # no such command: the ground link refuses it before it gets here
    assert m.command(OperatorCommand(Command.KILL)).accepted


def test_full_sequence_with_commands() -> None:
    m = Mission(CFG)
    ground = est([0, 0, 0])
    assert m.command(OperatorCommand(Command.ARM)).accepted
    m.step(0.0, ground, OBJ, 1.0)
    assert m.phase == Phase.ARMED
    # idempotent
    assert m.command(OperatorCommand(Command.ARM)).reason == "already armed"
    m.command(OperatorCommand(Command.TAKEOFF))
    out = m.step(0.1, ground, OBJ, 1.0)
    assert m.phase == Phase.TAKEOFF and out.armed and not out.use_pilot
    assert out.position[2] < CFG.hover_height_m  # ramped climb
    out = m.step(3.0, est([0, 0, 1.0]), OBJ, 1.0)
    assert m.phase == Phase.HOVER
    assert m.command(OperatorCommand(Command.TAKEOFF)).accepted is not False  # "already HOVER"
    m.command(OperatorCommand(Command.GRASP))
    out = m.step(3.1, est([0, 0, 1.0]), OBJ, 1.0)
    assert m.phase == Phase.APPROACH and out.use_pilot
    # grasp yaw: object at 100 deg, heading 0 -> -80 deg is nearer
    assert out.yaw == pytest.approx(math.radians(-80))
    grasp_point = np.array([1.0, 0, 0.7]) + np.array(CFG.grasp_offset_m)
    np.testing.assert_allclose(out.position, grasp_point)
    at_grasp = est(grasp_point, yaw=math.radians(-80))
    m.step(4.0, at_grasp, OBJ, 1.0)
    assert m.phase == Phase.GRASP
    # gripper closed around the object for grasp_confirm_s -> LIFT, desired = terminal
    m.step(4.1, at_grasp, OBJ, -1.0)
    out = m.step(4.1 + 1.5 * CFG.grasp_confirm_s, at_grasp, OBJ, -1.0)
    assert m.phase == Phase.LIFT and m.grasped
    terminal = np.array([1.0, 0, 0.7]) + np.array(CFG.terminal_offset_m)
    np.testing.assert_allclose(out.position, terminal)
    carried = obj(terminal - np.array(CFG.grasp_offset_m))
    m.step(6.0, est(terminal), carried, -1.0)
    assert m.phase == Phase.TERMINAL and m.lift_done
    m.step(6.0 + CFG.terminal_hold_s, est(terminal), carried, -1.0)
    assert m.phase == Phase.LAND
    # the object is released over the terminal point: fly home level, then descend
    out = m.step(7.5, est(terminal), carried, 1.0)
    _assert_travels_home(out, terminal, terminal[2])
    over_home = est([0.0, 0.0, terminal[2]])
    m.step(9.0, over_home, carried, 1.0)  # over the landing point: descent starts
    out = m.step(9.5, over_home, carried, 1.0)
    assert out.velocity[2] < 0 and out.position[2] < terminal[2]
    m.step(14.0, est([0.0, 0.0, 0.02]), carried, 1.0)
    assert m.phase == Phase.DISARMED


def test_gripper_open_but_near_is_not_a_grasp() -> None:
    m = Mission(CFG, auto=False)
    m.command(OperatorCommand(Command.ARM))
    m.step(0, est([0, 0, 0]), OBJ, 1)
    m.command(OperatorCommand(Command.TAKEOFF))
    m.step(0.1, est([0, 0, 0]), OBJ, 1)
    m.step(3, est([0, 0, 1]), OBJ, 1)
    m.command(OperatorCommand(Command.GRASP))
    m.step(3.1, est([0, 0, 1]), OBJ, 1)
    gp = np.array([1.0, 0, 0.7]) + np.array(CFG.grasp_offset_m)
    for k in range(10):
        m.step(4 + 0.1 * k, est(gp, yaw=math.radians(-80)), OBJ, 1.0)
    assert m.phase == Phase.GRASP and not m.grasped


def test_timed_grasp_when_object_not_tracked() -> None:
    cfg = MissionConfig(grasp_detection="timed", timed_grasp_s=0.3)
    m = Mission(cfg)
    _to_hover(m)
    m.command(OperatorCommand(Command.GRASP))
    m.step(3.1, est([0, 0, 1]), OBJ, 1)
    gp = np.array([1.0, 0, 0.7]) + np.array(cfg.grasp_offset_m)
    lost = obj([0, 0, 0], valid=False)
    m.step(4.0, est(gp, yaw=math.radians(-80)), lost, -1.0)
    m.step(4.2, est(gp, yaw=math.radians(-80)), lost, -1.0)
    assert m.phase == Phase.GRASP
    m.step(4.31, est(gp, yaw=math.radians(-80)), lost, -1.0)
    assert m.phase == Phase.LIFT


def _to_hover(m: Mission, at=(0, 0, 1)) -> None:
    """Arm, take off and reach the hover (at ``at``) by t = 3 s."""
    m.command(OperatorCommand(Command.ARM))
    m.step(0, est([0, 0, 0]), OBJ, 1)
    m.command(OperatorCommand(Command.TAKEOFF))
    m.step(0.1, est([0, 0, 0]), OBJ, 1)
    m.step(3, est(at), OBJ, 1)


def _to_approach(m: Mission) -> None:
    _to_hover(m)
    m.command(OperatorCommand(Command.GRASP))
    m.step(3.1, est([0, 0, 1]), OBJ, 1)
    assert m.phase == Phase.APPROACH


def test_aborts() -> None:
    m = Mission(CFG)
    _to_approach(m)
    m.step(3.2, est([0.2, 0, 1]), obj([1, 0, 0.7], tilt=math.radians(80)), 1)
    assert m.phase == Phase.ABORT and "knocked over" in m.reason
    out = m.step(3.3, est([0.25, 0, 1]), OBJ, 1)
    assert not out.use_pilot
    np.testing.assert_allclose(out.position, [0.2, 0, 1])
    m.step(5.5, est([0.2, 0, 1]), OBJ, 1)
    assert m.phase == Phase.LAND
    out = m.step(5.6, est([0.2, 0, 1]), OBJ, 1)
    _assert_travels_home(out, np.array([0.2, 0.0, 1.0]), 1.0)  # back over home first, level
    m2 = Mission(CFG)
    _to_approach(m2)
    m2.step(3.1 + CFG.approach_timeout_s + 0.1, est([0.3, 0, 1]), OBJ, 1)
    assert m2.phase == Phase.ABORT and "timeout" in m2.reason
    m3 = Mission(CFG)
    _to_approach(m3)
    assert m3.command(OperatorCommand(Command.ABORT)).accepted
    m3.step(3.5, est([0.3, 0, 1]), OBJ, 1)
    assert m3.phase == Phase.ABORT


def test_target_override_and_refusal_without_object() -> None:
    m = Mission(CFG)
    m.command(OperatorCommand(Command.ARM))
    m.step(0, est([0, 0, 0]), OBJ, 1)
    m.command(OperatorCommand(Command.TAKEOFF))
    m.step(0.1, est([0, 0, 0]), OBJ, 1)
    m.step(3, est([0, 0, 1]), OBJ, 1)
    m.command(OperatorCommand(Command.GRASP))
    m.step(3.1, est([0, 0, 1]), obj([0, 0, 0], valid=False), 1)
    assert m.phase == Phase.HOVER
    assert not m.command(OperatorCommand(Command.GRASP, (math.nan, 0, 0, 0))).accepted
    m.command(OperatorCommand(Command.GRASP, (2.0, 1.0, 0.5, 0.0)))
    out = m.step(3.2, est([0, 0, 1]), obj([0, 0, 0], valid=False), 1)
    assert m.phase == Phase.APPROACH
    np.testing.assert_allclose(out.position, np.array([2.0, 1.0, 0.5]) + CFG.grasp_offset_m)


def test_autopilot_runs_the_sequence() -> None:
    m = Mission(CFG, auto=True)
    m.step(0.0, est([0, 0, 0]), OBJ, 1)
    assert m.phase == Phase.ARMED
    m.step(0.6, est([0, 0, 0]), OBJ, 1)
    assert m.phase == Phase.TAKEOFF
    m.step(3.0, est([0, 0, 1]), OBJ, 1)
    assert m.phase == Phase.HOVER
    m.step(3.1, est([0, 0, 1]), OBJ, 1)
    m.step(3.1 + CFG.hover_settle_s, est([0, 0, 1]), OBJ, 1)
    m.step(3.2 + CFG.hover_settle_s, est([0, 0, 1]), OBJ, 1)
    assert m.phase == Phase.APPROACH


def test_touchdown_on_a_raised_surface() -> None:
    """Landing where the ground is higher than home (a table): resting is detected."""
    m = Mission(CFG)
    m.command(OperatorCommand(Command.ARM))
    m.step(0, est([0, 0, 0]), OBJ, 1)
    m.command(OperatorCommand(Command.TAKEOFF))
    m.step(0.1, est([0, 0, 0]), OBJ, 1)
    m.step(3, est([0, 0, 1]), OBJ, 1)
    m.command(OperatorCommand(Command.LAND))
    m.step(3.1, est([0, 0, 1]), OBJ, 1)
    assert m.phase == Phase.LAND
    t = 3.2
    while m.phase == Phase.LAND and t < 10:
        m.step(t, est([0, 0, 0.6]), OBJ, 1)  # stuck at 0.6 m: on a table
        t += 0.1
    assert m.phase == Phase.DISARMED
    assert t > 3.2 + (1.0 - 0.6) / CFG.land_speed_mps  # not before the setpoint passed it


def test_autopilot_lands_when_no_object_can_be_tracked() -> None:
    m = Mission(CFG, auto=True)
    lost = obj([0, 0, 0], valid=False)
    m.step(0.0, est([0, 0, 0]), lost, 1)
    m.step(0.6, est([0, 0, 0]), lost, 1)
    m.step(3.0, est([0, 0, 1]), lost, 1)
    assert m.phase == Phase.HOVER
    t = 3.1
    while m.phase == Phase.HOVER and t < 3.0 + CFG.hover_timeout_s + 1:
        m.step(t, est([0, 0, 1]), lost, 1)
        t += 0.1
    assert m.phase == Phase.LAND and "hover timeout" in m.reason
    assert t > 3.0 + CFG.hover_timeout_s


def _to_grasp(m: Mission) -> np.ndarray:
    _to_approach(m)
    gp = np.array([1.0, 0, 0.7]) + np.array(CFG.grasp_offset_m)
    m.step(4.0, est(gp, yaw=math.radians(-80)), OBJ, 1.0)
    assert m.phase == Phase.GRASP
    return gp


def test_pushed_object_is_not_a_grasp() -> None:
    """Closed fingers sweeping the object along: it moves relative to the gripper."""
    m = Mission(CFG)
    gp = _to_grasp(m)
    for k in range(10):
        drone = gp + np.array([0.0, 0.0, 0.0])
        pushed = obj(np.array([1.0, 0, 0.7]) + np.array([0.0, 0.004 * k * 10, 0.0]))
        m.step(4.1 + 0.05 * k, est(drone, yaw=math.radians(-80)), pushed, -1.0)
    assert m.phase == Phase.GRASP and not m.grasped


def test_grasp_lost_during_lift_aborts() -> None:
    m = Mission(CFG)
    gp = _to_grasp(m)
    m.step(4.1, est(gp, yaw=math.radians(-80)), OBJ, -1.0)
    m.step(4.1 + 1.5 * CFG.grasp_confirm_s, est(gp, yaw=math.radians(-80)), OBJ, -1.0)
    assert m.phase == Phase.LIFT
    t = 4.5
    while m.phase == Phase.LIFT and t < 8:
        m.step(t, est(gp + np.array([0.3, 0, 0.1])), OBJ, -1.0)  # object left behind
        t += 0.1
    assert m.phase == Phase.ABORT and "grasp lost" in m.reason


def test_takeoff_waits_for_the_fc_to_arm() -> None:
    m = Mission(CFG, auto=True)
    m.step(0.0, est([0, 0, 0]), OBJ, 1, fc_armed=None)
    assert m.phase == Phase.ARMED
    m.step(1.0, est([0, 0, 0]), OBJ, 1, fc_armed=False)
    assert m.phase == Phase.ARMED  # no take-off while the FC refuses
    assert not m.command(OperatorCommand(Command.TAKEOFF)).accepted
    m.step(2.5, est([0, 0, 0]), OBJ, 1, fc_armed=False)
    assert m.phase == Phase.DISARMED and "did not arm" in m.reason


def test_fc_disarming_itself_ends_the_flight() -> None:
    m = Mission(CFG, auto=True)
    m.step(0.0, est([0, 0, 0]), OBJ, 1, fc_armed=None)
    m.step(0.6, est([0, 0, 0]), OBJ, 1, fc_armed=True)
    assert m.phase == Phase.TAKEOFF
    m.step(1.0, est([0, 0, 0.3]), OBJ, 1, fc_armed=False)
    assert m.phase == Phase.DISARMED and "disarmed itself" in m.reason


def test_abort_low_climbs_before_flying_home() -> None:
    m = Mission(CFG)
    _to_approach(m)
    low = est([0.9, 0.0, 0.75])  # near the table
    m.step(3.2, low, obj([1, 0, 0.7], tilt=math.radians(80)), 1)
    assert m.phase == Phase.ABORT
    m.step(5.5, low, OBJ, 1)
    assert m.phase == Phase.LAND
    out = m.step(5.6, low, OBJ, 1)
    np.testing.assert_allclose(out.position, [0.9, 0.0, CFG.hover_height_m])  # straight up
    high = est([0.9, 0.0, CFG.hover_height_m])
    m.step(6.5, high, OBJ, 1)
    out = m.step(6.6, high, OBJ, 1)
    _assert_travels_home(out, np.array([0.9, 0.0, 1.0]), CFG.hover_height_m)  # then home


def test_safety_land_during_an_abort_next_to_the_table_flies_home() -> None:
    """A safety LAND while the mission holds an abort begun in the grasp run (e.g. the
    object lost during the lift, then a geofence breach) lands at home like the mission's
    own abort landing, not straight down where the drone is: next to the table."""
    m = Mission(CFG)
    _to_approach(m)
    low = est([0.9, 0.0, 0.75])
    m.step(3.2, low, obj([1, 0, 0.7], tilt=math.radians(80)), 1)
    assert m.phase == Phase.ABORT
    m.land_now(3.3, low, "safety: land")
    assert m.phase == Phase.LAND
    out = m.step(3.4, low, OBJ, 1)
    np.testing.assert_allclose(out.position, [0.9, 0.0, CFG.hover_height_m])  # up, not down
    # a safety LAND from the hover, before any grasp run, still lands where it is
    m2 = Mission(CFG)
    _to_hover(m2, (0.1, 0, 1))
    assert m2.phase == Phase.HOVER
    m2.land_now(3.1, est([0.1, 0, 1]), "safety: land")
    out = m2.step(3.2, est([0.1, 0, 1]), OBJ, 1)
    np.testing.assert_allclose(out.position[:2], [0.1, 0.0])
