"""The flight-controller contract, run against every backend (tests/contract/backends.py).

What the runtime relies on from ``drivers.fc``: a handshake that reports the rate profile
it flies, IMU samples in SI on body FLU at about the configured rate (at rest: the gyro
near zero, the accelerometer reading +g on z), status reports (link up, disarmed), the RC
channels of :meth:`set_rc` reaching the FC (a disarmed frame keeps it disarmed; an armed one
with throttle low arms it), and a clean stop.
"""

from __future__ import annotations

import asyncio
import itertools
import math

import pytest

from swooper_rt.betaflight.msp import RATE_PROFILE_KEYS
from swooper_rt.betaflight.rc import RcEncoder
from swooper_rt.drivers.base import FlightController
from swooper_rt.frames import GRAVITY
from swooper_rt.samples import FcStatus, Inbox
from tests.contract.backends import FC_BACKENDS, Backend, backend, backend_params

pytestmark = pytest.mark.hil


@pytest.fixture(params=backend_params(FC_BACKENDS))
async def fc(request: pytest.FixtureRequest):
    async with backend(request.param, "fc") as b:
        yield b


async def _running(b: Backend, seconds: float) -> tuple[Inbox, asyncio.Task[None]]:
    inbox = Inbox(limit=100000)
    task = asyncio.create_task(b.driver.run(inbox, b.clock))
    await b.advance(seconds)
    return inbox, task


async def _stop(b: Backend, task: asyncio.Task[None]) -> None:
    await b.driver.close()
    await asyncio.wait_for(task, 3.0)


async def test_it_is_a_flight_controller_and_reports_the_rate_profile(fc: Backend) -> None:
    assert isinstance(fc.driver, FlightController)
    info = await fc.driver.start()
    try:
        expected = {k: getattr(fc.cfg.rates, k) for k in RATE_PROFILE_KEYS}
        assert {k: info["rate_profile"][k] for k in RATE_PROFILE_KEYS} == expected
    finally:
        await fc.driver.close()


async def test_imu_at_rest_in_si_on_body_flu_at_about_its_rate(fc: Backend) -> None:
    await fc.driver.start()
    inbox, task = await _running(fc, 1.0)
    await _stop(fc, task)
    _, imu, _ = inbox.drain()
    rate = fc.cfg.drivers.fc.imu_rate_hz
    # the lower bound catches a link that polls the IMU far too seldom; a real-time
    # firmware on a loaded VM answers fewer (SITL: 46 of 150 in a minute when this VM ran
    # at a quarter of its speed, for this tree and the one before it alike)
    assert 0.25 * rate <= len(imu) <= 1.1 * rate + 2, len(imu)
    assert all(b.t > a.t for a, b in itertools.pairwise(imu))
    for s in imu:
        assert len(s.gyro) == 3 and len(s.accel) == 3
        assert all(isinstance(v, float) and math.isfinite(v) for v in (*s.gyro, *s.accel))
    last = imu[-1]
    assert max(abs(v) for v in last.gyro) < 0.1  # rad/s, resting
    assert last.accel[2] == pytest.approx(GRAVITY, abs=0.3)  # +g on body z, level
    assert abs(last.accel[0]) < 0.3 and abs(last.accel[1]) < 0.3
    assert all(isinstance(v, int) for v in fc.driver.stats.values())


async def _status_after(fc: Backend, frame: list[int], seconds: float) -> FcStatus | None:
    fc.driver.set_rc(frame)
    inbox, task = await _running(fc, seconds)
    status = inbox.fc_status
    await _stop(fc, task)
    return status


async def test_a_disarmed_frame_keeps_it_disarmed_and_the_link_up(fc: Backend) -> None:
    await fc.driver.start()
    encoder = RcEncoder(fc.cfg.rates, fc.cfg.drivers.fc)
    status = await _status_after(fc, encoder.encode(0.0, [0.0, 0.0, 0.0], armed=False), 1.0)
    assert status is not None and status.link_ok and not status.armed


async def test_an_armed_frame_with_throttle_low_arms_it(fc: Backend) -> None:
    """The RC channels reach the FC: the arm switch on, throttle low, sticks centred."""
    if fc.name == "sitl":
        # a fresh firmware clears BOOTGRACE, RXLOSS and CALIB only after ~7 s of RC and
        # state packets; arming against it: tests/test_sitl_signs.py
        pytest.skip("arming the firmware: tests/test_sitl_signs.py")
    await fc.driver.start()
    encoder = RcEncoder(fc.cfg.rates, fc.cfg.drivers.fc)
    fc.driver.set_rc(encoder.encode(0.0, [0.0, 0.0, 0.0], armed=False))
    inbox, task = await _running(fc, 0.5)
    fc.driver.set_rc(encoder.encode(0.0, [0.0, 0.0, 0.0], armed=True))
    deadline = fc.clock.now() + 3.0
    while fc.clock.now() < deadline:
        await fc.advance(0.1)
        status = inbox.fc_status
        if status is not None and status.armed:
            break
    await _stop(fc, task)
    assert status is not None and status.armed, status


async def test_run_returns_once_closed_and_close_is_safe_twice(fc: Backend) -> None:
    await fc.driver.start()
    _, task = await _running(fc, 0.2)
    await _stop(fc, task)
    await fc.driver.close()
    assert task.done() and task.exception() is None
