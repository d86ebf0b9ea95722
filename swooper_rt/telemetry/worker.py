"""A sink that never delays the tick: snapshot, bounded queue, background thread.

``__call__`` (on the control tick) packs the :class:`TickResult` into a
:class:`~swooper_rt.telemetry.snapshot.TickSnapshot` and ``put_nowait``s it;
when the queue is full the snapshot is dropped and counted. A daemon thread
drains the queue into :meth:`BackgroundSink.consume`; :meth:`idle` runs at
least every ``idle_s`` seconds of wall time (flushes, periodic writes).
Errors in the thread are logged and counted, never raised into the tick.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass

from swooper_rt.control.core import TickResult
from swooper_rt.telemetry.snapshot import MissionTimeline, TickSnapshot, pack

log = logging.getLogger("swooper_rt.telemetry")

_STOP = object()


@dataclass
class SinkCounters:
    """What a background sink has seen: every tick offered is queued or dropped."""

    offered: int = 0
    queued: int = 0
    dropped: int = 0
    consumed: int = 0
    errors: int = 0


class BackgroundSink:
    """Base class: subclasses implement :meth:`consume`, optionally :meth:`idle`, :meth:`finish`.

    ``timeline``: the run's telemetry times, shared by all its sinks (a new one if None)."""

    name = "telemetry"

    def __init__(
        self, queue_size: int, idle_s: float = 0.2, timeline: MissionTimeline | None = None
    ) -> None:
        self.counters = SinkCounters()
        self.timeline = MissionTimeline() if timeline is None else timeline
        self._queue: queue.Queue[object] = queue.Queue(maxsize=queue_size)
        self._idle_s = idle_s
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"swooper-{self.name}", daemon=True)
        self._thread.start()

    def __call__(self, result: TickResult) -> None:
        """Offer one tick; returns at once (drops and counts if the queue is full)."""
        c = self.counters
        tick = c.offered
        c.offered += 1
        if self._closed:
            c.dropped += 1
            return
        try:
            self._queue.put_nowait(pack(result, tick, self.timeline))
        except queue.Full:
            c.dropped += 1
            return
        c.queued += 1

    def consume(self, snap: TickSnapshot) -> None:
        """Handle one snapshot on the background thread."""
        raise TypeError(f"{type(self).__name__} must implement consume()")

    def idle(self, now: float) -> None:
        """Periodic work on the background thread; ``now`` is ``time.monotonic()``."""

    def finish(self) -> None:
        """Last work on the background thread after the queue is drained."""

    def close(self, timeout: float = 10.0) -> None:
        """Drain what is queued, run :meth:`finish`, stop the thread. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._queue.put(_STOP, timeout=timeout)
        except queue.Full:
            log.error("%s: queue did not drain within %.1f s at close", self.name, timeout)
            return
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.error("%s: writer thread still busy after %.1f s", self.name, timeout)
        if self.counters.dropped:
            log.warning(
                "%s: %d of %d ticks dropped (queue full)",
                self.name,
                self.counters.dropped,
                self.counters.offered,
            )

    def _guarded(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:
            self.counters.errors += 1
            if self.counters.errors <= 10:
                log.exception("%s: %s failed", self.name, getattr(fn, "__name__", "step"))

    def _run(self) -> None:
        next_idle = time.monotonic() + self._idle_s
        while True:
            timeout = max(0.0, next_idle - time.monotonic())
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if isinstance(item, TickSnapshot):
                self._guarded(self.consume, item)
                self.counters.consumed += 1
            now = time.monotonic()
            if now >= next_idle:
                self._guarded(self.idle, now)
                next_idle = now + self._idle_s
        self._guarded(self.finish)
