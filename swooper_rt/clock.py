"""Two clocks behind one interface.

:class:`WallClock` is the monotonic clock of the running event loop (flight and
realtime HIL). :class:`SimClock` is a lockstep simulated clock: time only moves
when every registered participant task is waiting on the clock, and then jumps
to the earliest deadline, calling the ``on_advance`` hooks (the HIL twin steps
its physics there). A lockstep run is therefore deterministic and as fast as
the computation allows.

The core never reads time itself; it is handed ``t`` by the loop.

The clocks own their differences, so nothing else asks which one it has: a task that must
keep lockstep registers with :meth:`Clock.participant` (nothing to register on the wall
clock), a simulation is kept at the clock's time with :meth:`Clock.attach` (the SimClock
steps it as time advances; the wall clock gives a task that steps it at a rate), a run
holds :meth:`Clock.running` (the SimClock advances only inside it) and
:attr:`Clock.realtime` says whether time is the host's (overruns are real, the host's
realtime requests apply).
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import selectors
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine
from typing import Any, ClassVar, Protocol, TypeVar

T = TypeVar("T")


class Clock(Protocol):
    """What drivers and the control loop need from a clock."""

    realtime: ClassVar[bool]
    """Whether time is the host's wall time."""

    def now(self) -> float:
        """Current time in seconds (arbitrary epoch, monotonic)."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t``."""
        ...

    async def sleep(self, dt: float) -> None:
        """Return after ``dt`` seconds."""
        ...

    def participant(self) -> contextlib.AbstractContextManager[object]:
        """Register the calling task as one that time waits for, while inside."""
        ...

    def attach(
        self, step_to: Callable[[float], None], rate_hz: float
    ) -> Callable[[], Awaitable[None]] | None:
        """Keep a simulation at this clock's time: ``step_to(t)`` with the clock's time. A
        task to run alongside (stepping at ``rate_hz``), or None when the clock steps it."""
        ...

    def running(self) -> contextlib.AbstractAsyncContextManager[None]:
        """Hold while a run's tasks are alive: time advances inside it."""
        ...


class WallClock:
    """Monotonic wall clock (the event loop's own time base)."""

    realtime: ClassVar[bool] = True

    def now(self) -> float:
        return asyncio.get_running_loop().time()

    async def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            await asyncio.sleep(delay)
        else:
            await asyncio.sleep(0)

    async def sleep(self, dt: float) -> None:
        await asyncio.sleep(max(dt, 0.0))

    def participant(self) -> contextlib.AbstractContextManager[object]:
        """Nothing to register: wall time passes whoever waits."""
        return contextlib.nullcontext()

    def attach(
        self, step_to: Callable[[float], None], rate_hz: float
    ) -> Callable[[], Awaitable[None]] | None:
        """A task stepping the simulation to the wall clock at ``rate_hz``."""

        async def step() -> None:
            t0 = self.now()
            k = 0
            while True:
                k += 1
                await self.sleep_until(t0 + k / rate_hz)
                step_to(self.now())

        return step

    @contextlib.asynccontextmanager
    async def running(self) -> AsyncIterator[None]:
        """Wall time runs by itself."""
        yield


def precise_event_loop() -> asyncio.AbstractEventLoop:
    """An event loop whose timers wake within a few tens of microseconds of their deadline.

    The default selector on Linux, epoll, takes its timeout in whole milliseconds, rounded
    up: a sleep until a tick's deadline wakes 0-1.5 ms late (0.6-1.0 ms median measured
    here), and the tick period jitters by as much. ``select`` takes microseconds (0.1-0.2
    ms late here, most of it the VM's wake-up). It watches only descriptors numbered below
    1024 and scans them all on each call, which for the daemon's few sockets costs nothing."""
    return asyncio.SelectorEventLoop(selectors.SelectSelector())


def run_realtime(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run`` on a :func:`precise_event_loop`: for wall-clock runs (the daemon,
    realtime HIL). Lockstep runs do not need it (their clock is simulated)."""
    with asyncio.Runner(loop_factory=precise_event_loop) as runner:
        return runner.run(main)


class LockstepDeadlock(RuntimeError):
    """Raised when no participant waits on the clock and none can run."""


class SimClock:
    """Lockstep simulated clock.

    Usage: every task that must be in lockstep calls :meth:`participant` once
    (it returns a context manager); inside it the task only blocks on
    :meth:`sleep_until` / :meth:`sleep`. :meth:`run` advances time whenever all
    participants are waiting. ``on_advance(t_from, t_to)`` hooks run
    synchronously before waiters at ``t_to`` are released.
    """

    realtime: ClassVar[bool] = False

    def __init__(self, start: float = 0.0) -> None:
        self._now = start
        self._heap: list[tuple[float, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()
        self._participants = 0
        self._waiting = 0
        self._changed: asyncio.Event | None = None
        self._hooks: list[Callable[[float, float], None]] = []
        self._stopped = False

    def now(self) -> float:
        return self._now

    def add_advance_hook(self, hook: Callable[[float, float], None]) -> None:
        self._hooks.append(hook)

    def participant(self) -> _Participant:
        return _Participant(self)

    def attach(
        self, step_to: Callable[[float], None], rate_hz: float
    ) -> Callable[[], Awaitable[None]] | None:
        """Step the simulation in the advance hooks, before any waiter at the new time runs
        (``rate_hz`` is the wall clock's business: the simulation keeps its own grid)."""
        self.add_advance_hook(lambda t_from, t_to: step_to(t_to))
        return None

    @contextlib.asynccontextmanager
    async def running(self) -> AsyncIterator[None]:
        """Advance time (:meth:`run`) while inside; stopped on the way out."""
        self._stopped = False
        runner = asyncio.create_task(self.run(), name="sim-clock")
        try:
            yield
        finally:
            self.stop()
            await runner

    def _event(self) -> asyncio.Event:
        if self._changed is None:
            self._changed = asyncio.Event()
        return self._changed

    async def sleep(self, dt: float) -> None:
        await self.sleep_until(self._now + max(dt, 0.0))

    async def sleep_until(self, t: float) -> None:
        if t <= self._now:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        fut.add_done_callback(self._uncount_cancelled)
        heapq.heappush(self._heap, (t, next(self._seq), fut))
        self._waiting += 1
        self._event().set()
        await fut

    def _uncount_cancelled(self, fut: asyncio.Future[None]) -> None:
        if fut.cancelled():
            self._waiting -= 1
            self._event().set()

    def stop(self) -> None:
        self._stopped = True
        self._event().set()

    async def run(self, until: float | None = None) -> None:
        """Advance time until ``until`` (or :meth:`stop`)."""
        event = self._event()
        empty_spins = 0
        while not self._stopped:
            while self._waiting < self._participants or self._participants == 0:
                if self._stopped:
                    return
                event.clear()
                await event.wait()
            # drop futures of cancelled sleepers
            while self._heap and self._heap[0][2].done():
                heapq.heappop(self._heap)  # cancelled sleeper, already uncounted
            if not self._heap:
                # cancelled sleepers are uncounted by a done-callback on the next loop pass
                empty_spins += 1
                if empty_spins > 1000:
                    raise LockstepDeadlock("all participants wait but no deadline is pending")
                await asyncio.sleep(0)
                continue
            empty_spins = 0
            t_next = self._heap[0][0]
            if until is not None and t_next > until:
                self._advance(until)
                return
            self._advance(t_next)
            while self._heap and self._heap[0][0] <= self._now:
                _, _, fut = heapq.heappop(self._heap)
                if not fut.done():
                    fut.set_result(None)
                    self._waiting -= 1
            # let the released tasks run until they wait again
            await asyncio.sleep(0)

    def _advance(self, t: float) -> None:
        if t > self._now:
            t_from = self._now
            for hook in self._hooks:
                hook(t_from, t)
            self._now = t


class _Participant:
    def __init__(self, clock: SimClock) -> None:
        self._clock = clock

    def __enter__(self) -> SimClock:
        self._clock._participants += 1
        self._clock._event().set()
        return self._clock

    def __exit__(self, *exc: object) -> None:
        self._clock._participants -= 1
        self._clock._event().set()
