"""The data between the tick's stages: one field per vector, immutable."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from swooper_rt.control.core import TickResult
from swooper_rt.control.fallback import Setpoint
from swooper_rt.control.mission import MissionOutput
from swooper_rt.control.phases import Phase
from swooper_rt.control.pilots import PilotKind
from swooper_rt.control.safety import Level
from swooper_rt.samples import CtbrCommand, ImuSample, ObjectEstimate, PoseSample, StateEstimate


def _state() -> StateEstimate:
    return StateEstimate(
        t=1.0, position=(1.0, 2.0, 3.0), velocity=(0.5, 0.0, -0.5),
        quaternion=(1.0, 0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0), omega=(0.1, 0.2, 0.3),
        accel=(0.0, 0.0, 9.81), mocap_age=0.01, imu_age=0.002, mocap_rate_hz=150.0,
        valid=True,
    )  # fmt: skip


@pytest.mark.parametrize(
    "value, field",
    [
        (_state(), "position"),
        (ObjectEstimate(0.0, (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, True), "yaw"),
        (CtbrCommand(9.81, (0.1, -0.2, 0.3), -1.0), "rates"),
        (Setpoint((0.1, 0.2, 0.3), 1.0), "velocity"),
        (MissionOutput(Phase.HOVER, (1.0, 2.0, 1.5), 0.3, (0.0, 0.0, 0.5), False, True, 1.0),
         "position"),
        (PoseSample("drone", 1.0, 0.9, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)), "position"),
        (ImuSample(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)), "accel"),
    ],
)  # fmt: skip
def test_what_a_stage_hands_on_cannot_be_changed_by_the_next(value, field) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(value, field, 0.0)
    assert not hasattr(value, "__dict__")  # slotted: no second attribute beside the field


def test_a_setpoint_holds_still_unless_told() -> None:
    sp = Setpoint((0.1, 0.2, 0.3), 1.0)
    assert sp.velocity == sp.acceleration == (0.0, 0.0, 0.0)


def test_a_tick_result_retimes_and_keeps_its_values() -> None:
    obs = np.arange(17.0)
    r = TickResult(
        2.0, [1500] * 8, 1.0, Phase.HOVER, Level.NOMINAL, PilotKind.FALLBACK, _state(), obs,
        np.full(5, np.nan), [0.1, 0.0, 0.0, 0.0, 1.0], CtbrCommand(9.8, (0.0, 0.0, 0.0), 1.0),
        0.3, 30.0, (1.0, 2.0, 1.0), 0.5,
    )  # fmt: skip
    later = r.retimed(0.5)
    assert later.t == 0.5 and r.t == 2.0
    assert later.observation is r.observation and later.channels is r.channels
    assert later.phase is Phase.HOVER and later.desired_yaw == 0.5
    assert math.isnan(r.period_s) and r.pilot == "fallback"  # a pilot kind reads as its name
