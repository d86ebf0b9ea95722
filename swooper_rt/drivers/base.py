"""The interfaces of the three parts; the hardware drivers and the plant drivers implement them.

Like python-can's ``Bus``: the control loop never knows which backend it runs
on. Every driver converts to SI and project frames at its own edge
(:mod:`swooper_rt.samples`).

Lifecycle of every driver: ``await start()`` (handshake, may raise
:class:`DriverError` before anything moves), ``await run(inbox, clock)`` as a
long-lived task delivering samples into the :class:`~swooper_rt.samples.Inbox`,
``await close()`` on shutdown (must be safe to call twice).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

from swooper_rt.clock import Clock
from swooper_rt.samples import Inbox


class DriverError(RuntimeError):
    """A driver could not start or lost its device; the message says which and why."""


@runtime_checkable
class MocapSource(Protocol):
    """Delivers :class:`~swooper_rt.samples.PoseSample` for the tracked bodies."""

    async def start(self) -> None: ...

    async def run(self, inbox: Inbox, clock: Clock) -> None: ...

    async def close(self) -> None: ...

    @property
    def stats(self) -> Mapping[str, int]:
        """Counters: received, dropped_malformed, dropped_unknown_body, ..."""
        ...


@runtime_checkable
class FlightController(Protocol):
    """The flight-controller link.

    Delivers :class:`~swooper_rt.samples.ImuSample` (body FLU, SI) and
    :class:`~swooper_rt.samples.FcStatus`. Takes RC channels in microseconds
    in the FC's channel order (already mapped by
    :mod:`swooper_rt.betaflight.rc`); the driver sends the latest set at its
    steady RC rate and never invents channel values of its own.
    """

    async def start(self) -> Mapping[str, Any]:
        """Handshake; returns what it learned (api version, variant, rate profile, boxes)."""
        ...

    async def run(self, inbox: Inbox, clock: Clock) -> None: ...

    def set_rc(self, channels_us: Sequence[int]) -> None:
        """Latest RC channels to send (microseconds, FC channel order)."""
        ...

    async def close(self) -> None: ...

    @property
    def stats(self) -> Mapping[str, int]: ...


@runtime_checkable
class Gripper(Protocol):
    """Two-finger gripper servo. Width is normalised: -1 closed, +1 open."""

    def command(self, width: float, t: float) -> None:
        """Set the target width at time ``t`` (slew-limited by the driver)."""
        ...

    @property
    def width(self) -> float:
        """Best estimate of the current width (normalised)."""
        ...

    def failsafe(self) -> None:
        """Go to the configured failsafe state (default: hold what it holds)."""
        ...

    def close(self) -> None: ...
