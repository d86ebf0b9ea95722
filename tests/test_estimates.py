"""The estimates hold floats and show them as read-only arrays, built once."""

from __future__ import annotations

import numpy as np
import pytest

from swooper_rt.samples import CtbrCommand, ObjectEstimate, StateEstimate


def _state(**over) -> StateEstimate:
    args = dict(
        t=1.0, position=np.array([1.0, 2.0, 3.0]), velocity=[0.5, 0.0, -0.5],
        quaternion=(1.0, 0.0, 0.0, 0.0), euler=np.zeros(3), omega=(0.1, 0.2, 0.3),
        accel=[0.0, 0.0, 9.81], mocap_age=0.01, imu_age=0.002, mocap_rate_hz=150.0,
        valid=True,
    )  # fmt: skip
    args.update(over)
    return StateEstimate(**args)


def test_any_float_sequence_becomes_floats_and_the_arrays_show_the_same_values() -> None:
    e = _state()
    assert e.position_f == (1.0, 2.0, 3.0) and type(e.position_f[0]) is float
    assert e.velocity_f == (0.5, 0.0, -0.5) and e.quaternion_f == (1.0, 0.0, 0.0, 0.0)
    for name in ("position", "velocity", "quaternion", "euler", "omega", "accel"):
        a = getattr(e, name)
        assert a.dtype == np.float64 and a.tolist() == list(getattr(e, name + "_f"))
        assert getattr(e, name) is a  # built once
    o = ObjectEstimate(0.0, [0.1, 0.2, 0.3], np.array([0.0, 0.0, 0.0, 1.0]), 3.1, 0.0, 0.0, True)
    assert o.position.tolist() == [0.1, 0.2, 0.3] and o.quaternion_f == (0.0, 0.0, 0.0, 1.0)
    assert "position=(1.0, 2.0, 3.0)" in repr(e) and "yaw=3.1" in repr(o)


def test_the_arrays_are_read_only_so_no_reader_changes_the_estimate() -> None:
    e = _state()
    with pytest.raises(ValueError, match="read-only"):
        e.position[2] = 0.0
    assert e.position_f[2] == 3.0


def test_a_vector_of_the_wrong_length_is_refused() -> None:
    with pytest.raises(ValueError, match="3-vector"):
        _state(velocity=[0.0, 0.0])
    with pytest.raises(ValueError, match="quaternion"):
        _state(quaternion=np.zeros(3))


def test_a_command_holds_its_rates_as_floats_and_as_a_read_only_array() -> None:
    c = CtbrCommand(9.81, np.array([0.1, -0.2, 0.3]), -1.0)
    assert c.rates_f == (0.1, -0.2, 0.3) and c.rates.tolist() == [0.1, -0.2, 0.3]
    assert not c.rates.flags.writeable and c.rates is c.rates
    assert CtbrCommand(0.0, (1, 2, 3), 1.0).rates_f == (1.0, 2.0, 3.0)


def test_mission_output_and_setpoint_hold_floats_with_read_only_arrays() -> None:
    import dataclasses

    from swooper_rt.control.fallback import Setpoint
    from swooper_rt.control.mission import MissionOutput
    from swooper_rt.control.phases import Phase

    out = MissionOutput(Phase.HOVER, (1.0, 2.0, 1.5), 0.3, (0.0, 0.0, 0.5), False, True, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.position = (0.0, 0.0, 0.0)  # type: ignore[misc]
    sp = Setpoint((0.1, 0.2, 0.3), 1.0)
    assert sp.velocity_f == sp.acceleration_f == (0.0, 0.0, 0.0)
    sp = Setpoint(np.array([1.0, 2.0, 3.0]), 0.0, [1, 2, 3], np.ones(3))
    assert sp.velocity_f == (1.0, 2.0, 3.0) and sp.acceleration.tolist() == [1.0, 1.0, 1.0]
    assert not sp.position.flags.writeable
    with pytest.raises(ValueError, match="3-vector"):
        Setpoint([0.0, 1.0], 0.0)


def test_tick_result_builds_its_arrays_on_first_read_and_retimes() -> None:
    from swooper_rt.control.core import TickResult
    from swooper_rt.control.phases import Phase
    from swooper_rt.control.safety import Level

    obs = [float(i) for i in range(17)]
    policy_obs = np.arange(17.0)
    r = TickResult(
        2.0, [1500] * 8, 1.0, Phase.HOVER, Level.NOMINAL, "fallback", _state(), obs,
        np.full(5, np.nan), [0.1, 0.0, 0.0, 0.0, 1.0], CtbrCommand(9.8, (0, 0, 0), 1.0),
        0.3, 30.0, (1.0, 2.0, 1.0), 0.5,
    )  # fmt: skip
    assert r.observation.tolist() == obs and r.observation is r.observation
    assert not r.observation.flags.writeable and r.observation.dtype == np.float64
    assert r.action.tolist() == [0.1, 0.0, 0.0, 0.0, 1.0]
    assert r.desired_position.tolist() == [1.0, 2.0, 1.0]
    later = r.retimed(0.5)
    assert later.t == 0.5 and r.t == 2.0
    assert later.observation is r.observation and later.channels is r.channels
    assert later.phase is Phase.HOVER and later.desired_yaw == 0.5
    given = TickResult(
        0.0, [], 1.0, Phase.APPROACH, Level.NOMINAL, "policy", _state(), policy_obs,
        np.zeros(5), np.zeros(5), CtbrCommand(9.8, (0, 0, 0), 1.0), 0.3, 30.0,
        np.zeros(3), 0.0,
    )  # fmt: skip
    assert given.observation is policy_obs  # an array handed over stays that array
    assert "phase=APPROACH" in repr(given)
