"""The 30 Hz control tick, scheduled on absolute deadlines.

Deadline k is ``t0 + k * period``: a late tick never shifts the later ones
(no drift); deadlines already missed are skipped and counted. Each tick drains
the inbox, runs :meth:`FlightCore.step`, hands channels and gripper width to
the drivers and the result to the sinks (telemetry, recorder), and feeds the
systemd watchdog. No exception escapes the tick: a failing step is counted,
logged, escalated through the safety supervisor, and the FC gets the core's
safe channels.

Garbage collection runs between ticks, never inside one: while a loop runs,
automatic collection is off (everything allocated before the loop starts is frozen
out of it, :func:`gc.freeze`), and after each tick the loop runs the collection
CPython would have run by then (:func:`collect_due_garbage`). A collection of the
middle generation took 1.4-2 ms in a realtime HIL mission, a gen-0 one up to 0.9 ms:
inside a tick, that is a late RC frame.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from swooper_rt.clock import Clock
from swooper_rt.control.core import FlightCore, TickResult
from swooper_rt.drivers.base import FlightController, Gripper
from swooper_rt.samples import Inbox

log = logging.getLogger("swooper_rt.loop")

Sink = Callable[[TickResult], None]

_running_loops = 0
"""Control loops running in this process (automatic collection is off while any is)."""
_gc_was_enabled = True


def collect_due_garbage() -> int | None:
    """The collection CPython's automatic collector would have run by now: once the
    young generation's allocation count passes its threshold, the oldest generation whose
    count passed its own (CPython also holds the oldest back until its long-lived objects
    grew by a quarter; here the objects from before the loop are frozen out of it).
    Returns the generation collected, or None when nothing was due."""
    counts, thresholds = gc.get_count(), gc.get_threshold()
    if thresholds[0] == 0 or counts[0] <= thresholds[0]:  # threshold 0: collection off
        return None
    generation = 2 if counts[2] > thresholds[2] else 1 if counts[1] > thresholds[1] else 0
    gc.collect(generation)
    return generation


def _loop_starts() -> None:
    global _running_loops, _gc_was_enabled
    if _running_loops == 0:
        _gc_was_enabled = gc.isenabled()
        gc.disable()
        # no full collection first: with torch and pybullet loaded it takes 15-100 ms, a
        # lockstep mission's start; garbage frozen here is freed when the loop ends
        gc.freeze()
    _running_loops += 1


def _loop_ends() -> None:
    global _running_loops
    _running_loops -= 1
    if _running_loops == 0:
        gc.unfreeze()
        if _gc_was_enabled:
            gc.enable()


@dataclass
class TimingStats:
    """Tick timing: periods between tick starts and compute time per tick (seconds)."""

    window: int = 4096
    periods: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    compute: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    ticks: int = 0
    overruns: int = 0
    missed_deadlines: int = 0
    step_errors: int = 0
    sink_errors: int = 0
    driver_errors: int = 0
    collections: int = 0
    """Garbage collections run between ticks."""

    def summary(self) -> dict[str, float]:
        def pct(d: deque[float], q: float) -> float:
            return float(np.percentile(np.asarray(d), q)) if d else float("nan")

        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "missed_deadlines": self.missed_deadlines,
            "step_errors": self.step_errors,
            "driver_errors": self.driver_errors,
            "sink_errors": self.sink_errors,
            "period_ms_p50": pct(self.periods, 50) * 1e3,
            "period_ms_p99": pct(self.periods, 99) * 1e3,
            "compute_us_p50": pct(self.compute, 50) * 1e6,
            "compute_us_p99": pct(self.compute, 99) * 1e6,
            "compute_us_max": (max(self.compute) * 1e6) if self.compute else float("nan"),
        }


class ControlLoop:
    """Runs the tick at ``rate_hz`` on ``clock`` until stopped."""

    def __init__(
        self,
        clock: Clock,
        core: FlightCore,
        inbox: Inbox,
        fc: FlightController,
        gripper: Gripper,
        sinks: Sequence[Sink] = (),
        rate_hz: float = 30.0,
        overrun_fraction: float = 0.5,
        measure_overruns: bool = True,
        kick: Callable[[], None] | None = None,
    ) -> None:
        self.clock = clock
        self.core = core
        self.inbox = inbox
        self.fc = fc
        self.gripper = gripper
        self.sinks = list(sinks)
        self.period = 1.0 / rate_hz
        self.overrun_limit = overrun_fraction * self.period
        self.measure_overruns = measure_overruns
        self.kick = kick
        self.stats = TimingStats()
        self.last: TickResult | None = None
        self._stop = False
        self._last_start: float | None = None
        self._overrun_pending = False
        self.inject_overrun = False
        """Fault injection: report the next ticks as overruns (lockstep tests)."""

    def stop(self) -> None:
        self._stop = True

    async def run(self, stop_when: Callable[[TickResult], bool] | None = None) -> None:
        with self.clock.participant():
            await self._run(stop_when)

    async def _run(self, stop_when: Callable[[TickResult], bool] | None) -> None:
        _loop_starts()
        try:
            t0 = self.clock.now()
            k = 0
            while not self._stop:
                deadline = t0 + k * self.period
                await self.clock.sleep_until(deadline)
                now = self.clock.now()
                behind = int((now - deadline) / self.period)
                if behind > 0:
                    self.stats.missed_deadlines += behind
                    k += behind
                result = self.tick(now)
                k += 1
                if result is not None and stop_when is not None and stop_when(result):
                    break
                if collect_due_garbage() is not None:
                    self.stats.collections += 1
        finally:
            _loop_ends()

    def tick(self, t: float) -> TickResult | None:
        """One tick at clock time ``t``. Never raises."""
        wall0 = time.perf_counter()
        period = t - self._last_start if self._last_start is not None else float("nan")
        if self._last_start is not None:
            self.stats.periods.append(period)
        self._last_start = t
        result: TickResult | None = None
        try:
            mocap, imu, status = self.inbox.drain()
            overrun = self._overrun_pending or self.inject_overrun
            result = self.core.step(t, mocap, imu, status, self.gripper.width, overrun=overrun)
            channels, width = result.channels, result.gripper
        except Exception:
            self.stats.step_errors += 1
            log.exception("control step failed at t=%.3f; safe channels sent", t)
            channels = self.core.safe_channels(t)  # reports the error to the supervisor
            width = None
        try:
            self.fc.set_rc(channels)
            if width is not None:
                self.gripper.command(width, t)
        except Exception:
            self.stats.driver_errors += 1
            log.exception("driver output failed at t=%.3f", t)
        compute = time.perf_counter() - wall0
        self.stats.compute.append(compute)
        self.stats.ticks += 1
        self._overrun_pending = self.measure_overruns and compute > self.overrun_limit
        if self._overrun_pending:
            self.stats.overruns += 1
        if result is not None:
            result = dataclasses.replace(result, period_s=period, compute_s=compute)
            self.last = result
            for ev in result.events:
                log.info("t=%.3f %s", t, ev)
            for sink in self.sinks:
                try:
                    sink(result)
                except Exception:
                    self.stats.sink_errors += 1
                    log.exception("telemetry sink failed")
        if self.kick is not None:
            try:
                self.kick()
            except Exception:
                log.exception("watchdog kick failed")
        return result
