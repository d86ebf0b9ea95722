"""Gripper servo on a Raspberry Pi GPIO pin, driven by gpiozero.

The gripper's normalised width ``w`` (-1 closed, +1 open) maps linearly onto
the calibrated pulse widths: ``pulse = closed_pulse_s + (w + 1) / 2 *
(open_pulse_s - closed_pulse_s)``. Either end may be the longer pulse (a
servo mounted the other way round simply swaps them).

Pin factory: ``pigpio`` is the one to fly with on a Pi 4. It times pulses
with DMA in the pigpiod daemon, so the pulse width has 5 µs resolution and no
jitter from Linux scheduling. ``lgpio`` (gpiozero's default on current
Raspberry Pi OS) times PWM in software, and gpiozero rounds its duty cycle to
whole percent (gpiozero#1209): at a 50 Hz frame that is 200 µs steps, so a
1.0-2.0 ms servo gets only six positions. ``rpigpio`` is software-timed as
well. ``native`` has no PWM and is refused. ``mock`` is gpiozero's
``MockFactory(pin_class=MockPWMPin)`` for tests.

Slew limit: the output moves at most ``2 / close_time_s`` normalised units
per second (full travel in ``close_time_s``, the servo's own speed), using
the times passed to :meth:`ServoGripper.command`; the driver never reads a
clock. :attr:`ServoGripper.width` is therefore where the servo is now.

Failsafe (latched until :meth:`ServoGripper.reset_failsafe`): ``hold`` keeps
the current pulse (keeps what it holds), ``open`` / ``closed`` set the end
pulse at once (the servo gets there at its own speed) and the width estimate
jumps with it. :meth:`ServoGripper.close` stops the pulses (most servos then
go limp) and releases the pin.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from typing import Any

from swooper_rt.config import Config, GripperDriverConfig
from swooper_rt.drivers.base import DriverError

FAILSAFE_WIDTHS: Mapping[str, float] = {"open": 1.0, "closed": -1.0}


def pulse_for_width(width: float, closed_pulse_s: float, open_pulse_s: float) -> float:
    """Pulse width in seconds for a normalised width in [-1, 1] (clipped)."""
    w = min(1.0, max(-1.0, width))
    return closed_pulse_s + (w + 1.0) * 0.5 * (open_pulse_s - closed_pulse_s)


def width_for_pulse(pulse_s: float, closed_pulse_s: float, open_pulse_s: float) -> float:
    """Normalised width for a pulse width in seconds (inverse of :func:`pulse_for_width`)."""
    return 2.0 * (pulse_s - closed_pulse_s) / (open_pulse_s - closed_pulse_s) - 1.0


def slew_toward(current: float, target: float, max_step: float) -> float:
    """``current`` moved toward ``target`` by at most ``max_step`` (>= 0)."""
    if target > current:
        return min(target, current + max_step)
    return max(target, current - max_step)


def check_gripper_config(cfg: GripperDriverConfig) -> None:
    """Raise :class:`DriverError` naming the key when the servo config cannot work."""
    key = "drivers.gripper"
    if cfg.closed_pulse_s == cfg.open_pulse_s:
        raise DriverError(
            f"{key}: closed_pulse_s and open_pulse_s are both {cfg.closed_pulse_s} s; "
            "calibrate two different end pulses"
        )
    longest = max(cfg.closed_pulse_s, cfg.open_pulse_s)
    if longest >= cfg.frame_s:
        raise DriverError(
            f"{key}: pulse {longest} s does not fit in frame_s {cfg.frame_s} s; "
            "the pulse must be shorter than the frame"
        )
    hz = 1.0 / cfg.frame_s
    if abs(hz - round(hz)) > 1e-6 or int(1.0 / cfg.frame_s) != round(hz):
        raise DriverError(
            f"{key}: frame_s {cfg.frame_s} s is {hz:.4f} Hz; gpiozero sets whole-Hz PWM "
            "frequencies, so frame_s must be 1/N s (e.g. 0.02 for 50 Hz)"
        )
    if cfg.pin_factory == "native":
        raise DriverError(
            f"{key}.pin_factory: 'native' has no PWM; use 'pigpio' (recommended) or 'lgpio'"
        )


def make_pin_factory(name: str) -> Any:
    """Build the named gpiozero pin factory; any failure becomes a :class:`DriverError`."""
    try:
        if name == "mock":
            from gpiozero.pins.mock import MockFactory, MockPWMPin

            return MockFactory(pin_class=MockPWMPin)
        if name == "pigpio":
            from gpiozero.pins.pigpio import PiGPIOFactory

            return PiGPIOFactory()
        if name == "lgpio":
            from gpiozero.pins.lgpio import LGPIOFactory

            return LGPIOFactory()
        if name == "rpigpio":
            from gpiozero.pins.rpigpio import RPiGPIOFactory

            return RPiGPIOFactory()
    except ImportError as e:
        raise DriverError(
            f"gripper: pin factory {name!r} needs the Python module {e.name!r}, "
            f"which is not installed ({e})"
        ) from e
    except Exception as e:
        hint = " (is the pigpiod daemon running? sudo systemctl start pigpiod)"
        raise DriverError(
            f"gripper: cannot start pin factory {name!r}: {e}{hint if name == 'pigpio' else ''}"
        ) from e
    raise DriverError(f"gripper: unknown pin factory {name!r}")


class ServoGripper:
    """The :class:`~swooper_rt.drivers.base.Gripper` on a gpiozero ``Servo``.

    ``pin_factory`` overrides the configured factory (tests pass a
    ``MockFactory`` to read the pin back); a factory built here is closed by
    :meth:`close`.
    """

    def __init__(self, cfg: GripperDriverConfig, pin_factory: Any | None = None) -> None:
        check_gripper_config(cfg)
        self._cfg = cfg
        self._own_factory = pin_factory is None
        self._factory = make_pin_factory(cfg.pin_factory) if pin_factory is None else pin_factory
        self._width = min(1.0, max(-1.0, cfg.initial_width))
        self._t: float | None = None
        self._failsafe = False
        self._closed = False
        self._counts: Counter[str] = Counter()
        lo = min(cfg.closed_pulse_s, cfg.open_pulse_s)
        hi = max(cfg.closed_pulse_s, cfg.open_pulse_s)
        try:
            from gpiozero import Servo

            self._servo = Servo(
                cfg.pin,
                initial_value=2.0 * (self.pulse_s - lo) / (hi - lo) - 1.0,
                min_pulse_width=lo,
                max_pulse_width=hi,
                frame_width=cfg.frame_s,
                pin_factory=self._factory,
            )
        except Exception as e:
            self._close_factory()
            raise DriverError(
                f"gripper: cannot drive GPIO {cfg.pin} with pin factory {cfg.pin_factory!r}: {e}"
            ) from e

    @property
    def width(self) -> float:
        """Current (slew-limited) normalised width: -1 closed, +1 open."""
        return self._width

    @property
    def pulse_s(self) -> float:
        """Pulse width in seconds the driver asks the pin for now."""
        return pulse_for_width(self._width, self._cfg.closed_pulse_s, self._cfg.open_pulse_s)

    @property
    def in_failsafe(self) -> bool:
        return self._failsafe

    @property
    def stats(self) -> Mapping[str, int]:
        """Counters: commands, rejected_nonfinite, time_reversed, ignored_failsafe."""
        return dict(self._counts)

    @property
    def max_rate(self) -> float:
        """Slew limit in normalised width per second (``inf`` when close_time_s is 0)."""
        if self._cfg.close_time_s <= 0.0:
            return math.inf
        return 2.0 / self._cfg.close_time_s

    def command(self, width: float, t: float) -> None:
        """Move toward ``width`` (clipped to [-1, 1]) as far as the slew limit allows by ``t`` (s).

        The first command only sets the time origin unless the slew limit is
        off. Non-finite widths are counted and ignored; so is every command
        while the failsafe is latched or after :meth:`close`.
        """
        if self._closed:
            return
        self._counts["commands"] += 1
        if not (math.isfinite(width) and math.isfinite(t)):
            self._counts["rejected_nonfinite"] += 1
            return
        if self._failsafe:
            self._counts["ignored_failsafe"] += 1
            return
        target = min(1.0, max(-1.0, width))
        dt = 0.0 if self._t is None else t - self._t
        if dt < 0.0:
            self._counts["time_reversed"] += 1
            dt = 0.0
        self._t = t if self._t is None else max(self._t, t)
        rate = self.max_rate
        step = math.inf if math.isinf(rate) else rate * dt
        self._output(slew_toward(self._width, target, step))

    def failsafe(self) -> None:
        """Latch the configured failsafe state: hold the current pulse, or go open / closed."""
        if self._closed:
            return
        self._failsafe = True
        end = FAILSAFE_WIDTHS.get(self._cfg.failsafe)
        if end is not None:
            self._output(end)

    def reset_failsafe(self) -> None:
        """Accept commands again (after the supervisor cleared the fault)."""
        self._failsafe = False

    def close(self) -> None:
        """Stop the pulses and release the pin; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._servo.detach()
            self._servo.close()
        finally:
            self._close_factory()

    def _output(self, width: float) -> None:
        self._width = width
        self._servo.pulse_width = self.pulse_s

    def _close_factory(self) -> None:
        if self._own_factory and self._factory is not None:
            self._factory.close()


def build(cfg: Config, plant: object = None) -> ServoGripper:
    """The ``gpiozero`` kind of ``drivers.gripper`` (``pin_factory`` picks the GPIO backend;
    ``mock`` for a HIL run whose harness reads the pulse width, ``pulse_s``)."""
    return ServoGripper(cfg.drivers.gripper)
