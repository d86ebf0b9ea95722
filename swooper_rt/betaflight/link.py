"""The Betaflight flight-controller link over MSP (serial device or ``socket://host:port``).

:class:`BetaflightLink` implements :class:`~swooper_rt.drivers.base.FlightController`
on an :class:`~swooper_rt.betaflight.transport.MspTransport` (one request in flight at a
time, the FC's one command per serial-task run). Its scheduler (:meth:`run`) sends
MSP_SET_RAW_RC at ``rc_rate_hz`` with the latest channels given to
:meth:`set_rc` (nothing before the first call: the driver never invents
channels) and polls RAW_IMU at ``imu_rate_hz``; ATTITUDE, ANALOG and STATUS_EX
ride along in the same transaction (MSP_MULTIPLE_MSP) when they are due.

Units are converted here and nowhere else (signs measured on Betaflight 4.6
SITL, docs/betaflight.md): RAW_IMU gyro LSB / ``gyro_lsb_per_dps`` -> rad/s and
RAW_IMU acc LSB / ``acc_1g_lsb`` * g -> m/s^2, both already on body FLU axes;
ATTITUDE roll right-down positive (= project roll), pitch nose-up positive
(= -project pitch), yaw clockwise heading (= -project yaw).

Receiver setups (``receiver``):

- ``msp``: feature RX_MSP, MSP is the receiver. When SET_RAW_RC frames stop for
  150 ms the FC enters its own failsafe (configure ``failsafe_procedure``).
- ``msp_override``: a safety pilot's receiver is the real receiver and the MSP
  OVERRIDE mode on one of its switches hands the masked channels to MSP. When
  frames stop, Betaflight 4.5/4.6 holds the last MSP values, so the daemon is
  not its own failsafe there: the pilot's override switch and arm switch are.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Mapping, Sequence
from typing import Any

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.channels import MAX_RC_CHANNELS, clamp_channel_us
from swooper_rt.betaflight.msp import BoxId, Cmd, MspFrame
from swooper_rt.betaflight.setup import setup_problems
from swooper_rt.betaflight.transport import MspError, MspTimeout, MspTransport
from swooper_rt.clock import Clock
from swooper_rt.config import Config, FcDriverConfig, RateProfileConfig
from swooper_rt.drivers.base import DriverError
from swooper_rt.frames import GRAVITY
from swooper_rt.samples import FcStatus, ImuSample, Inbox

LINK_LOST_AFTER = 3
"""Consecutive failed transactions (each after its retries) that mark the link lost."""


def gyro_to_rad_s(raw: Sequence[int], lsb_per_dps: float) -> tuple[float, float, float]:
    """RAW_IMU gyro (LSB, Betaflight axes = body FLU) -> rad/s body FLU."""
    x, y, z = raw
    return (
        math.radians(x / lsb_per_dps),
        math.radians(y / lsb_per_dps),
        math.radians(z / lsb_per_dps),
    )


def acc_to_m_s2(raw: Sequence[int], lsb_per_g: float) -> tuple[float, float, float]:
    """RAW_IMU acc (LSB, body FLU axes) -> specific force m/s^2 body FLU (+g on z when level)."""
    k = GRAVITY / lsb_per_g
    x, y, z = raw
    return (x * k, y * k, z * k)


def attitude_to_rad(a: msp.Attitude) -> tuple[float, float, float]:
    """MSP_ATTITUDE -> project (roll, pitch, yaw) in rad, ZYX, yaw wrapped to [-pi, pi)."""
    yaw = -math.radians(a.yaw_deg)
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return (math.radians(a.roll_decideg / 10.0), -math.radians(a.pitch_decideg / 10.0), yaw)


def decode_multiple(payload: bytes, cmds: Sequence[int]) -> dict[int, bytes]:
    """MSP_MULTIPLE_MSP reply -> payload per command (u8 length + data each, in request order)."""
    out: dict[int, bytes] = {}
    off = 0
    for cmd in cmds:
        if off >= len(payload):
            break
        n = payload[off]
        if off + 1 + n > len(payload):
            raise msp.MspDecodeError("MULTIPLE_MSP: truncated sub-reply")
        out[cmd] = payload[off + 1 : off + 1 + n]
        off += 1 + n
    return out


class BetaflightLink:
    """MSP link to a Betaflight FC; see the module docstring for what it sends when.

    ``expected_rates`` (the config's rate profile) makes :meth:`start` refuse
    an FC whose RC_TUNING disagrees with it.
    """

    def __init__(
        self, cfg: FcDriverConfig, expected_rates: RateProfileConfig | None = None
    ) -> None:
        self.cfg = cfg
        self.expected_rates = expected_rates
        self.transport = MspTransport(cfg.port, cfg.baudrate, cfg.request_timeout_s, cfg.retries)
        self._channels: tuple[int, ...] | None = None
        self._rc_fresh = False
        self._failures = 0
        self._link_ok = True
        self._multiple_ok = True
        self.info: dict[str, Any] = {}
        self.arm_box_index: int | None = None
        self.failsafe_box_index: int | None = None
        self.override_box_index: int | None = None
        self.last_status: msp.Status | None = None
        self.last_attitude: tuple[float, float, float] | None = None
        self.last_battery_v: float | None = None
        self._counts: dict[str, int] = {
            "decode_errors": 0,
            "rc_sent": 0,
            "rc_late": 0,
            "rc_clamped": 0,
            "imu_samples": 0,
            "imu_late": 0,
            "status_updates": 0,
            "link_lost": 0,
        }

    # ------------------------------------------------------------------ transport

    async def open(self) -> None:
        """Open the serial device or socket (DriverError when it cannot be opened)."""
        await self.transport.open()

    @property
    def connected(self) -> bool:
        """Whether the port is open (False after :meth:`close` or when the device went away)."""
        return self.transport.connected

    async def request(
        self,
        cmd: int,
        payload: bytes = b"",
        timeout_s: float | None = None,
        retries: int | None = None,
    ) -> MspFrame:
        """One MSP command and its reply (:meth:`MspTransport.request
        <swooper_rt.betaflight.transport.MspTransport.request>`)."""
        return await self.transport.request(cmd, payload, timeout_s, retries)

    async def close(self) -> None:
        """Close the port (safe to call twice). Sends nothing: the FC's failsafe takes over."""
        await self.transport.close()

    # ------------------------------------------------------------------ handshake

    async def start(self) -> Mapping[str, Any]:
        """Connect, :meth:`identify` the FC and refuse it when
        :func:`~swooper_rt.betaflight.setup.setup_problems` finds any.

        Returns the :meth:`identify` mapping. Raises DriverError naming every
        reason the FC must not be flown by swooper-rt as configured.
        """
        await self.open()
        try:
            info = await self.identify()
        except (msp.MspDecodeError, MspError) as e:
            await self.close()
            raise DriverError(f"fc: handshake failed: {e}") from e
        except DriverError:
            await self.close()
            raise
        problems = setup_problems(info, self.cfg, self.expected_rates)
        if problems:
            await self.close()
            raise DriverError("fc: " + "; ".join(problems))
        return info

    async def identify(self) -> dict[str, Any]:
        """Read what the FC is and how it is set up (no judgement; the link must be open).

        Keys: api_version ("1.47"), variant ("BTFL"), board ("SITL", ...),
        features (names), features_mask, box_ids (permanent ids in mode-flag
        order), arm_box_index, failsafe_box_index, override_box_index,
        mode_ranges, rc_tuning (:class:`~swooper_rt.betaflight.msp.RcTuning`),
        rate_profile (``RateProfileConfig`` keyword arguments),
        arming_disable_flags (names), armed. Raises DriverError when the FC
        does not run Betaflight.
        """
        api = msp.decode_api_version((await self.request(Cmd.API_VERSION)).payload)
        variant = msp.decode_fc_variant((await self.request(Cmd.FC_VARIANT)).payload)
        if variant != "BTFL":
            raise DriverError(f"fc: flight controller firmware is {variant!r}, not Betaflight")
        board = msp.decode_board_info((await self.request(Cmd.BOARD_INFO)).payload)
        box_ids = msp.decode_box_ids((await self.request(Cmd.BOXIDS)).payload)

        def index(box: int) -> int | None:
            return box_ids.index(box) if box in box_ids else None

        self.arm_box_index = index(BoxId.ARM)
        self.failsafe_box_index = index(BoxId.FAILSAFE)
        self.override_box_index = index(BoxId.MSP_OVERRIDE)
        tuning = msp.decode_rc_tuning((await self.request(Cmd.RC_TUNING)).payload)
        status = msp.decode_status((await self.request(Cmd.STATUS_EX)).payload)
        self.last_status = status
        features = msp.decode_feature_config((await self.request(Cmd.FEATURE_CONFIG)).payload)
        ranges = msp.decode_mode_ranges((await self.request(Cmd.MODE_RANGES)).payload)
        self.info = {
            "api_version": api.text,
            "variant": variant,
            "board": board,
            "features": msp.feature_names(features),
            "features_mask": features,
            "box_ids": box_ids,
            "arm_box_index": self.arm_box_index,
            "failsafe_box_index": self.failsafe_box_index,
            "override_box_index": self.override_box_index,
            "mode_ranges": ranges,
            "rc_tuning": tuning,
            "rate_profile": tuning.rate_profile_fields(),
            "arming_disable_flags": status.arming_disable_names,
            "armed": self.arm_box_index is not None and status.box_active(self.arm_box_index),
        }
        return self.info

    # ------------------------------------------------------------------ commands

    @property
    def channels(self) -> tuple[int, ...] | None:
        """The latest channels (µs, clamped) the link sends, None before the first
        :meth:`set_rc`."""
        return self._channels

    def set_rc(self, channels_us: Sequence[int]) -> None:
        """Latest RC channels (µs, FC channel order), clamped. Channels that changed go out
        as the scheduler's next transaction; unchanged ones are repeated at ``rc_rate_hz``."""
        if not 1 <= len(channels_us) <= MAX_RC_CHANNELS:
            raise ValueError(f"fc: 1..{MAX_RC_CHANNELS} channels, got {len(channels_us)}")
        channels = tuple(clamp_channel_us(c) for c in channels_us)
        if channels != tuple(channels_us):
            self._counts["rc_clamped"] += 1
        if channels != self._channels:
            self._rc_fresh = True
        self._channels = channels

    async def send_rc(self) -> bool:
        """Send the latest channels now (False when :meth:`set_rc` was never called)."""
        if self._channels is None:
            return False
        self._rc_fresh = False
        await self.request(Cmd.SET_RAW_RC, msp.encode_set_raw_rc(self._channels))
        self._counts["rc_sent"] += 1
        return True

    async def read_rc(self) -> tuple[int, ...]:
        """The FC's current RC channels (MSP_RC, internal order R, P, Y, T, AUX1..)."""
        return msp.decode_rc((await self.request(Cmd.RC)).payload)

    async def read_imu(self, clock: Clock) -> ImuSample:
        """One RAW_IMU poll as an :class:`ImuSample` (timestamp: midpoint of the transaction)."""
        t0 = clock.now()
        frame = await self.request(Cmd.RAW_IMU)
        return self._imu_sample(frame.payload, (t0 + clock.now()) / 2)

    def _imu_sample(self, payload: bytes, t: float) -> ImuSample:
        raw = msp.decode_raw_imu(payload)
        sample = ImuSample(
            t=t,
            gyro=gyro_to_rad_s(raw.gyro, self.cfg.gyro_lsb_per_dps),
            accel=acc_to_m_s2(raw.acc, self.cfg.acc_1g_lsb),
        )
        self._counts["imu_samples"] += 1
        return sample

    async def poll(self, cmds: Sequence[int]) -> dict[int, bytes]:
        """Payload per command of several reply-only commands, read in one transaction.

        Uses MSP_MULTIPLE_MSP; falls back to one request per command (for good)
        when the FC refuses it.
        """
        if len(cmds) > 1 and self._multiple_ok:
            try:
                frame = await self.request(Cmd.MULTIPLE_MSP, bytes(cmds))
            except MspError as e:
                if isinstance(e, MspTimeout):
                    raise
                self._multiple_ok = False
            else:
                return decode_multiple(frame.payload, cmds)
        return {c: (await self.request(c)).payload for c in cmds}

    # ------------------------------------------------------------------ scheduler

    def _status(self, t: float) -> FcStatus:
        s = self.last_status
        flags = s.arming_disable_names if s is not None else ()
        armed = bool(
            s is not None and self.arm_box_index is not None and s.box_active(self.arm_box_index)
        )
        failsafe = "FAILSAFE" in flags or bool(
            s is not None
            and self.failsafe_box_index is not None
            and s.box_active(self.failsafe_box_index)
        )
        return FcStatus(
            t=t,
            armed=armed,
            arming_disable_flags=flags,
            battery_v=self.last_battery_v,
            failsafe=failsafe,
            link_ok=self._link_ok,
            attitude=self.last_attitude,
        )

    def _apply(self, cmd: int, payload: bytes, t: float, inbox: Inbox) -> None:
        if cmd == Cmd.RAW_IMU:
            inbox.put_imu(self._imu_sample(payload, t))
        elif cmd == Cmd.ATTITUDE:
            self.last_attitude = attitude_to_rad(msp.decode_attitude(payload))
        elif cmd == Cmd.ANALOG:
            self.last_battery_v = msp.decode_analog(payload).battery_v
        elif cmd == Cmd.STATUS_EX:
            self.last_status = msp.decode_status(payload)
            self._counts["status_updates"] += 1

    def _transaction_ok(self, inbox: Inbox, t: float) -> None:
        self._failures = 0
        if not self._link_ok:
            self._link_ok = True
            inbox.put_fc_status(self._status(t))

    def _transaction_failed(self, inbox: Inbox, t: float) -> None:
        self._failures += 1
        if self._link_ok and self._failures >= LINK_LOST_AFTER:
            self._link_ok = False
            self._counts["link_lost"] += 1
            inbox.put_fc_status(self._status(t))

    async def run(self, inbox: Inbox, clock: Clock) -> None:
        """Scheduler task: RC at ``rc_rate_hz`` and whenever :meth:`set_rc` changed it, IMU at
        ``imu_rate_hz`` (+ the slower reads).

        Deadlines are absolute; a slot missed by more than a period is skipped
        and counted (``rc_late``, ``imu_late``). Errors of one transaction are
        counted and the loop goes on; ``LINK_LOST_AFTER`` failures in a row
        report ``FcStatus(link_ok=False)`` and a good transaction restores it.
        Returns when the connection closes.
        """
        cfg = self.cfg
        periods = {
            "rc": 1.0 / cfg.rc_rate_hz,
            Cmd.RAW_IMU: 1.0 / cfg.imu_rate_hz,
            Cmd.ATTITUDE: 1.0 / cfg.attitude_rate_hz if cfg.attitude_rate_hz > 0 else 0.0,
            Cmd.ANALOG: 1.0 / cfg.analog_rate_hz if cfg.analog_rate_hz > 0 else 0.0,
            Cmd.STATUS_EX: 1.0 / cfg.status_rate_hz if cfg.status_rate_hz > 0 else 0.0,
        }
        now = clock.now()
        due = {k: now for k, p in periods.items() if p > 0}
        task = asyncio.current_task()
        while not self.transport.closed:
            if task is not None and task.cancelling():
                # Python 3.11's wait_for can swallow a cancel that arrives as its reply
                # does; the request counter still shows it, so honour it here
                raise asyncio.CancelledError
            now = clock.now()
            if not self.transport.connected:
                if self._link_ok:
                    self._link_ok = False
                    self._counts["link_lost"] += 1
                    inbox.put_fc_status(self._status(now))
                return
            try:
                if self._rc_fresh or now >= due["rc"]:
                    due["rc"] = (
                        now + periods["rc"]
                        if self._rc_fresh
                        else self._advance(due["rc"], periods["rc"], now, "rc_late")
                    )
                    if await self.send_rc():
                        self._transaction_ok(inbox, clock.now())
                    continue
                reads = [k for k, t_due in due.items() if k != "rc" and now >= t_due]
                if reads:
                    if Cmd.RAW_IMU in reads:
                        reads.remove(Cmd.RAW_IMU)
                        reads.insert(0, Cmd.RAW_IMU)
                    for k in reads:
                        late = "imu_late" if k == Cmd.RAW_IMU else ""
                        due[k] = self._advance(due[k], periods[k], now, late)
                    t0 = clock.now()
                    payloads = await self.poll(reads)
                    t = (t0 + clock.now()) / 2
                    for k, payload in payloads.items():
                        try:
                            self._apply(k, payload, t, inbox)
                        except msp.MspDecodeError:
                            self._counts["decode_errors"] += 1
                    if Cmd.STATUS_EX in payloads or Cmd.ANALOG in payloads:
                        inbox.put_fc_status(self._status(t))
                    self._transaction_ok(inbox, clock.now())
                    continue
            except msp.MspDecodeError:
                self._counts["decode_errors"] += 1
                continue
            except MspTimeout:
                self._transaction_failed(inbox, clock.now())
                continue
            except MspError:
                continue
            except DriverError:
                continue
            await clock.sleep_until(min(due.values()))

    def _advance(self, t_due: float, period: float, now: float, late_counter: str) -> float:
        nxt = t_due + period
        if nxt <= now:
            if late_counter:
                self._counts[late_counter] += 1
            nxt = now + period
        return nxt

    @property
    def stats(self) -> Mapping[str, int]:
        """Link counters plus the transport's (requests, replies, ...; the parser's prefixed
        ``msp_``)."""
        return {**self.transport.stats, **self._counts}


def build(cfg: Config, plant: object = None) -> BetaflightLink:
    """The ``msp`` kind of ``drivers.fc``: the link refuses to start when the FC's rate profile
    differs from the config's (the inverse rate curves would command the wrong rates)."""
    return BetaflightLink(cfg.drivers.fc, cfg.rates)
