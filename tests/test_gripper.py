"""ServoGripper against gpiozero's mock PWM pins: the pulses actually produced."""

from __future__ import annotations

import dataclasses
import math

import pytest
from gpiozero.pins.mock import MockFactory, MockPWMPin

from swooper_rt.config import GripperDriverConfig
from swooper_rt.drivers.base import DriverError, Gripper
from swooper_rt.drivers.gripper import ServoGripper, pulse_for_width, width_for_pulse

PIN = 18


def make_cfg(**kw: object) -> GripperDriverConfig:
    base = GripperDriverConfig(pin=PIN, pin_factory="mock", initial_width=1.0)
    return dataclasses.replace(base, **kw)


@pytest.fixture
def factory() -> MockFactory:
    f = MockFactory(pin_class=MockPWMPin)
    yield f
    f.close()


def pin_pulse_s(factory: MockFactory) -> float:
    """Pulse width the mock pin is producing: duty cycle times the PWM period."""
    pin = factory.pin(PIN)
    assert pin.frequency is not None
    return pin.state / pin.frequency


def test_implements_gripper_protocol(factory: MockFactory) -> None:
    g = ServoGripper(make_cfg(), pin_factory=factory)
    assert isinstance(g, Gripper)
    g.close()


def test_pin_runs_at_frame_rate_and_starts_at_initial_width(factory: MockFactory) -> None:
    g = ServoGripper(make_cfg(frame_s=0.02, initial_width=1.0), pin_factory=factory)
    assert factory.pin(PIN).frequency == 50
    assert pin_pulse_s(factory) == pytest.approx(0.0020, abs=1e-9)
    assert g.width == 1.0
    g.close()


@pytest.mark.parametrize(
    ("closed", "open_", "width", "expected"),
    [
        (0.0010, 0.0020, -1.0, 0.0010),
        (0.0010, 0.0020, 1.0, 0.0020),
        (0.0010, 0.0020, 0.0, 0.0015),
        (0.0009, 0.0021, 0.5, 0.0018),
        (0.0021, 0.0009, 0.5, 0.0012),  # servo mounted reversed
        (0.0021, 0.0009, -1.0, 0.0021),
    ],
)
def test_calibration_maps_width_linearly_onto_pulses(
    factory: MockFactory, closed: float, open_: float, width: float, expected: float
) -> None:
    cfg = make_cfg(closed_pulse_s=closed, open_pulse_s=open_, close_time_s=0.0)
    g = ServoGripper(cfg, pin_factory=factory)
    g.command(width, 0.0)
    assert pin_pulse_s(factory) == pytest.approx(expected, abs=1e-9)
    assert g.pulse_s == pytest.approx(expected, abs=1e-12)
    assert width_for_pulse(expected, closed, open_) == pytest.approx(width)
    g.close()


def test_width_outside_range_is_clipped(factory: MockFactory) -> None:
    g = ServoGripper(make_cfg(close_time_s=0.0), pin_factory=factory)
    g.command(-7.0, 0.0)
    assert g.width == -1.0
    assert pin_pulse_s(factory) == pytest.approx(0.0010, abs=1e-9)
    g.command(3.0, 0.1)
    assert pin_pulse_s(factory) == pytest.approx(0.0020, abs=1e-9)
    g.close()


def test_slew_limit_full_travel_takes_close_time(factory: MockFactory) -> None:
    g = ServoGripper(make_cfg(close_time_s=0.1, initial_width=1.0), pin_factory=factory)
    t0 = 5.0
    g.command(-1.0, t0)  # time origin, no motion yet
    assert g.width == 1.0
    widths, pulses = [], []
    for k in range(1, 5):
        g.command(-1.0, t0 + k * 0.025)
        widths.append(g.width)
        pulses.append(pin_pulse_s(factory))
    assert widths == pytest.approx([0.5, 0.0, -0.5, -1.0])
    assert pulses == pytest.approx([0.00175, 0.0015, 0.00125, 0.0010], abs=1e-9)
    g.command(-1.0, t0 + 0.2)
    assert g.width == -1.0
    g.close()


def test_slew_limit_at_control_rate_and_reversal(factory: MockFactory) -> None:
    g = ServoGripper(make_cfg(close_time_s=0.1, initial_width=1.0), pin_factory=factory)
    dt = 1.0 / 30.0
    g.command(-1.0, 0.0)
    g.command(-1.0, dt)
    assert g.width == pytest.approx(1.0 - 2.0 * dt / 0.1)
    g.command(1.0, 2 * dt)
    assert g.width == pytest.approx(1.0)
    g.close()


def test_time_going_backwards_does_not_move_and_is_counted(factory: MockFactory) -> None:
    g = ServoGripper(make_cfg(close_time_s=0.1), pin_factory=factory)
    g.command(-1.0, 1.0)
    g.command(-1.0, 0.5)
    assert g.width == 1.0
    assert g.stats["time_reversed"] == 1
    g.command(-1.0, 1.025)
    assert g.width == pytest.approx(0.5)
    g.close()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_command_is_counted_and_ignored(factory: MockFactory, bad: float) -> None:
    g = ServoGripper(make_cfg(close_time_s=0.0), pin_factory=factory)
    g.command(0.0, 0.0)
    g.command(bad, 0.1)
    assert g.width == 0.0
    assert pin_pulse_s(factory) == pytest.approx(0.0015, abs=1e-9)
    assert g.stats["rejected_nonfinite"] == 1
    g.close()


def test_failsafe_hold_keeps_current_pulse_and_latches(factory: MockFactory) -> None:
    g = ServoGripper(make_cfg(close_time_s=0.1, failsafe="hold"), pin_factory=factory)
    g.command(-1.0, 0.0)
    g.command(-1.0, 0.05)  # half-way: 0.0
    held = pin_pulse_s(factory)
    assert held == pytest.approx(0.0015, abs=1e-9)
    g.failsafe()
    assert pin_pulse_s(factory) == pytest.approx(held, abs=1e-12)
    g.command(1.0, 0.2)
    g.command(1.0, 0.4)
    assert pin_pulse_s(factory) == pytest.approx(held, abs=1e-12)
    assert g.stats["ignored_failsafe"] == 2
    assert g.in_failsafe
    g.reset_failsafe()
    g.command(1.0, 0.45)
    assert g.width == pytest.approx(1.0)
    g.close()


@pytest.mark.parametrize(("mode", "pulse"), [("open", 0.0020), ("closed", 0.0010)])
def test_failsafe_open_closed_go_to_end_pulse(
    factory: MockFactory, mode: str, pulse: float
) -> None:
    g = ServoGripper(make_cfg(failsafe=mode, initial_width=0.0), pin_factory=factory)
    g.failsafe()
    assert pin_pulse_s(factory) == pytest.approx(pulse, abs=1e-9)
    assert g.width == (1.0 if mode == "open" else -1.0)
    g.close()


def test_close_detaches_and_is_idempotent(factory: MockFactory) -> None:
    g = ServoGripper(make_cfg(), pin_factory=factory)
    g.close()
    g.close()
    pin = factory.pin(PIN)
    assert pin.frequency is None
    assert pin.state == 0.0
    g.command(0.0, 1.0)
    g.failsafe()
    assert pin.frequency is None


def test_configured_mock_factory_is_built_by_the_driver() -> None:
    g = ServoGripper(make_cfg(close_time_s=0.0))
    g.command(-1.0, 0.0)
    assert g.pulse_s == pytest.approx(0.0010)
    g.close()


def test_pulse_helpers_are_inverse() -> None:
    for w in (-1.0, -0.3, 0.0, 0.7, 1.0):
        assert width_for_pulse(pulse_for_width(w, 0.0011, 0.0019), 0.0011, 0.0019) == (
            pytest.approx(w)
        )


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"closed_pulse_s": 0.0015, "open_pulse_s": 0.0015}, "different end pulses"),
        ({"frame_s": 0.0025, "open_pulse_s": 0.0025}, "shorter than the frame"),
        ({"frame_s": 0.015}, "1/N s"),
        ({"pin_factory": "native"}, "no PWM"),
    ],
)
def test_bad_config_is_a_clear_error(kw: dict, needle: str) -> None:
    with pytest.raises(DriverError, match=needle) as e:
        ServoGripper(make_cfg(**kw))
    assert "drivers.gripper" in str(e.value)


def test_invalid_pin_is_a_driver_error(factory: MockFactory) -> None:
    with pytest.raises(DriverError, match="GPIO 53"):
        ServoGripper(make_cfg(pin=53), pin_factory=factory)


def test_pigpio_without_daemon_is_a_driver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PIGPIO_ADDR", "127.0.0.1")
    monkeypatch.setenv("PIGPIO_PORT", "1")
    with pytest.raises(DriverError, match="pigpio"):
        ServoGripper(make_cfg(pin_factory="pigpio"))
