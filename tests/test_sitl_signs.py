"""Command-side signs against the real Betaflight 4.6 mixer (SITL, QUADX, default motor direction).

Motor numbering (Betaflight QUADX): M1 rear right, M2 front right, M3 rear
left, M4 front left; default direction M1/M4 spin clockwise seen from above,
M2/M3 counter-clockwise. So, as torques on the body in FLU:

- roll  (about +x, right side down): (M3 + M4) - (M1 + M2) > 0
- pitch (about +y, nose down):       (M1 + M3) - (M2 + M4) > 0
- yaw   (about +z, nose left):       (M1 + M4) - (M2 + M3) > 0  (clockwise props speed up)

Each case arms a fresh PID state (disarm, arm at throttle low), raises the
throttle, applies a stimulus for 0.25 s and reads the motors. Needs the
``sitl`` extra; skipped without it.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator

import numpy as np
import pytest

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.link import BetaflightLink
from swooper_rt.betaflight.msp import Cmd
from swooper_rt.betaflight.rc import RcEncoder
from swooper_rt.betaflight.sitl import MspClient, SimState, SitlRig, find_sitl_binary
from swooper_rt.clock import WallClock
from swooper_rt.config import FcDriverConfig, RateProfileConfig
from swooper_rt.samples import Inbox

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(find_sitl_binary() is None, reason="Betaflight SITL not installed"),
]

RATE = 1.0
"""Stimulus body rate, rad/s."""
THROTTLE = 0.3


def torque_indicators(m: tuple[float, ...]) -> np.ndarray:
    """Motor differences -> (roll, pitch, yaw) torque sign indicators in FLU (see module doc)."""
    m1, m2, m3, m4 = m
    return np.array([(m3 + m4) - (m1 + m2), (m1 + m3) - (m2 + m4), (m1 + m4) - (m2 + m3)])


class Pilot:
    """Runs the link and flies one stimulus at a time."""

    def __init__(self, rig: SitlRig, link: BetaflightLink, encoder: RcEncoder) -> None:
        self.rig, self.link, self.encoder = rig, link, encoder
        self.inbox = Inbox()

    def status(self) -> msp.Status:
        assert self.link.last_status is not None
        return self.link.last_status

    async def wait(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, f"{what}: {self.status().arming_disable_names}"
            await asyncio.sleep(0.05)

    def armed(self) -> bool:
        assert self.link.arm_box_index is not None
        return self.status().box_active(self.link.arm_box_index)

    async def disarm(self) -> None:
        self.rig.bridge.set_state(SimState())
        self.link.set_rc(self.encoder.encode(0.0, np.zeros(3), armed=False))
        await self.wait(lambda: not self.armed(), 2.0, "disarm")

    async def arm(self, attempts: int = 3) -> None:
        """Arm at throttle low. A transient flag (the SITL's clock jitters, so RXLOSS can
        flicker) latches ARM_SWITCH; then switch off and try again."""
        for attempt in range(attempts):
            await self.disarm()
            await self.wait(
                lambda: not self.status().arming_disable_names, 15.0, "arming flags stay set"
            )
            frame = self.encoder.encode(0.0, np.zeros(3), armed=False)
            frame[self.link.cfg.arm_channel] = self.link.cfg.arm_us
            self.link.set_rc(frame)
            try:
                await self.wait(self.armed, 1.0, "does not arm")
                return
            except AssertionError:
                if attempt == attempts - 1:
                    raise

    async def inputs_reached(self, frame: list[int], gyro: np.ndarray) -> None:
        """Until the firmware reads the stimulus' sticks (MSP_RC) and gyro (RAW_IMU): on a
        loaded host one can reach it well before the other, and the rate error between
        them would count as the stimulus' response."""
        sticks = (frame[0], frame[1], frame[3])  # AETR -> the firmware's R, P, Y

        async def arrived() -> bool:
            rc = msp.decode_rc((await self.link.request(Cmd.RC)).payload)
            raw = msp.decode_raw_imu((await self.link.request(Cmd.RAW_IMU)).payload)
            measured = np.radians(np.array(raw.gyro) / 16.384)
            return rc[:3] == sticks and bool(np.all(np.abs(measured - gyro) < 0.05))

        deadline = time.monotonic() + 2.0
        while not await arrived():
            assert time.monotonic() < deadline, "the stimulus did not reach the firmware"
            await asyncio.sleep(0.01)

    async def respond(self, rates: np.ndarray, gyro: np.ndarray) -> np.ndarray:
        """Torque indicators 0.25 s after ``rates`` and ``gyro`` reached the firmware."""
        return (await self.respond_over_time(rates, gyro))[0]

    async def respond_over_time(
        self, rates: np.ndarray, gyro: np.ndarray, early_s: float = 0.25, late_s: float = 0.5
    ) -> tuple[np.ndarray, np.ndarray]:
        """Torque indicators ``early_s`` and ``late_s`` after the stimulus reached the
        firmware (no physics: the I-term integrates any rate error, so the indicator grows
        unless setpoint and gyro agree).

        Exactly zero on every axis at both times means no motor packet reflected the
        stimulus (a realtime stall of the firmware on a busy host, seen once in CI), not a
        sign: that is flown once more. A wrong sign is non-zero and never retried."""
        for _ in range(2):
            early, late = await self._respond_once(rates, gyro, early_s, late_s)
            if np.any(early != 0.0) or np.any(late != 0.0):
                break
        return early, late

    async def _respond_once(
        self, rates: np.ndarray, gyro: np.ndarray, early_s: float, late_s: float
    ) -> tuple[np.ndarray, np.ndarray]:
        await self.arm()
        self.link.set_rc(self.encoder.encode(THROTTLE, np.zeros(3), armed=True))
        await asyncio.sleep(0.15)
        self.rig.bridge.set_state(SimState(gyro=gyro))
        frame = self.encoder.encode(THROTTLE, rates, armed=True)
        self.link.set_rc(frame)
        await self.inputs_reached(frame, gyro)
        t0 = time.monotonic()
        await asyncio.sleep(early_s)
        early = torque_indicators(self.rig.bridge.motors)
        await asyncio.sleep(max(0.0, t0 + late_s - time.monotonic()))
        late = torque_indicators(self.rig.bridge.motors)
        await self.disarm()
        return early, late


@pytest.fixture
async def pilot(rig: SitlRig) -> AsyncIterator[Pilot]:
    cfg = FcDriverConfig(
        port=rig.url, acc_1g_lsb=256.0, imu_rate_hz=10.0, status_rate_hz=20.0, retries=2
    )
    link = BetaflightLink(cfg, expected_rates=RateProfileConfig())
    await link.start()
    task = asyncio.create_task(link.run(Inbox(), WallClock()))
    p = Pilot(rig, link, RcEncoder(RateProfileConfig(), cfg))
    await asyncio.sleep(0.2)
    yield p
    if link.connected:
        await p.disarm()
    await link.close()
    await task


async def test_arms_and_motors_follow_throttle(pilot: Pilot) -> None:
    await pilot.arm()
    assert pilot.armed()
    levels = []
    for throttle in (0.1, 0.4):
        pilot.link.set_rc(pilot.encoder.encode(throttle, np.zeros(3), armed=True))
        await asyncio.sleep(0.2)
        levels.append(pilot.rig.bridge.wait_motors())
        bridge_m = np.array(levels[-1])
        msp_m = np.array(msp.decode_motor((await pilot.link.request(Cmd.MOTOR)).payload)[:4])
        assert (msp_m - 1000) / 1000 == pytest.approx(bridge_m, abs=0.03)
    assert min(levels[1]) > max(levels[0])
    await pilot.disarm()
    assert not pilot.armed()


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
async def test_rate_command_torque_has_the_flu_sign(pilot: Pilot, axis: int) -> None:
    rates = np.zeros(3)
    rates[axis] = RATE
    ind = await pilot.respond(rates, np.zeros(3))
    assert ind[axis] > 0.1, ind
    ind_neg = await pilot.respond(-rates, np.zeros(3))
    assert ind_neg[axis] < -0.1, ind_neg


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
async def test_gyro_rate_is_opposed(pilot: Pilot, axis: int) -> None:
    gyro = np.zeros(3)
    gyro[axis] = RATE
    ind = await pilot.respond(np.zeros(3), gyro)
    assert ind[axis] < -0.1, ind


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["roll", "pitch", "yaw"])
async def test_commanded_rate_met_by_gyro_needs_no_torque(pilot: Pilot, axis: int) -> None:
    """The encoder's rate and the link's gyro agree: error = setpoint - gyro is zero.

    Open loop the rate error integrates (the indicator grows); matched, only
    the start transient (RC smoothing lags the gyro step) remains and stays
    put. With a sign error on either side the matched error would double.
    The stimulus is a quarter of the sign tests': at 1 rad/s the yaw mixer saturates
    within 50 ms open loop, and a saturated indicator does not grow (measured).
    """
    rates = np.zeros(3)
    rates[axis] = RATE / 4.0
    open_early, open_late = await pilot.respond_over_time(rates, np.zeros(3), 0.1, 0.3)
    m_early, m_late = await pilot.respond_over_time(rates, rates, 0.1, 0.3)
    open_growth = open_late[axis] - open_early[axis]
    assert open_growth > 0.02, (open_early, open_late)
    assert abs(m_late[axis] - m_early[axis]) < 0.3 * open_growth, (m_early, m_late)
    assert abs(m_late[axis]) < 0.6 * abs(open_late[axis]), (m_late, open_late)


async def test_rc_frames_stopping_means_fc_failsafe(pilot: Pilot, rig: SitlRig) -> None:
    """Receiver 'msp': when SET_RAW_RC stops, the FC itself goes RXLOSS -> failsafe -> disarm."""
    await pilot.arm()
    pilot.link.set_rc(pilot.encoder.encode(THROTTLE, np.zeros(3), armed=True))
    await asyncio.sleep(0.3)
    assert pilot.armed()
    await pilot.link.close()
    t_stop = time.monotonic()
    seen: set[str] = set()
    with MspClient(rig.url) as c:
        while True:
            st = msp.decode_status(c.request(Cmd.STATUS_EX).payload)
            seen.update(st.arming_disable_names)
            if not st.box_active(pilot.link.arm_box_index or 0):
                break
            assert time.monotonic() - t_stop < 5.0, "still armed 5 s after RC stopped"
            time.sleep(0.05)
    elapsed = time.monotonic() - t_stop
    print(f"disarmed {elapsed:.2f} s after the last RC frame; flags seen {sorted(seen)}")
    assert "RXLOSS" in seen
    assert elapsed > 0.15
