"""The gripper contract, run against every backend (tests/contract/backends.py).

What the runtime relies on from ``drivers.gripper``: a width in [-1, 1] (-1 closed, +1
open), starting at ``initial_width``; commanded every tick, it moves monotonically toward
the command and reaches it within the servo's travel time (and not at once: the servo
slews); a non-finite command moves nothing and raises nothing; the failsafe goes to the
configured state; close is safe twice.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest

from swooper_rt.config import Config
from swooper_rt.drivers.base import Gripper
from tests.contract.backends import GRIPPER_BACKENDS, Backend, backend

pytestmark = pytest.mark.hil

TICK_S = 1.0 / 30.0


def _failsafe(mode: str):
    def configure(cfg: Config) -> Config:
        g = dataclasses.replace(cfg.drivers.gripper, failsafe=mode)
        return dataclasses.replace(cfg, drivers=dataclasses.replace(cfg.drivers, gripper=g))

    return configure


@pytest.fixture(params=GRIPPER_BACKENDS)
async def gripper(request: pytest.FixtureRequest):
    async with backend(request.param, "gripper") as b:
        yield b
        b.driver.close()


async def _command_for(b: Backend, width: float, seconds: float) -> list[float]:
    """Command ``width`` every tick for ``seconds``; the widths seen after each."""
    seen = []
    for _ in range(round(seconds / TICK_S)):
        b.driver.command(width, b.clock.now())
        await b.advance(TICK_S)
        seen.append(b.driver.width)
    return seen


async def test_it_is_a_gripper_starting_at_its_initial_width(gripper: Backend) -> None:
    assert isinstance(gripper.driver, Gripper)
    assert gripper.driver.width == pytest.approx(gripper.cfg.drivers.gripper.initial_width)


async def test_closing_slews_monotonically_and_arrives_within_the_travel_time(
    gripper: Backend,
) -> None:
    travel = gripper.cfg.drivers.gripper.close_time_s
    seen = await _command_for(gripper, -1.0, travel + 0.3)
    assert all(-1.0 <= w <= 1.0 for w in seen)
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(seen))
    assert seen[0] > -1.0 + 1e-6  # not at once: the servo slews
    assert seen[-1] == pytest.approx(-1.0, abs=0.02)


async def test_a_non_finite_command_moves_nothing(gripper: Backend) -> None:
    before = gripper.driver.width
    for bad in (math.nan, math.inf, -math.inf):
        gripper.driver.command(bad, gripper.clock.now())
        await gripper.advance(TICK_S)
    assert gripper.driver.width == pytest.approx(before)


@pytest.mark.parametrize(("mode", "expected"), [("open", 1.0), ("closed", -1.0)])
@pytest.mark.parametrize("name", GRIPPER_BACKENDS)
async def test_the_failsafe_goes_to_the_configured_state(
    name: str, mode: str, expected: float
) -> None:
    async with backend(name, "gripper", _failsafe(mode)) as b:
        await _command_for(b, 0.0, 0.5)
        b.driver.failsafe()
        await b.advance(0.5)
        assert b.driver.width == pytest.approx(expected, abs=0.02)
        b.driver.close()
        b.driver.close()
