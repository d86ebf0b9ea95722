"""What a stop request (SIGTERM, SIGINT) does to a running :class:`~swooper_rt.app.Runtime`.

A drone in the air is never dropped by a stop: the first signal starts a controlled
landing (a safety LAND, so a drone next to the table flies home before it descends),
and the runtime stops once the drone is disarmed on the ground. On the ground it stops
at once. A second signal, or the landing taking longer than ``safety.stop_land_timeout_s``
(runtime clock), stops at once: the shutdown sends a disarmed frame and closes the link,
and the flight controller's own RX-loss failsafe takes over (as any crash of the daemon
would). The systemd unit's ``TimeoutStopSec`` leaves room for that timeout plus the
bounded shutdown (``tests/test_systemd_unit.py``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
from collections.abc import Callable, Iterator
from enum import Enum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from swooper_rt.control.core import TickResult

log = logging.getLogger("swooper_rt.stop")

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
SETTLE_S = 1.0
"""After the touchdown disarm, the run goes on this long (s): the FC sees disarmed frames
and the drone (or the twin) comes to rest before the link closes."""


class StopState(Enum):
    RUNNING = "running"
    LANDING = "landing"
    """A stop was requested in the air: landing, then stop."""
    NOW = "now"
    """Stop at the next tick (on the ground, second signal, landing timeout)."""


class StopControl:
    """Turns stop requests into a landing or an immediate stop; consulted every tick.

    ``land(t, reason)`` asks the flight core for a controlled landing and returns whether
    one is needed (False: already on the ground); ``now()`` is the runtime clock.
    """

    def __init__(
        self,
        land: Callable[[float, str], bool],
        now: Callable[[], float],
        timeout_s: float,
    ) -> None:
        self._land = land
        self._now = now
        self.timeout_s = timeout_s
        self.state = StopState.RUNNING
        self.reason = ""
        """What stopped the run (e.g. ``SIGTERM``); empty while none did."""
        self.requests = 0
        self.t_request = math.nan
        self.timed_out = False
        self._t_landed: float | None = None

    def request(self, reason: str) -> None:
        """One stop request (a signal). Safe to call from an event-loop signal handler."""
        self.requests += 1
        if self.requests > 1:
            log.warning(
                "%s again: stopping now, the flight controller's failsafe takes over", reason
            )
            self.state = StopState.NOW
            return
        self.reason = reason
        self.t_request = self._now()
        if self._land(self.t_request, f"stop requested ({reason})"):
            log.warning("%s in flight: landing, then stopping (again to stop now)", reason)
            self.state = StopState.LANDING
        else:
            log.info("%s: stopping", reason)
            self.state = StopState.NOW

    @property
    def requested(self) -> bool:
        """Whether a stop was requested."""
        return self.requests > 0

    def done(self, r: TickResult) -> bool:
        """Whether the run should stop after this tick."""
        if self.state is StopState.RUNNING:
            return False
        if self.state is StopState.NOW:
            return True
        from swooper_rt.control.phases import FLYING_PHASES

        if r.phase not in FLYING_PHASES and not r.armed:
            if self._t_landed is None:
                self._t_landed = r.t
                log.info("stop: landed and disarmed %.1f s after the request", r.t - self.t_request)
            return r.t - self._t_landed >= SETTLE_S
        self._t_landed = None
        if r.t - self.t_request > self.timeout_s:
            log.error(
                "stop: still flying %.1f s after the request: stopping now (FC failsafe)",
                r.t - self.t_request,
            )
            self.timed_out = True
            return True
        return False


@contextlib.contextmanager
def signal_handlers(on_signal: Callable[[str], None]) -> Iterator[bool]:
    """``on_signal(name)`` for SIGTERM and SIGINT on the running event loop while inside;
    yields False (and installs nothing) where the loop cannot take signal handlers (not
    the main thread)."""
    loop = asyncio.get_running_loop()
    installed = []
    try:
        for sig in STOP_SIGNALS:
            loop.add_signal_handler(sig, on_signal, sig.name)
            installed.append(sig)
    except (ValueError, RuntimeError, NotImplementedError):
        pass
    try:
        yield bool(installed)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
