"""The mocap-source contract, run against every backend (tests/contract/backends.py).

What the runtime relies on from ``drivers.mocap``: poses of the two configured bodies
(``drone_body``, ``object_body``) and no other, at about the mocap rate, each a finite
position (m, world) and a unit quaternion, dated on the runtime clock with the source's own
time kept, in order per body; the drone resting where the world has it; a clean stop.
"""

from __future__ import annotations

import asyncio
import itertools
import math

import numpy as np
import pytest

from swooper_rt.drivers.base import MocapSource
from swooper_rt.samples import Inbox
from tests.contract.backends import MOCAP_BACKENDS, Backend, backend, backend_params

pytestmark = pytest.mark.hil


@pytest.fixture(params=backend_params(MOCAP_BACKENDS))
async def mocap(request: pytest.FixtureRequest):
    async with backend(request.param, "mocap") as b:
        yield b


async def _poses(b: Backend, seconds: float) -> list:
    await b.driver.start()
    inbox = Inbox(limit=100000)
    task = asyncio.create_task(b.driver.run(inbox, b.clock))
    await b.advance(seconds)
    await b.driver.close()
    await asyncio.wait_for(task, 3.0)
    return inbox.drain()[0]


def _expected_rate(b: Backend) -> float:
    return b.world.mocap.rate_hz


async def test_it_is_a_mocap_source(mocap: Backend) -> None:
    assert isinstance(mocap.driver, MocapSource)
    await mocap.driver.close()


async def test_poses_of_the_two_bodies_at_about_the_mocap_rate(mocap: Backend) -> None:
    poses = await _poses(mocap, 1.0)
    m = mocap.cfg.drivers.mocap
    assert {p.body for p in poses} == {m.drone_body, m.object_body}
    rate = _expected_rate(mocap)
    for body in (m.drone_body, m.object_body):
        mine = [p for p in poses if p.body == body]
        assert 0.5 * rate <= len(mine) <= 1.1 * rate + 2, (body, len(mine))
        assert all(b.t_source > a.t_source for a, b in itertools.pairwise(mine))
        assert all(b.t >= a.t for a, b in itertools.pairwise(mine))
    assert all(isinstance(v, int) for v in mocap.driver.stats.values())


async def test_each_pose_is_finite_with_a_unit_quaternion_and_the_drone_rests(
    mocap: Backend,
) -> None:
    poses = await _poses(mocap, 0.5)
    for p in poses:
        assert len(p.position) == 3 and all(math.isfinite(v) for v in p.position)
        assert len(p.quaternion) == 4
        assert math.sqrt(sum(q * q for q in p.quaternion)) == pytest.approx(1.0, abs=1e-6)
        assert math.isfinite(p.t) and math.isfinite(p.t_source)
    drone = [p for p in poses if p.body == mocap.cfg.drivers.mocap.drone_body][-1]
    truth = mocap.world.truth().position if hasattr(mocap.world, "truth") else mocap.world.p
    assert np.asarray(drone.position) == pytest.approx(np.asarray(truth), abs=0.01)


async def test_run_returns_once_closed_and_close_is_safe_twice(mocap: Backend) -> None:
    await _poses(mocap, 0.1)
    await mocap.driver.close()
