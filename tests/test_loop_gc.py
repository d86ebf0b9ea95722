"""Garbage collection runs between ticks, never inside one (swooper_rt.loop)."""

from __future__ import annotations

import gc
import weakref

from swooper_rt.loop import collect_due_garbage
from tests.pointmass import fake_config, fly_until, point_mass_runtime


class _Node:
    """A reference cycle: only the cycle collector frees it."""

    def __init__(self) -> None:
        self.me = self


class _WatchedCore:
    """The loop's core, flagging while a step runs."""

    def __init__(self, core) -> None:
        self._core = core
        self.in_step = False

    def step(self, *args, **kwargs):
        self.in_step = True
        try:
            return self._core.step(*args, **kwargs)
        finally:
            self.in_step = False

    def __getattr__(self, name):
        return getattr(self._core, name)


def _fly(seconds: float, garbage_per_tick: int):
    rt, clock, _ = point_mass_runtime(fake_config())
    watched = _WatchedCore(rt.loop.core)
    rt.loop.core = watched
    seen = {"in_tick": 0, "collections": 0, "enabled_in_loop": []}
    alive: list[weakref.ref] = []

    def on_gc(phase, info) -> None:
        if phase == "start":
            seen["collections"] += 1
            seen["in_tick"] += watched.in_step

    def sink(result) -> None:
        seen["enabled_in_loop"].append(gc.isenabled())
        for _ in range(garbage_per_tick):
            alive.append(weakref.ref(_Node()))

    rt.loop.sinks.append(sink)

    gc.callbacks.append(on_gc)
    try:
        fly_until(rt, clock, lambda r: r.t >= seconds)
    finally:
        gc.callbacks.remove(on_gc)
    return rt, seen, alive


def test_no_collection_runs_inside_a_tick_and_garbage_is_still_collected() -> None:
    assert gc.isenabled()
    rt, seen, alive = _fly(4.0, garbage_per_tick=200)
    ticks = rt.loop.stats.ticks
    assert ticks >= 110
    assert not any(seen["enabled_in_loop"])  # automatic collection off while the loop runs
    assert seen["collections"] >= 10 and rt.loop.stats.collections >= 10
    assert seen["in_tick"] == 0
    # the cycles made by the sink were freed between ticks, not left to pile up
    left = sum(r() is not None for r in alive)
    assert left <= 1000 < len(alive)
    # afterwards the process collects as before, nothing stays frozen
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_due_collection_follows_the_thresholds() -> None:
    old = gc.get_threshold()
    gc.disable()
    try:
        gc.collect()
        gc.set_threshold(50, 3, 1000)
        assert collect_due_garbage() is None  # nothing allocated since
        keep = [[] for _ in range(60)]
        assert collect_due_garbage() == 0
        for _ in range(3):
            keep += [[] for _ in range(60)]
            assert collect_due_garbage() == 0
        keep += [[] for _ in range(60)]
        assert collect_due_garbage() == 1  # count[1] passed 3: the middle generation
        gc.set_threshold(0)
        keep += [[] for _ in range(60)]
        assert collect_due_garbage() is None  # threshold 0: collection switched off
    finally:
        gc.set_threshold(*old)
        gc.enable()
