"""BetaflightLink against a fake FC on a pty pair that speaks MSP through our codec."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import struct
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.link import (
    BetaflightLink,
    MspError,
    acc_to_m_s2,
    attitude_to_rad,
    gyro_to_rad_s,
)
from swooper_rt.betaflight.msp import Cmd
from swooper_rt.clock import WallClock
from swooper_rt.config import FcDriverConfig, RateProfileConfig
from swooper_rt.drivers.base import DriverError, FlightController
from swooper_rt.samples import Inbox

BOX_IDS = (0, 1, 2, 27, 28)
RAW_IMU = msp.RawImu((0, 0, 2048), (164, -328, 16), (0, 0, 0))
ATTITUDE = msp.Attitude(100, -50, 90)
TUNING = msp.RcTuning("ACTUAL", (7, 7, 7), (0, 0, 0), (67, 67, 67), (1998,) * 3, 50, 0, 0, 100, 50)


@dataclass
class FakeFc:
    """A Betaflight-like MSP responder on the master side of a pty.

    It answers one command at a time after ``delay_s`` and records whether a
    second request arrived while one was still unanswered (``overlaps``).
    """

    variant: str = "BTFL"
    board: str = "S7X2"
    features: int = 1 << 14
    box_ids: tuple[int, ...] = BOX_IDS
    mode_ranges: tuple[msp.ModeRange, ...] = (msp.ModeRange(0, 0, 32, 48),)
    raw_imu: msp.RawImu = RAW_IMU
    attitude: msp.Attitude = ATTITUDE
    arming_flags: int = (1 << 2) | (1 << 9)
    mode_flags: int = 0
    delay_s: float = 0.0
    support_multiple: bool = True
    silent: bool = False
    drop_next: int = 0
    corrupt_next: int = 0
    garbage: bytes = b""
    rc: list[int] = field(default_factory=lambda: [1500] * 8)
    received: list[int] = field(default_factory=list)
    overlaps: int = 0

    def __post_init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        self.path = os.ttyname(self.slave)
        self.parser = msp.MspParser()
        self._queue: asyncio.Queue[msp.MspFrame] = asyncio.Queue()
        self._outstanding = 0
        self._task: asyncio.Task[None] | None = None

    def start(self) -> FakeFc:
        loop = asyncio.get_running_loop()
        loop.add_reader(self.master, self._readable)
        self._task = asyncio.create_task(self._serve())
        return self

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self.master)
        if self._task is not None:
            self._task.cancel()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _readable(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except OSError:
            return
        for f in self.parser.feed(data):
            if self._outstanding:
                self.overlaps += 1
            self._outstanding += 1
            self._queue.put_nowait(f)

    async def _serve(self) -> None:
        while True:
            f = await self._queue.get()
            if self.delay_s:
                await asyncio.sleep(self.delay_s)
            self._outstanding -= 1
            self.received.append(f.cmd)
            if self.silent:
                continue
            if self.drop_next:
                self.drop_next -= 1
                continue
            reply = self.reply(f)
            if self.corrupt_next:
                self.corrupt_next -= 1
                reply = reply[:-1] + bytes((reply[-1] ^ 0xFF,))
            os.write(self.master, self.garbage + reply)

    def status(self) -> msp.Status:
        return msp.Status(125, 0, 0x23, self.mode_flags, 0, 5, 4, 0, 29, self.arming_flags, 0, 0, 4)

    def payload(self, cmd: int, data: bytes) -> bytes | None:
        table = {
            Cmd.API_VERSION: lambda: b"\x00\x01\x2f",
            Cmd.FC_VARIANT: lambda: self.variant.encode(),
            Cmd.BOARD_INFO: lambda: self.board.encode() + bytes(8),
            Cmd.BOXIDS: lambda: msp.encode_box_ids(self.box_ids),
            Cmd.RC_TUNING: lambda: msp.encode_rc_tuning(TUNING),
            Cmd.STATUS_EX: lambda: msp.encode_status(self.status()),
            Cmd.FEATURE_CONFIG: lambda: struct.pack("<I", self.features),
            Cmd.MODE_RANGES: lambda: msp.encode_mode_ranges(self.mode_ranges),
            Cmd.RAW_IMU: lambda: msp.encode_raw_imu(self.raw_imu),
            Cmd.ATTITUDE: lambda: msp.encode_attitude(self.attitude),
            Cmd.ANALOG: lambda: msp.encode_analog(msp.Analog(168, 0, 0, 0, 1680)),
            Cmd.RC: lambda: msp.encode_u16_list(self.rc),
        }
        if cmd == Cmd.SET_RAW_RC:
            self.rc = list(msp.decode_rc(data))
            return b""
        if cmd == 230 and self.support_multiple:
            out = b""
            for c in data:
                sub = self.payload(c, b"") or b""
                out += bytes((len(sub),)) + sub
            return out
        fn = table.get(cmd)
        return fn() if fn else None

    def reply(self, f: msp.MspFrame) -> bytes:
        p = self.payload(f.cmd, f.payload)
        if p is None:
            return msp.encode(f.cmd, b"", direction="!")
        return msp.encode(f.cmd, p, direction=">")


@pytest.fixture
async def fake() -> FakeFc:
    fc = FakeFc().start()
    yield fc
    fc.close()


def _cfg(path: str, **kw: object) -> FcDriverConfig:
    base = dict(port=path, request_timeout_s=0.05, retries=1, imu_rate_hz=200.0)
    base.update(kw)
    return FcDriverConfig(**base)  # type: ignore[arg-type]


async def test_link_implements_the_protocol(fake: FakeFc) -> None:
    assert isinstance(BetaflightLink(_cfg(fake.path)), FlightController)


async def test_handshake_reports_what_it_learned(fake: FakeFc) -> None:
    link = BetaflightLink(_cfg(fake.path))
    info = await link.start()
    try:
        assert info["api_version"] == "1.47"
        assert info["variant"] == "BTFL"
        assert info["arm_box_index"] == 0
        assert info["arming_disable_flags"] == ("RXLOSS", "BOOTGRACE")
        assert RateProfileConfig(**info["rate_profile"]) == RateProfileConfig()
        assert "RX_MSP" in info["features"]
    finally:
        await link.close()
        await link.close()
    assert fake.received[:2] == [Cmd.API_VERSION, Cmd.FC_VARIANT]


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"variant": "INAV"}, "not Betaflight"),
        ({"features": 1 << 3}, "RX_MSP"),
        ({"mode_ranges": (msp.ModeRange(0, 1, 32, 48),)}, "no ARM mode range on AUX1"),
        ({"mode_ranges": (msp.ModeRange(0, 0, 0, 48),)}, "not disarm_us"),
    ],
)
async def test_handshake_refuses_unsuitable_fc(fake: FakeFc, change: dict, match: str) -> None:
    for k, v in change.items():
        setattr(fake, k, v)
    with pytest.raises(DriverError, match=match):
        await BetaflightLink(_cfg(fake.path)).start()


async def test_msp_override_needs_the_override_box(fake: FakeFc) -> None:
    fake.features = 1 << 3
    with pytest.raises(DriverError, match="MSP OVERRIDE"):
        await BetaflightLink(_cfg(fake.path, receiver="msp_override")).start()
    fake.box_ids = (*BOX_IDS, 50)
    link = BetaflightLink(_cfg(fake.path, receiver="msp_override"))
    info = await link.start()
    assert info["override_box_index"] == len(BOX_IDS)
    await link.close()


async def test_sitl_board_needs_the_sitl_accelerometer_scale(fake: FakeFc) -> None:
    fake.board = "SITL"
    with pytest.raises(DriverError, match="acc_1g_lsb: 256"):
        await BetaflightLink(_cfg(fake.path)).start()
    link = BetaflightLink(_cfg(fake.path, acc_1g_lsb=256.0))
    assert (await link.start())["board"] == "SITL"
    await link.close()


async def test_every_problem_is_named(fake: FakeFc) -> None:
    fake.features = 0
    fake.mode_ranges = ()
    with pytest.raises(DriverError, match=r"RX_MSP.*; no ARM mode range"):
        await BetaflightLink(_cfg(fake.path)).start()


async def test_rate_profile_mismatch_is_refused(fake: FakeFc) -> None:
    expected = replace(RateProfileConfig(), super_rate=(70, 67, 67))
    with pytest.raises(DriverError, match="super_rate"):
        await BetaflightLink(_cfg(fake.path), expected_rates=expected).start()
    link = BetaflightLink(_cfg(fake.path), expected_rates=RateProfileConfig())
    await link.start()
    await link.close()


async def test_unopenable_port_is_a_driver_error() -> None:
    with pytest.raises(DriverError, match="cannot open"):
        await BetaflightLink(_cfg("/nonexistent/tty")).start()


def test_unit_conversions() -> None:
    g = gyro_to_rad_s([164, -328, 16384], 16.384)
    assert g == pytest.approx(np.radians([164 / 16.384, -328 / 16.384, 1000.0]))
    assert acc_to_m_s2([0, 1024, 2048], 2048.0) == pytest.approx([0.0, 4.903325, 9.80665])
    att = attitude_to_rad(msp.Attitude(200, -200, 20))
    assert att == pytest.approx(np.radians([20.0, 20.0, -20.0]))
    assert attitude_to_rad(msp.Attitude(0, 0, 180))[2] == pytest.approx(-math.pi)


async def _run_for(
    link: BetaflightLink, seconds: float, until: Callable[[], bool] = lambda: True
) -> Inbox:
    """Run the link's scheduler for ``seconds``, and on until ``until()`` (at most 10 s)."""
    inbox = Inbox()
    task = asyncio.create_task(link.run(inbox, WallClock()))
    await asyncio.sleep(seconds)
    deadline = time.monotonic() + 10.0
    while not until() and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    await link.close()
    await asyncio.wait_for(task, 2.0)
    return inbox


async def test_scheduler_sends_rc_and_delivers_imu_and_status(fake: FakeFc) -> None:
    link = BetaflightLink(_cfg(fake.path, rc_rate_hz=50.0, imu_rate_hz=100.0))
    await link.start()
    link.set_rc([1600, 1400, 1000, 1500, 1900, 1000, 1000, 1000])
    t0 = time.monotonic()
    inbox = await _run_for(link, 0.5)
    elapsed = time.monotonic() - t0
    _, imu, status = inbox.drain()
    s = link.stats
    # never above the rates; below them only by what a loaded host costs (the pty and this
    # process share the CPU: 38 IMU samples in 0.5 s with the machine's cores saturated);
    # the rates against the firmware itself: tests/test_sitl_link.py
    assert 0.5 * 50 * 0.5 <= s["rc_sent"] <= 50 * elapsed + 2
    assert 0.5 * 100 * 0.5 <= len(imu) <= 100 * elapsed + 2
    assert imu[-1].gyro == pytest.approx(np.radians([164, -328, 16]) / 16.384)
    assert imu[-1].accel == pytest.approx([0.0, 0.0, 9.80665])
    assert all(b.t > a.t for a, b in itertools.pairwise(imu))
    assert fake.rc == [1600, 1400, 1000, 1500, 1900, 1000, 1000, 1000]
    assert status is not None and status.link_ok and not status.armed
    assert status.arming_disable_flags == ("RXLOSS", "BOOTGRACE")
    assert status.battery_v == pytest.approx(16.8)
    assert status.attitude == pytest.approx(np.radians([10.0, 5.0, -90.0]))
    assert fake.overlaps == 0


async def test_never_more_than_one_request_in_flight(fake: FakeFc) -> None:
    fake.delay_s = 0.004
    link = BetaflightLink(_cfg(fake.path, rc_rate_hz=100.0, imu_rate_hz=500.0))
    await link.start()
    link.set_rc([1500] * 8)
    await _run_for(link, 0.4, until=lambda: len(fake.received) > 40)
    assert len(fake.received) > 40
    assert fake.overlaps == 0


async def test_changed_channels_go_out_at_once_unchanged_ones_at_the_rc_rate(
    fake: FakeFc,
) -> None:
    link = BetaflightLink(_cfg(fake.path, rc_rate_hz=2.0, imu_rate_hz=100.0))
    await link.start()
    link.set_rc([1500, 1500, 1000, 1500, 1000, 1000, 1000, 1000])
    inbox = Inbox()
    task = asyncio.create_task(link.run(inbox, WallClock()))
    await asyncio.sleep(0.1)
    latencies = []
    for throttle in (1100, 1200, 1300, 1400):
        t0 = time.monotonic()
        link.set_rc([1500, 1500, throttle, 1500, 1000, 1000, 1000, 1000])
        while fake.rc[2] != throttle:
            await asyncio.sleep(0.001)
        latencies.append(time.monotonic() - t0)
        await asyncio.sleep(0.05)
    sent = link.stats["rc_sent"]
    link.set_rc([1500, 1500, 1400, 1500, 1000, 1000, 1000, 1000])  # unchanged
    await asyncio.sleep(0.2)
    await link.close()
    await asyncio.wait_for(task, 2.0)
    assert max(latencies) < 0.1, latencies  # the 2 Hz keepalive alone: up to 0.5 s
    assert link.stats["rc_sent"] - sent <= 1
    assert fake.overlaps == 0


async def test_no_rc_before_set_rc(fake: FakeFc) -> None:
    link = BetaflightLink(_cfg(fake.path))
    await link.start()
    await _run_for(link, 0.2)
    assert Cmd.SET_RAW_RC not in fake.received
    assert link.stats["rc_sent"] == 0


async def test_armed_flag_follows_the_arm_box(fake: FakeFc) -> None:
    fake.mode_flags = 1 << 0
    fake.arming_flags = 0
    link = BetaflightLink(_cfg(fake.path, status_rate_hz=50.0))
    await link.start()
    inbox = await _run_for(link, 0.2)
    assert inbox.fc_status is not None and inbox.fc_status.armed


async def test_falls_back_when_multiple_msp_is_refused(fake: FakeFc) -> None:
    fake.support_multiple = False
    link = BetaflightLink(_cfg(fake.path, status_rate_hz=20.0))
    await link.start()
    inbox = await _run_for(link, 0.3)
    assert inbox.fc_status is not None and inbox.fc_status.battery_v == pytest.approx(16.8)
    assert Cmd.STATUS_EX in fake.received[6:] and Cmd.ANALOG in fake.received
    assert link.stats["error_replies"] == 1


async def test_retry_after_a_dropped_reply(fake: FakeFc) -> None:
    link = BetaflightLink(_cfg(fake.path, retries=2))
    await link.start()
    fake.drop_next = 1
    assert (await link.request(Cmd.API_VERSION)).payload == b"\x00\x01\x2f"
    assert link.stats["timeouts"] == 1 and link.stats["retries"] == 1
    fake.corrupt_next = 1
    assert (await link.request(Cmd.API_VERSION)).payload == b"\x00\x01\x2f"
    assert link.stats["msp_checksum_errors"] == 1
    with pytest.raises(MspError, match="refused"):
        await link.request(77)
    await link.close()


async def test_garbage_and_corrupt_frames_are_counted_not_fatal(fake: FakeFc) -> None:
    link = BetaflightLink(_cfg(fake.path, retries=3))
    await link.start()
    fake.garbage = b"\x00$M>\xff\xff\xffjunk$X"
    link.set_rc([1500] * 8)
    inbox = await _run_for(link, 0.3)
    assert len(inbox.imu) > 10
    assert link.stats["msp_garbage_bytes"] > 0 and link.stats["msp_oversize"] > 0


async def test_lost_link_is_reported_and_recovers(fake: FakeFc) -> None:
    link = BetaflightLink(_cfg(fake.path, retries=0))
    await link.start()
    link.set_rc([1500] * 8)
    inbox = Inbox()
    task = asyncio.create_task(link.run(inbox, WallClock()))
    await asyncio.sleep(0.1)
    fake.silent = True
    await asyncio.sleep(0.4)
    assert inbox.fc_status is not None and not inbox.fc_status.link_ok
    assert link.stats["link_lost"] == 1
    fake.silent = False
    await asyncio.sleep(0.3)
    assert inbox.fc_status.link_ok
    await link.close()
    await asyncio.wait_for(task, 2.0)


async def test_set_rc_validates_and_clamps(fake: FakeFc) -> None:
    link = BetaflightLink(_cfg(fake.path))
    await link.start()
    with pytest.raises(ValueError):
        link.set_rc([])
    link.set_rc([100, 3000, 1500, 1500])
    assert await link.send_rc()
    assert await link.read_rc() == (885, 2115, 1500, 1500)
    assert link.stats["rc_clamped"] == 1
    await link.close()


async def test_device_gone_ends_run_with_link_lost(fake: FakeFc) -> None:
    link = BetaflightLink(_cfg(fake.path))
    await link.start()
    link.set_rc([1500] * 8)
    inbox = Inbox()
    task = asyncio.create_task(link.run(inbox, WallClock()))
    await asyncio.sleep(0.1)
    fake.close()
    await asyncio.wait_for(task, 2.0)
    assert inbox.fc_status is not None and not inbox.fc_status.link_ok
    assert not link.connected
    with pytest.raises(DriverError):
        await link.request(Cmd.API_VERSION)
    await link.close()


async def test_a_swallowed_cancel_still_stops_the_scheduler(fake: FakeFc) -> None:
    """Python 3.11's ``asyncio.wait_for`` can swallow a cancel that arrives together with
    the reply; the scheduler must still stop at its next slot (a shutdown against the SITL
    once waited 2 s for it)."""
    link = BetaflightLink(_cfg(fake.path, rc_rate_hz=100.0, request_timeout_s=0.5))
    await link.start()
    link.set_rc([1500] * 8)
    fake.delay_s = 0.05  # the scheduler is always waiting on a reply
    real_send_rc, real_poll = link.send_rc, link.poll

    async def send_rc_swallowing_cancel() -> bool:
        try:
            return await real_send_rc()
        except asyncio.CancelledError:
            return True  # what the 3.11 race looks like from here

    async def poll_swallowing_cancel(cmds):  # type: ignore[no-untyped-def]
        try:
            return await real_poll(cmds)
        except asyncio.CancelledError:
            return {}

    link.send_rc = send_rc_swallowing_cancel  # type: ignore[method-assign]
    link.poll = poll_swallowing_cancel  # type: ignore[method-assign]
    task = asyncio.create_task(link.run(Inbox(), WallClock()))
    await asyncio.sleep(0.2)
    task.cancel()
    done, _ = await asyncio.wait([task], timeout=1.0)
    try:
        assert task in done, "the scheduler ignored its cancel"
        assert task.cancelled()
    finally:
        await link.close()
        if not task.done():
            await asyncio.wait([task], timeout=2.0)
