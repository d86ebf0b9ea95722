"""A whole runtime in lockstep on the point-mass plant (for tests)."""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Callable, Sequence

from swooper_rt.app import Runtime
from swooper_rt.clock import SimClock
from swooper_rt.config import Config, load_config
from swooper_rt.control.core import TickResult
from swooper_rt.hil import pointmass
from swooper_rt.hil.pointmass import PointMassPlant
from tests.conftest import CONFIG_DIR


def fake_config() -> Config:
    """The HIL config with the point-mass plant's hover throttle."""
    cfg = load_config(CONFIG_DIR / "hil.yaml")
    return dataclasses.replace(cfg, ote=dataclasses.replace(cfg.ote, hover_throttle=0.3))


def point_mass_runtime(
    cfg: Config, dropouts: Sequence[tuple[float, float]] = (), hover_throttle: float = 0.3
) -> tuple[Runtime, SimClock, PointMassPlant]:
    """The automatic mission (classical pilot) on the plant, an object on the table;
    ``dropouts``: mocap silent over these (start, end) times (s)."""
    clock = SimClock()
    rt, plant = pointmass.point_mass_runtime(cfg, clock, dropouts, hover_throttle)
    return rt, clock, plant


def fly_until(rt: Runtime, clock: SimClock, stop_when: Callable[[TickResult], bool]) -> None:
    """Start the drivers and run the loop on the lockstep clock until ``stop_when``."""

    async def main() -> None:
        await rt.start()
        await rt.run(stop_when=stop_when)

    asyncio.run(main())
