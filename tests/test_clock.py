"""The lockstep clock: time advances only when every participant waits; deterministic."""

from __future__ import annotations

import asyncio

import pytest

from swooper_rt.clock import LockstepDeadlock, SimClock, WallClock


async def ticker(clock: SimClock, name: str, period: float, n: int, log: list) -> None:
    with clock.participant():
        t = clock.now()
        for _ in range(n):
            t += period
            await clock.sleep_until(t)
            log.append((round(clock.now(), 9), name))


async def run_two() -> list:
    clock = SimClock()
    log: list = []
    tasks = [
        asyncio.create_task(ticker(clock, "a", 0.1, 10, log)),
        asyncio.create_task(ticker(clock, "b", 0.25, 4, log)),
    ]
    runner = asyncio.create_task(clock.run(until=1.0))
    await asyncio.gather(*tasks)
    clock.stop()
    await runner
    return log


async def test_interleaving_is_by_time_and_deterministic() -> None:
    log1 = await run_two()
    log2 = await run_two()
    assert log1 == log2
    times = [t for t, _ in log1]
    assert times == sorted(times)
    assert (0.25, "b") in log1 and (1.0, "a") in log1
    assert sum(1 for _, n in log1 if n == "a") == 10


async def test_hooks_see_every_advance() -> None:
    clock = SimClock()
    spans: list = []
    clock.add_advance_hook(lambda a, b: spans.append((a, b)))
    log: list = []
    task = asyncio.create_task(ticker(clock, "a", 0.5, 3, log))
    runner = asyncio.create_task(clock.run())
    await task
    clock.stop()
    await runner
    assert spans == [(0.0, 0.5), (0.5, 1.0), (1.0, 1.5)]


async def test_clock_waits_for_busy_participant() -> None:
    """A participant doing non-clock awaits holds time still."""
    clock = SimClock()
    seen: list = []

    async def busy() -> None:
        with clock.participant():
            await clock.sleep_until(1.0)
            t_before = clock.now()
            for _ in range(50):
                await asyncio.sleep(0)
            seen.append((t_before, clock.now()))
            await clock.sleep_until(2.0)

    async def other() -> None:
        with clock.participant():
            for k in range(1, 20):
                await clock.sleep_until(k * 0.1)

    tasks = [asyncio.create_task(busy()), asyncio.create_task(other())]
    runner = asyncio.create_task(clock.run())
    await asyncio.gather(*tasks)
    clock.stop()
    await runner
    assert seen == [(1.0, 1.0)]


async def test_deadlock_detected() -> None:
    clock = SimClock()

    async def stuck() -> None:
        with clock.participant():
            await asyncio.Event().wait()

    # a participant that never waits on the clock keeps time still: run() must not spin
    task = asyncio.create_task(stuck())
    runner = asyncio.create_task(clock.run())
    await asyncio.sleep(0.01)
    assert not runner.done() and clock.now() == 0.0
    task.cancel()
    runner.cancel()


async def test_deadlock_raises_when_nobody_has_a_deadline() -> None:
    clock = SimClock()
    clock._participants = 1
    clock._waiting = 1
    with pytest.raises(LockstepDeadlock):
        await clock.run()


async def test_wall_clock_sleeps() -> None:
    c = WallClock()
    t0 = c.now()
    await c.sleep_until(t0 + 0.02)
    assert c.now() >= t0 + 0.02


def test_run_realtime_runs_on_a_microsecond_selector() -> None:
    """Wall-clock runs use ``select`` (microsecond timeouts) rather than epoll (whole
    milliseconds, rounded up: a tick woke 0.6-1.0 ms late, docs/performance.md)."""
    import selectors

    from swooper_rt.clock import precise_event_loop, run_realtime

    async def probe() -> tuple[object, float]:
        loop = asyncio.get_running_loop()
        clock = WallClock()
        t = clock.now()
        await clock.sleep_until(t + 0.002)
        return loop._selector, clock.now() - t  # type: ignore[attr-defined]

    selector, waited = run_realtime(probe())
    assert isinstance(selector, selectors.SelectSelector) and waited >= 0.002
    loop = precise_event_loop()
    try:
        assert isinstance(loop._selector, selectors.SelectSelector)  # type: ignore[attr-defined]
    finally:
        loop.close()


def test_realtime_hil_runs_on_the_precise_loop_and_lockstep_does_not(monkeypatch) -> None:
    import dataclasses

    import swooper_rt.hil.runner as runner
    from swooper_rt.config import default_config_path, load_config
    from swooper_rt.hil.scenario import find_scenario, load_scenario

    pytest.importorskip("pybullet")
    calls: list[object] = []
    real = runner.run_realtime
    monkeypatch.setattr(runner, "run_realtime", lambda main: calls.append(main) or real(main))
    cfg = load_config(default_config_path(True))
    cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, max_mission_s=0.5))
    scenario = load_scenario(find_scenario("default"))
    lockstep = runner.run_mission(cfg, scenario, 0, "classical")
    assert calls == [] and lockstep.realtime is None
    wall = runner.run_mission(cfg, scenario, 0, "classical", realtime=True)
    assert len(calls) == 1 and wall.realtime is not None
