"""An MSP-speaking Betaflight FC backed by the twin's simulated FC (wire-level HIL).

:class:`MspFcServer` answers the MSP subset swooper-rt's link uses, in
Betaflight's units, signs and payload layouts (the exact inverse of the edge
conversion in :mod:`swooper_rt.betaflight.link`):

- RAW_IMU: gyro ``deg/s * gyro_lsb_per_dps`` and acc ``f / g * acc_1g_lsb``
  (i16, body FLU axes as the link reads them), from the twin's IMU model;
- ATTITUDE: roll 0.1 deg right-down positive, pitch 0.1 deg nose-up positive,
  yaw whole-degree heading 0..359 clockwise;
- STATUS / STATUS_EX: ARM box bit, arming-disable flags of the simulated FC
  (4.6 layout: 29 flags, ARM_SWITCH the last), ANALOG, MOTOR, RC, RC_TUNING
  (the config's rate profile), BOXIDS / BOXNAMES, MODE_RANGES (ARM on the
  configured AUX channel), FEATURE_CONFIG (RX_MSP, AIRMODE, ANTI_GRAVITY),
  MULTIPLE_MSP, and SET_RAW_RC feeding the simulated FC's receiver.

Unknown commands get an MSP error reply (``$M!``), as Betaflight does; a
reply is always in the MSP version it was asked in.

Receiver failsafe (RX_MSP): no SET_RAW_RC for ``RX_LOSS_S`` -> stage 1
(sticks centred, throttle low, arm held), then after ``FAILSAFE_DELAY_S``
stage 2 with procedure DROP (disarm).

:class:`SerialTask` is the FC's serial task on a byte stream (the master side
of a pty): every :meth:`SerialTask.run_once` reads what arrived and handles at
most one command, like Betaflight's one command per port per task run; the
caller runs it at ``serial_update_rate_hz``.
"""

from __future__ import annotations

import errno
import math
import os
import struct
from collections import deque
from collections.abc import Callable, Sequence

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.channels import RC_VALID_MAX_US, RC_VALID_MIN_US
from swooper_rt.betaflight.msp import BoxId, Cmd, ModeRange, MspFrame
from swooper_rt.config import Config
from swooper_rt.frames import GRAVITY
from swooper_rt.hil.twin import Twin
from swooper_rt.rotations import quat_to_euler_zyx

API_VERSION = msp.ApiVersion(0, 1, 47)
FIRMWARE_VERSION = (4, 6, 0)
BOARD_ID = "TWIN"
TARGET_NAME = "SWOOPER_TWIN"
ARMING_DISABLE_COUNT = 29
"""Betaflight 4.6 has 29 arming-disable flags; ARM_SWITCH is bit 28."""
BOXES: tuple[tuple[int, str], ...] = (
    (BoxId.ARM, "ARM"),
    (BoxId.ANGLE, "ANGLE"),
    (BoxId.FAILSAFE, "FAILSAFE"),
    (BoxId.AIRMODE, "AIR MODE"),
)
FEATURES = ("RX_MSP", "AIRMODE", "ANTI_GRAVITY")
READ_COMMANDS = frozenset(
    (Cmd.API_VERSION, Cmd.FC_VARIANT, Cmd.FC_VERSION, Cmd.BOARD_INFO, Cmd.BOXIDS, Cmd.BOXNAMES,
     Cmd.RC_TUNING, Cmd.FEATURE_CONFIG, Cmd.MODE_RANGES, Cmd.STATUS, Cmd.STATUS_EX, Cmd.RAW_IMU,
     Cmd.ATTITUDE, Cmd.ANALOG, Cmd.MOTOR, Cmd.RC)
)  # fmt: skip
"""Commands without side effects: the ones MULTIPLE_MSP may bundle."""
MSP_MAX_REPLY = 255
RX_LOSS_S = 0.15
FAILSAFE_DELAY_S = 1.5
CYCLE_TIME_US = 125
I16 = (-32768, 32767)


def clamp_i16(v: float) -> int:
    """Round to the nearest integer and saturate to the i16 range."""
    return int(min(I16[1], max(I16[0], round(v))))


def raw_gyro(gyro_radps: Sequence[float], lsb_per_dps: float) -> tuple[int, int, int]:
    """Body rates (rad/s, FLU) -> RAW_IMU gyro LSB as Betaflight reports them."""
    g = [clamp_i16(math.degrees(w) * lsb_per_dps) for w in gyro_radps]
    return g[0], g[1], g[2]


def raw_acc(specific_force: Sequence[float], acc_1g_lsb: float) -> tuple[int, int, int]:
    """Specific force (m/s^2, body FLU; +g on z when level) -> RAW_IMU acc LSB."""
    a = [clamp_i16(f / GRAVITY * acc_1g_lsb) for f in specific_force]
    return a[0], a[1], a[2]


def msp_attitude(roll: float, pitch: float, yaw: float) -> msp.Attitude:
    """Project ZYX angles (rad; pitch nose-down positive, yaw counter-clockwise positive)
    -> MSP_ATTITUDE (roll 0.1 deg, pitch 0.1 deg nose-up positive, heading deg 0..359)."""
    heading = round(-math.degrees(yaw)) % 360
    return msp.Attitude(
        clamp_i16(math.degrees(roll) * 10.0), clamp_i16(-math.degrees(pitch) * 10.0), heading
    )


def rc_tuning_of(cfg: Config) -> msp.RcTuning:
    """The config's rate profile as the FC's MSP_RC_TUNING reply."""
    r = cfg.rates
    return msp.RcTuning(
        rates_type=r.rates_type,
        rc_rate=tuple(int(v) for v in r.rc_rate),  # type: ignore[arg-type]
        expo=tuple(int(v) for v in r.expo),  # type: ignore[arg-type]
        super_rate=tuple(int(v) for v in r.super_rate),  # type: ignore[arg-type]
        rate_limit=tuple(int(v) for v in r.rate_limit),  # type: ignore[arg-type]
        thr_mid=r.thr_mid,
        thr_expo=r.thr_expo,
        throttle_limit_type=0,
        throttle_limit_percent=100,
        thr_hover=r.thr_hover,
    )


def internal_rc_order(channels_us: Sequence[int], channel_map: str) -> tuple[int, ...]:
    """SET_RAW_RC channels (``channel_map`` order for the first four) -> MSP_RC's
    internal order roll, pitch, yaw, throttle, AUX1.."""
    idx = {c: channel_map.index(c) for c in "AETR"}
    head = [channels_us[idx[c]] for c in "AERT"]
    return (*head, *channels_us[4:])


def board_info_payload() -> bytes:
    """MSP_BOARD_INFO: identifier, hw revision, board type, capabilities, target name, empty
    board/manufacturer names, empty signature, MCU type (simulator)."""
    name = TARGET_NAME.encode("ascii")
    return (
        BOARD_ID.encode("ascii")
        + struct.pack("<HBB", 0, 0, 0)
        + bytes((len(name),))
        + name
        + b"\x00\x00"
        + bytes(32)
        + b"\xff"
    )


class MspFcServer:
    """Betaflight's MSP command handler over a :class:`~swooper_rt.hil.twin.Twin`.

    ``handle(frame, t)`` takes one request frame at twin time ``t`` (s) and
    returns the reply bytes (or ``b""`` for frames that are not requests).
    """

    def __init__(self, twin: Twin, cfg: Config) -> None:
        self.twin = twin
        self.cfg = cfg
        fc = cfg.drivers.fc
        self._gyro_scale = fc.gyro_lsb_per_dps
        self._acc_scale = fc.acc_1g_lsb
        self._channel_map = fc.channel_map
        self._n_channels = fc.n_channels
        self._arm_channel = fc.arm_channel
        self._disarm_us = fc.disarm_us
        self._tuning = rc_tuning_of(cfg)
        self.mode_ranges: list[ModeRange] = [
            ModeRange(BoxId.ARM, fc.arm_channel - 4, ModeRange.step(1700), ModeRange.step(2100))
        ] + [ModeRange(0, 0, 0, 0)] * 19
        self.channels: tuple[int, ...] = (1500, 1500, 885, 1500) + (885,) * (fc.n_channels - 4)
        self.last_rc_t: float | None = None
        self.failsafe_stage = 0
        self.counts: dict[str, int] = {
            "requests": 0,
            "replies": 0,
            "error_replies": 0,
            "rc_frames": 0,
            "rc_rejected": 0,
            "failsafe_entries": 0,
        }
        self._handlers: dict[int, Callable[[bytes, float], bytes | None]] = {
            Cmd.API_VERSION: lambda p, t: msp.encode_api_version(API_VERSION),
            Cmd.FC_VARIANT: lambda p, t: msp.encode_fc_variant("BTFL"),
            Cmd.FC_VERSION: lambda p, t: bytes(FIRMWARE_VERSION),
            Cmd.BOARD_INFO: lambda p, t: board_info_payload(),
            Cmd.BOXIDS: lambda p, t: msp.encode_box_ids([b for b, _ in BOXES]),
            Cmd.BOXNAMES: lambda p, t: msp.encode_box_names([n for _, n in BOXES]),
            Cmd.RC_TUNING: lambda p, t: msp.encode_rc_tuning(self._tuning),
            Cmd.FEATURE_CONFIG: lambda p, t: struct.pack("<I", self.features_mask()),
            Cmd.MODE_RANGES: lambda p, t: msp.encode_mode_ranges(self.mode_ranges),
            Cmd.STATUS: lambda p, t: msp.encode_status(self.status(), extended=False),
            Cmd.STATUS_EX: lambda p, t: msp.encode_status(self.status(), extended=True),
            Cmd.RAW_IMU: lambda p, t: self.raw_imu_payload(),
            Cmd.ATTITUDE: lambda p, t: msp.encode_attitude(self.attitude()),
            Cmd.ANALOG: lambda p, t: msp.encode_analog(self.analog()),
            Cmd.MOTOR: lambda p, t: self.motor_payload(),
            Cmd.RC: lambda p, t: msp.encode_u16_list(
                internal_rc_order(self.channels, self._channel_map)
            ),
            Cmd.SET_RAW_RC: self._set_raw_rc,
            Cmd.SET_MODE_RANGE: self._set_mode_range,
            Cmd.SET_ARMING_DISABLED: lambda p, t: b"",
            Cmd.EEPROM_WRITE: lambda p, t: b"" if not self.twin.fc.armed else None,
        }

    # ------------------------------------------------------------------ state as MSP

    @staticmethod
    def features_mask() -> int:
        return sum(1 << msp.FEATURE_BITS[f] for f in FEATURES)

    def arming_disable_names(self) -> tuple[str, ...]:
        names = list(self.twin.fc.arming_disable_flags)
        if self.failsafe_stage and "FAILSAFE" not in names:
            names.insert(0, "FAILSAFE")
        if self.failsafe_stage and "RXLOSS" not in names:
            names.append("RXLOSS")
        return tuple(names)

    def status(self) -> msp.Status:
        flags = 0
        if self.twin.fc.armed:
            flags |= 1 << 0
        if self.failsafe_stage:
            flags |= 1 << 2
        if self.twin.fc.airmode_active:
            flags |= 1 << 3
        return msp.Status(
            cycle_time_us=CYCLE_TIME_US,
            i2c_errors=0,
            sensors=0b100011,
            mode_flags=flags,
            pid_profile=0,
            cpu_load=10,
            profile_count=4,
            rate_profile=0,
            arming_disable_count=ARMING_DISABLE_COUNT,
            arming_disable_flags=msp.arming_disable_bits(
                self.arming_disable_names(), ARMING_DISABLE_COUNT
            ),
            config_state=0,
            cpu_temp_c=0,
            rate_profile_count=4,
        )

    def raw_imu_payload(self) -> bytes:
        gyro, accel = self.twin.imu_sample()
        return msp.encode_raw_imu(
            msp.RawImu(raw_acc(accel, self._acc_scale), raw_gyro(gyro, self._gyro_scale), (0, 0, 0))
        )

    def attitude(self) -> msp.Attitude:
        roll, pitch, yaw = quat_to_euler_zyx(self.twin.truth().quaternion)
        return msp_attitude(float(roll), float(pitch), float(yaw))

    def analog(self) -> msp.Analog:
        v = self.twin.battery_voltage()
        return msp.Analog(min(255, round(v * 10)), 0, 1023, 0, round(v * 100))

    def motor_payload(self) -> bytes:
        """MSP_MOTOR: 8 u16, motors 1..4 as 1000..2000 (armed) or 1000 (disarmed)."""
        m = self.twin.fc.motor if self.twin.fc.armed else [0.0] * 4
        return msp.encode_u16_list([round(1000 + 1000 * float(u)) for u in m] + [0] * 4)

    # ------------------------------------------------------------------ commands

    def _set_raw_rc(self, payload: bytes, t: float) -> bytes | None:
        channels = msp.decode_u16_list(payload)
        if len(channels) < self._n_channels or not all(
            RC_VALID_MIN_US <= c <= RC_VALID_MAX_US for c in channels[:4]
        ):
            self.counts["rc_rejected"] += 1
            return b""
        self.channels = tuple(channels)
        self.last_rc_t = t
        self.failsafe_stage = 0
        self.twin.push_rc(channels, t)
        self.counts["rc_frames"] += 1
        return b""

    def _set_mode_range(self, payload: bytes, t: float) -> bytes | None:
        if len(payload) < 5 or payload[0] >= len(self.mode_ranges):
            return None
        self.mode_ranges[payload[0]] = ModeRange(payload[1], payload[2], payload[3], payload[4])
        return b""

    def _multiple(self, payload: bytes, t: float) -> bytes:
        out = bytearray()
        for cmd in payload:
            handler = self._handlers.get(cmd)
            data = handler(b"", t) if handler is not None and cmd in READ_COMMANDS else None
            data = data or b""
            if len(out) + 1 + len(data) > MSP_MAX_REPLY:
                break
            out += bytes((len(data),)) + data
        return bytes(out)

    def handle(self, frame: MspFrame, t: float) -> bytes:
        """Reply bytes for one frame received at twin time ``t`` (s)."""
        if frame.direction != "<":
            return b""
        self.counts["requests"] += 1
        if frame.cmd == Cmd.MULTIPLE_MSP:
            data: bytes | None = self._multiple(frame.payload, t)
        else:
            handler = self._handlers.get(frame.cmd)
            data = handler(frame.payload, t) if handler is not None else None
        if data is None:
            self.counts["error_replies"] += 1
            return msp.encode(frame.cmd, b"", frame.version, "!", frame.flags)
        self.counts["replies"] += 1
        return msp.encode(frame.cmd, data, frame.version, ">", frame.flags)

    def check_failsafe(self, t: float) -> None:
        """RX_MSP failsafe at twin time ``t``: stage 1 after RX_LOSS_S without SET_RAW_RC,
        stage 2 (DROP: disarm) FAILSAFE_DELAY_S later."""
        if self.last_rc_t is None:
            return
        silent = t - self.last_rc_t
        if silent < RX_LOSS_S:
            return
        ch = list(self.channels)
        idx = {c: self._channel_map.index(c) for c in "AETR"}
        for c in "AER":
            ch[idx[c]] = 1500
        ch[idx["T"]] = 1000
        if self.failsafe_stage == 0:
            self.failsafe_stage = 1
            self.counts["failsafe_entries"] += 1
            self.twin.push_rc(ch, t)
        if self.failsafe_stage == 1 and silent >= RX_LOSS_S + FAILSAFE_DELAY_S:
            self.failsafe_stage = 2
            ch[self._arm_channel] = self._disarm_us
            self.twin.push_rc(ch, t)


class SerialTask:
    """The FC's serial task on a file descriptor: one command handled per :meth:`run_once`.

    Bytes behind the first complete request stay queued for the next run, as in
    Betaflight's ``mspSerialProcess``. Inbound frames over the FC's 192-byte
    input buffer are dropped by the parser (counted as oversize).
    """

    def __init__(self, fd: int, server: MspFcServer) -> None:
        self.fd = fd
        self.server = server
        self.parser = msp.MspParser(max_payload=msp.FC_INBUF_SIZE)
        self.queue: deque[MspFrame] = deque()
        self.write_errors = 0

    def read_available(self) -> None:
        while True:
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                return
            except OSError as e:
                if e.errno in (errno.EIO, errno.EAGAIN):
                    return
                raise
            if not data:
                return
            self.queue.extend(f for f in self.parser.feed(data) if f.direction == "<")

    def run_once(self, t: float) -> bool:
        """Read what arrived and answer at most one request; True when one was handled."""
        self.read_available()
        self.server.check_failsafe(t)
        if not self.queue:
            return False
        reply = self.server.handle(self.queue.popleft(), t)
        if reply:
            try:
                os.write(self.fd, reply)
            except OSError:
                self.write_errors += 1
        return True
