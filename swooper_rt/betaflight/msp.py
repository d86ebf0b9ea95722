"""MultiWii Serial Protocol (MSP) codec for Betaflight: framing and typed payloads. Pure, no I/O.

Framing (Betaflight ``msp/msp_serial.c``):

- v1: ``$ M d`` size(u8) cmd(u8) payload xor, ``d`` one of ``<`` (to the FC),
  ``>`` (reply), ``!`` (error reply); xor over size, cmd and payload.
- v1 jumbo (replies of 255 bytes or more): size byte 0xFF, then cmd, then a
  u16 LE length; the xor covers 0xFF, cmd, both length bytes and the payload.
- v2 native: ``$ X d`` flags(u8) cmd(u16) size(u16) payload crc8, CRC-8/DVB-S2
  over flags..payload.
- v2 over v1: a v1 frame with cmd 255 whose payload is a v2 body plus its crc8.

:func:`encode` builds frames; :class:`MspParser` takes arbitrary byte chunks and
returns every valid frame, resynchronising on the next ``$`` after anything
malformed; it never raises on input bytes and counts what it dropped.

The ``decode_*`` functions turn reply payloads into typed values (Betaflight
units; SI conversion is the link driver's job) and raise :class:`MspDecodeError`
on a payload too short for its command. The ``encode_*`` functions build the
same payloads (requests to the FC, and replies for fakes and tests).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from functools import reduce
from operator import xor
from typing import NamedTuple

from swooper_rt.betaflight.channels import MAX_RC_CHANNELS


class Cmd(IntEnum):
    """MSP command ids used by swooper-rt (Betaflight ``msp/msp_protocol.h``)."""

    API_VERSION = 1
    FC_VARIANT = 2
    FC_VERSION = 3
    BOARD_INFO = 4
    MODE_RANGES = 34
    SET_MODE_RANGE = 35
    FEATURE_CONFIG = 36
    SET_ARMING_DISABLED = 99
    STATUS = 101
    RAW_IMU = 102
    MOTOR = 104
    RC = 105
    ATTITUDE = 108
    ANALOG = 110
    RC_TUNING = 111
    PID = 112
    BOXNAMES = 116
    BOXIDS = 119
    STATUS_EX = 150
    SET_RAW_RC = 200
    SET_PID = 202
    SET_RC_TUNING = 204
    MULTIPLE_MSP = 230
    SET_RTC = 246
    RTC = 247
    EEPROM_WRITE = 250
    DEBUG = 254
    V2_FRAME = 255


class MspVersion(IntEnum):
    """Wire versions: ``V2_OVER_V1`` is a v2 body tunnelled in a v1 frame with cmd 255."""

    V1 = 1
    V2 = 2
    V2_OVER_V1 = 3


DIRECTIONS = ("<", ">", "!")
JUMBO_SIZE = 255
FC_INBUF_SIZE = 192
"""The FC drops any inbound frame whose payload is larger than this."""
DEFAULT_MAX_PAYLOAD = 4096

_DOLLAR = 0x24
_M = 0x4D
_X = 0x58
_DIR_BYTES = {0x3C: "<", 0x3E: ">", 0x21: "!"}


class MspFrame(NamedTuple):
    """One decoded MSP frame. ``version`` is a :class:`MspVersion` value (1, 2 or 3)."""

    cmd: int
    payload: bytes
    version: int = MspVersion.V1
    direction: str = ">"
    flags: int = 0


class MspDecodeError(ValueError):
    """A reply payload that does not fit its command's layout."""


# --------------------------------------------------------------------------- checksums


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0xD5) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def crc8_dvb_s2(data: bytes, crc: int = 0) -> int:
    """CRC-8/DVB-S2 (poly 0xD5, init 0, no reflection, no final xor) of ``data``."""
    table = _CRC8_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc


def xor_checksum(data: bytes) -> int:
    """MSP v1 checksum: XOR of all bytes of ``data``."""
    return reduce(xor, data, 0)


# --------------------------------------------------------------------------- encoding


def _v2_body(cmd: int, payload: bytes, flags: int) -> bytes:
    body = struct.pack("<BHH", flags, cmd, len(payload)) + payload
    return body + bytes((crc8_dvb_s2(body),))


def _v1_frame(cmd: int, payload: bytes, direction: str) -> bytes:
    n = len(payload)
    head = struct.pack("<BBH", JUMBO_SIZE, cmd, n) if n >= JUMBO_SIZE else bytes((n, cmd))
    body = head + payload
    return b"$M" + direction.encode() + body + bytes((xor_checksum(body),))


def encode(
    cmd: int, payload: bytes = b"", version: int = 1, direction: str = "<", flags: int = 0
) -> bytes:
    """One MSP frame.

    ``version`` 1 (v1, jumbo when the payload is 255 bytes or more), 2 (v2
    native) or 3 (v2 over v1). ``direction`` ``<`` to the FC, ``>`` reply,
    ``!`` error reply. Raises ValueError for values the wire cannot carry.
    """
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    payload = bytes(payload)
    if len(payload) > 0xFFFF:
        raise ValueError(f"payload of {len(payload)} bytes exceeds 65535")
    if version == MspVersion.V1:
        if not 0 <= cmd <= 0xFF:
            raise ValueError(f"MSP v1 cmd must be 0..255, got {cmd}")
        return _v1_frame(cmd, payload, direction)
    if not 0 <= cmd <= 0xFFFF:
        raise ValueError(f"MSP v2 cmd must be 0..65535, got {cmd}")
    if not 0 <= flags <= 0xFF:
        raise ValueError(f"MSP v2 flags must be 0..255, got {flags}")
    if version == MspVersion.V2:
        return b"$X" + direction.encode() + _v2_body(cmd, payload, flags)
    if version == MspVersion.V2_OVER_V1:
        body = _v2_body(cmd, payload, flags)
        if len(body) > 0xFFFF:
            raise ValueError("payload too long for v2 over v1")
        return _v1_frame(Cmd.V2_FRAME, body, direction)
    raise ValueError(f"version must be 1, 2 or 3, got {version}")


# --------------------------------------------------------------------------- parsing


class MspParser:
    """Streaming MSP parser: feed byte chunks, get every valid frame.

    Chunks may split frames anywhere. Anything that is not a valid frame is
    skipped byte by byte up to the next ``$`` (a rejected frame's own bytes are
    rescanned, so a frame hidden behind a truncated or corrupt one is still
    found). A frame announcing more than ``max_payload`` bytes is rejected at
    once instead of being waited for. ``stats`` counts:

    - ``bytes``: bytes fed; ``frames``: valid frames returned;
    - ``checksum_errors``: frames whose xor / crc8 did not match;
    - ``oversize``: frames announcing more than ``max_payload`` bytes;
    - ``malformed``: v2-over-v1 frames with a bad inner length;
    - ``error_replies``: valid ``!`` frames (also counted in ``frames``);
    - ``garbage_bytes``: bytes dropped outside valid frames.
    """

    __slots__ = ("_buf", "max_payload", "stats")

    def __init__(self, max_payload: int = DEFAULT_MAX_PAYLOAD) -> None:
        self.max_payload = max_payload
        self._buf = b""
        self.stats: dict[str, int] = {
            "bytes": 0,
            "frames": 0,
            "checksum_errors": 0,
            "oversize": 0,
            "malformed": 0,
            "error_replies": 0,
            "garbage_bytes": 0,
        }

    @property
    def pending(self) -> int:
        """Bytes held back as the possible start of an incomplete frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop any partial frame (counted as garbage)."""
        self.stats["garbage_bytes"] += len(self._buf)
        self._buf = b""

    def resync(self) -> list[MspFrame]:
        """Give up on the held partial frame: skip its ``$`` and rescan the bytes after it.

        A truncated frame that announced a long payload holds back every frame
        behind it until that many bytes arrived; a link calls this when a reply
        is overdue, so the frames behind the truncated one are not delayed.
        """
        if not self._buf:
            return []
        self.stats["garbage_bytes"] += 1
        rest, self._buf = self._buf[1:], b""
        return self._parse(rest)

    def feed(self, data: bytes) -> list[MspFrame]:
        """Parse ``data`` (appended to any held partial frame); return the complete valid frames."""
        self.stats["bytes"] += len(data)
        return self._parse(self._buf + bytes(data) if self._buf else bytes(data))

    def _parse(self, buf: bytes) -> list[MspFrame]:
        stats = self.stats
        n = len(buf)
        pos = 0
        out: list[MspFrame] = []
        garbage = 0
        max_payload = self.max_payload
        find = buf.find
        while True:
            i = find(b"$", pos)
            if i < 0:
                garbage += n - pos
                pos = n
                break
            garbage += i - pos
            pos = i
            if n - i < 3:
                break
            direction = _DIR_BYTES.get(buf[i + 2])
            proto = buf[i + 1]
            if direction is None or (proto != _M and proto != _X):
                garbage += 1
                pos = i + 1
                continue
            if proto == _M:
                if n - i < 5:
                    break
                size = buf[i + 3]
                head = 5
                if size == JUMBO_SIZE:
                    if n - i < 7:
                        break
                    size = buf[i + 5] | (buf[i + 6] << 8)
                    head = 7
            else:
                if n - i < 8:
                    break
                size = buf[i + 6] | (buf[i + 7] << 8)
                head = 8
            if size > max_payload:
                stats["oversize"] += 1
                garbage += 1
                pos = i + 1
                continue
            end = i + head + size
            if end >= n:
                break
            if proto == _M:
                ok = reduce(xor, buf[i + 3 : end], 0) == buf[end]
            else:
                ok = crc8_dvb_s2(buf[i + 3 : end]) == buf[end]
            if not ok:
                stats["checksum_errors"] += 1
                garbage += 1
                pos = i + 1
                continue
            frame = self._frame(buf, i, proto, head, end, direction)
            if frame is None:
                garbage += end + 1 - i
            else:
                out.append(frame)
                if direction == "!":
                    stats["error_replies"] += 1
            pos = end + 1
        self._buf = buf[pos:]
        stats["garbage_bytes"] += garbage
        stats["frames"] += len(out)
        return out

    def _frame(
        self, buf: bytes, i: int, proto: int, head: int, end: int, direction: str
    ) -> MspFrame | None:
        if proto == _X:
            cmd = buf[i + 4] | (buf[i + 5] << 8)
            return MspFrame(cmd, buf[i + head : end], MspVersion.V2, direction, buf[i + 3])
        cmd = buf[i + 4]
        payload = buf[i + head : end]
        if cmd != Cmd.V2_FRAME:
            return MspFrame(cmd, payload, MspVersion.V1, direction)
        return self._tunnelled(payload, direction)

    def _tunnelled(self, body: bytes, direction: str) -> MspFrame | None:
        if len(body) < 6:
            self.stats["malformed"] += 1
            return None
        flags, cmd, size = struct.unpack_from("<BHH", body)
        if 5 + size + 1 != len(body):
            self.stats["malformed"] += 1
            return None
        if crc8_dvb_s2(body[: 5 + size]) != body[5 + size]:
            self.stats["checksum_errors"] += 1
            return None
        return MspFrame(cmd, body[5 : 5 + size], MspVersion.V2_OVER_V1, direction, flags)


# --------------------------------------------------------------------------- payloads


def _need(payload: bytes, n: int, what: str) -> None:
    if len(payload) < n:
        raise MspDecodeError(f"{what}: expected at least {n} bytes, got {len(payload)}")


@dataclass(frozen=True, slots=True)
class ApiVersion:
    """MSP_API_VERSION reply: MSP protocol version and API major.minor (1.47 = Betaflight 4.6)."""

    protocol: int
    major: int
    minor: int

    @property
    def text(self) -> str:
        return f"{self.major}.{self.minor}"

    def at_least(self, major: int, minor: int) -> bool:
        return (self.major, self.minor) >= (major, minor)


def decode_api_version(payload: bytes) -> ApiVersion:
    _need(payload, 3, "API_VERSION")
    return ApiVersion(payload[0], payload[1], payload[2])


def encode_api_version(v: ApiVersion) -> bytes:
    return bytes((v.protocol, v.major, v.minor))


def decode_fc_variant(payload: bytes) -> str:
    """MSP_FC_VARIANT reply: 4 ASCII characters, ``BTFL`` for Betaflight."""
    _need(payload, 4, "FC_VARIANT")
    return payload[:4].decode("ascii", errors="replace")


def encode_fc_variant(variant: str) -> bytes:
    raw = variant.encode("ascii")
    if len(raw) != 4:
        raise ValueError("FC variant must be 4 ASCII characters")
    return raw


def decode_board_info(payload: bytes) -> str:
    """MSP_BOARD_INFO reply: the 4-character board identifier (``SITL`` for the simulator)."""
    _need(payload, 4, "BOARD_INFO")
    return payload[:4].decode("ascii", errors="replace").rstrip("\x00")


ARMING_DISABLE_NAMES: tuple[str, ...] = (
    "NOGYRO", "FAILSAFE", "RXLOSS", "NOT_DISARMED", "BOXFAILSAFE", "RUNAWAY", "CRASH",
    "THROTTLE", "ANGLE", "BOOTGRACE", "NOPREARM", "LOAD", "CALIB", "CLI", "CMS", "BST",
    "MSP", "PARALYZE", "GPS", "RESCUE_SW", "DSHOT_TELEM", "REBOOT_REQD", "DSHOT_BBANG",
    "NO_ACC_CAL", "MOTOR_PROTO", "FLIP_SWITCH", "ALT_HOLD_SW", "POS_HOLD_SW",
)  # fmt: skip
"""Betaflight ``armingDisableFlagNames`` (fc/runtime_config.c, 4.6) without the last
entry, ARM_SWITCH, which is always bit ``count - 1`` (bit 25 on 4.5, 28 on 4.6)."""


def arming_disable_names(flags: int, count: int) -> tuple[str, ...]:
    """Names of the set arming-disable bits; ``count`` is the FC's flag count from STATUS_EX."""
    names = []
    for bit in range(32):
        if not flags >> bit & 1:
            continue
        if bit == count - 1:
            names.append("ARM_SWITCH")
        elif bit < len(ARMING_DISABLE_NAMES) and bit < count - 1:
            names.append(ARMING_DISABLE_NAMES[bit])
        else:
            names.append(f"BIT{bit}")
    return tuple(names)


def arming_disable_bits(names: Sequence[str], count: int) -> int:
    """Inverse of :func:`arming_disable_names` (for fakes and tests)."""
    flags = 0
    for name in names:
        if name == "ARM_SWITCH":
            flags |= 1 << (count - 1)
        elif name.startswith("BIT"):
            flags |= 1 << int(name[3:])
        else:
            flags |= 1 << ARMING_DISABLE_NAMES.index(name)
    return flags


@dataclass(frozen=True, slots=True)
class Status:
    """MSP_STATUS / MSP_STATUS_EX reply.

    ``mode_flags`` bit i is set when the i-th box of the BOXIDS reply is active
    (the extra flag bytes continue at bit 32). ``rate_profile`` and
    ``profile_count`` are only in STATUS_EX; ``cpu_temp_c`` (API 1.46) and
    ``rate_profile_count`` (1.47) only on newer firmware.
    """

    cycle_time_us: int
    i2c_errors: int
    sensors: int
    mode_flags: int
    pid_profile: int
    cpu_load: int
    profile_count: int | None
    rate_profile: int | None
    arming_disable_count: int
    arming_disable_flags: int
    config_state: int
    cpu_temp_c: int | None = None
    rate_profile_count: int | None = None

    @property
    def arming_disable_names(self) -> tuple[str, ...]:
        return arming_disable_names(self.arming_disable_flags, self.arming_disable_count)

    def box_active(self, box_index: int) -> bool:
        """Whether the box at ``box_index`` in the BOXIDS order is active."""
        return bool(self.mode_flags >> box_index & 1)


def decode_status(payload: bytes, extended: bool = True) -> Status:
    """MSP_STATUS_EX (``extended``) or MSP_STATUS reply."""
    what = "STATUS_EX" if extended else "STATUS"
    _need(payload, 16, what)
    cycle, i2c, sensors, flags, pid_profile, load = struct.unpack_from("<HHHIBH", payload)
    if extended:
        profile_count, rate_profile = payload[13], payload[14]
    else:
        profile_count = rate_profile = None
    n_extra = payload[15] & 0x0F
    _need(payload, 16 + n_extra + 6, what)
    extra = int.from_bytes(payload[16 : 16 + n_extra], "little")
    flags |= extra << 32
    off = 16 + n_extra
    count = payload[off]
    (disable,) = struct.unpack_from("<I", payload, off + 1)
    config_state = payload[off + 5]
    off += 6
    cpu_temp = struct.unpack_from("<H", payload, off)[0] if len(payload) >= off + 2 else None
    rate_count = payload[off + 2] if len(payload) >= off + 3 else None
    return Status(
        cycle, i2c, sensors, flags, pid_profile, load, profile_count, rate_profile,
        count, disable, config_state, cpu_temp, rate_count,
    )  # fmt: skip


def encode_status(s: Status, extended: bool = True) -> bytes:
    n_extra = max(0, (s.mode_flags.bit_length() - 32 + 7) // 8)
    out = struct.pack(
        "<HHHIBH",
        s.cycle_time_us, s.i2c_errors, s.sensors, s.mode_flags & 0xFFFFFFFF,
        s.pid_profile, s.cpu_load,
    )  # fmt: skip
    if extended:
        out += bytes((s.profile_count or 0, s.rate_profile or 0))
    else:
        out += b"\x00\x00"
    out += bytes((n_extra,)) + (s.mode_flags >> 32).to_bytes(n_extra, "little")
    out += struct.pack("<BIB", s.arming_disable_count, s.arming_disable_flags, s.config_state)
    if s.cpu_temp_c is not None:
        out += struct.pack("<H", s.cpu_temp_c)
        if s.rate_profile_count is not None:
            out += bytes((s.rate_profile_count,))
    return out


@dataclass(frozen=True, slots=True)
class RawImu:
    """MSP_RAW_IMU reply in raw LSB, Betaflight sensor axes (FRD-like; see docs/betaflight.md)."""

    acc: tuple[int, int, int]
    gyro: tuple[int, int, int]
    mag: tuple[int, int, int]


_RAW_IMU = struct.Struct("<9h")


def decode_raw_imu(payload: bytes) -> RawImu:
    _need(payload, 18, "RAW_IMU")
    v = _RAW_IMU.unpack_from(payload)
    return RawImu(v[0:3], v[3:6], v[6:9])


def encode_raw_imu(imu: RawImu) -> bytes:
    return _RAW_IMU.pack(*imu.acc, *imu.gyro, *imu.mag)


@dataclass(frozen=True, slots=True)
class Attitude:
    """MSP_ATTITUDE reply: roll and pitch in 0.1 deg, yaw in whole degrees (Betaflight signs)."""

    roll_decideg: int
    pitch_decideg: int
    yaw_deg: int


def decode_attitude(payload: bytes) -> Attitude:
    _need(payload, 6, "ATTITUDE")
    return Attitude(*struct.unpack_from("<hhh", payload))


def encode_attitude(a: Attitude) -> bytes:
    return struct.pack("<hhh", a.roll_decideg, a.pitch_decideg, a.yaw_deg)


@dataclass(frozen=True, slots=True)
class Analog:
    """MSP_ANALOG reply. ``vbat_cv`` (0.01 V) is absent on very old firmware."""

    vbat_dv: int
    mah_drawn: int
    rssi: int
    current_ca: int
    vbat_cv: int | None

    @property
    def battery_v(self) -> float:
        return self.vbat_cv / 100.0 if self.vbat_cv is not None else self.vbat_dv / 10.0


def decode_analog(payload: bytes) -> Analog:
    _need(payload, 7, "ANALOG")
    vbat, mah, rssi, current = struct.unpack_from("<BHHh", payload)
    vbat_cv = struct.unpack_from("<H", payload, 7)[0] if len(payload) >= 9 else None
    return Analog(vbat, mah, rssi, current, vbat_cv)


def encode_analog(a: Analog) -> bytes:
    out = struct.pack("<BHHh", a.vbat_dv, a.mah_drawn, a.rssi, a.current_ca)
    return out + (struct.pack("<H", a.vbat_cv) if a.vbat_cv is not None else b"")


RATES_TYPES: tuple[str, ...] = ("BETAFLIGHT", "RACEFLIGHT", "KISS", "ACTUAL", "QUICK")
"""Betaflight ``ratesType_e`` order (fc/controlrate_profile.h)."""


RATE_PROFILE_KEYS = (
    "rates_type", "rc_rate", "expo", "super_rate", "rate_limit", "thr_mid", "thr_expo"
)  # fmt: skip
"""The rate profile's values every API version reports (thr_hover from 1.47 on)."""


@dataclass(frozen=True, slots=True)
class RcTuning:
    """MSP_RC_TUNING reply; per-axis tuples in roll, pitch, yaw order.

    ``rates_type`` is a name from :data:`RATES_TYPES` (``UNKNOWN<n>`` otherwise);
    ``thr_hover`` is only sent from API 1.47 on (None before).
    """

    rates_type: str
    rc_rate: tuple[int, int, int]
    expo: tuple[int, int, int]
    super_rate: tuple[int, int, int]
    rate_limit: tuple[int, int, int]
    thr_mid: int
    thr_expo: int
    throttle_limit_type: int
    throttle_limit_percent: int
    thr_hover: int | None = None

    def rate_profile_fields(self) -> dict[str, object]:
        """The values as keyword arguments of ``config.RateProfileConfig`` (rates part only:
        :data:`RATE_PROFILE_KEYS`, and ``thr_hover`` where the FC reports it)."""
        fields: dict[str, object] = {k: getattr(self, k) for k in RATE_PROFILE_KEYS}
        if self.thr_hover is not None:
            fields["thr_hover"] = self.thr_hover
        return fields


def decode_rc_tuning(payload: bytes) -> RcTuning:
    _need(payload, 23, "RC_TUNING")
    p = payload
    rl = struct.unpack_from("<HHH", p, 16)
    t = p[22]
    return RcTuning(
        rates_type=RATES_TYPES[t] if t < len(RATES_TYPES) else f"UNKNOWN{t}",
        rc_rate=(p[0], p[12], p[11]),
        expo=(p[1], p[13], p[10]),
        super_rate=(p[2], p[3], p[4]),
        rate_limit=rl,
        thr_mid=p[6],
        thr_expo=p[7],
        throttle_limit_type=p[14],
        throttle_limit_percent=p[15],
        thr_hover=p[23] if len(p) >= 24 else None,
    )


def encode_rc_tuning(r: RcTuning) -> bytes:
    """The MSP_RC_TUNING reply payload; MSP_SET_RC_TUNING takes the same layout (4.6 SITL:
    a profile set so reads back equal, tests/test_sitl_rates.py)."""
    out = bytearray(24 if r.thr_hover is not None else 23)
    out[0], out[1] = r.rc_rate[0], r.expo[0]
    out[2:5] = bytes(r.super_rate)
    out[6], out[7] = r.thr_mid, r.thr_expo
    out[10], out[11], out[12], out[13] = r.expo[2], r.rc_rate[2], r.rc_rate[1], r.expo[1]
    out[14], out[15] = r.throttle_limit_type, r.throttle_limit_percent
    struct.pack_into("<HHH", out, 16, *r.rate_limit)
    out[22] = RATES_TYPES.index(r.rates_type)
    if r.thr_hover is not None:
        out[23] = r.thr_hover
    return bytes(out)


class BoxId(IntEnum):
    """Permanent box (flight mode) ids (msp/msp_box.c)."""

    ARM = 0
    ANGLE = 1
    HORIZON = 2
    FAILSAFE = 27
    AIRMODE = 28
    MSP_OVERRIDE = 50


def decode_box_ids(payload: bytes) -> tuple[int, ...]:
    """MSP_BOXIDS reply: permanent ids of the active boxes, in mode-flag bit order."""
    return tuple(payload)


def encode_box_ids(ids: Sequence[int]) -> bytes:
    return bytes(ids)


def decode_box_names(payload: bytes) -> tuple[str, ...]:
    """MSP_BOXNAMES reply ``"ARM;ANGLE;...;"`` -> names in mode-flag bit order."""
    text = payload.decode("ascii", errors="replace")
    return tuple(name for name in text.split(";") if name)


def encode_box_names(names: Sequence[str]) -> bytes:
    return "".join(f"{n};" for n in names).encode("ascii")


def decode_feature_config(payload: bytes) -> int:
    """MSP_FEATURE_CONFIG reply: the enabled-features bit mask."""
    _need(payload, 4, "FEATURE_CONFIG")
    return struct.unpack_from("<I", payload)[0]


FEATURE_BITS: Mapping[str, int] = {
    "RX_PPM": 0, "RX_SERIAL": 3, "MOTOR_STOP": 4, "GPS": 7, "TELEMETRY": 10, "3D": 12,
    "RX_PARALLEL_PWM": 13, "RX_MSP": 14, "OSD": 18, "AIRMODE": 22, "RX_SPI": 25,
    "ESC_SENSOR": 27, "ANTI_GRAVITY": 28,
}  # fmt: skip
"""Betaflight ``features_e`` bits (config/feature.h)."""


def feature_names(mask: int) -> tuple[str, ...]:
    return tuple(name for name, bit in FEATURE_BITS.items() if mask >> bit & 1)


def decode_u16_list(payload: bytes) -> tuple[int, ...]:
    """MSP_RC (channels, µs) and MSP_MOTOR (motor outputs) replies: u16 per entry."""
    n = len(payload) // 2
    return struct.unpack_from(f"<{n}H", payload)


def encode_u16_list(values: Sequence[int]) -> bytes:
    return struct.pack(f"<{len(values)}H", *values)


decode_rc = decode_u16_list
decode_motor = decode_u16_list


def encode_set_raw_rc(channels_us: Sequence[int]) -> bytes:
    """MSP_SET_RAW_RC payload: u16 µs per channel (FC channel order), as given.

    Range checks belong to the caller (:class:`~swooper_rt.betaflight.link.BetaflightLink`
    clamps to Betaflight's valid range); a value that is no u16 raises ValueError."""
    if not 1 <= len(channels_us) <= MAX_RC_CHANNELS:
        raise ValueError(f"1..{MAX_RC_CHANNELS} channels, got {len(channels_us)}")
    try:
        return struct.pack(f"<{len(channels_us)}H", *(int(c) for c in channels_us))
    except struct.error as e:
        raise ValueError(f"channel values must be u16 µs, got {list(channels_us)}") from e


def encode_set_rtc(seconds: int, millis: int = 0) -> bytes:
    """MSP_SET_RTC payload: i32 seconds since the Unix epoch, u16 milliseconds."""
    return struct.pack("<iH", seconds, millis)


def decode_rtc(payload: bytes) -> float:
    """MSP_RTC reply (u16 year, u8 month, day, hours, minutes, seconds, u16 millis, UTC) as
    seconds since the Unix epoch; the firmware keeps it as the value set plus its ``millis()``."""
    _need(payload, 9, "RTC")
    year, month, day, hours, minutes, seconds, millis = struct.unpack_from("<H5BH", payload)
    days = _days_from_civil(year, month, day)
    return days * 86400.0 + hours * 3600.0 + minutes * 60.0 + seconds + millis / 1000.0


def _days_from_civil(year: int, month: int, day: int) -> int:
    """Days since 1970-01-01 of a proleptic Gregorian date (any year, unlike ``datetime``)."""
    y = year - (month <= 2)
    era = y // 400
    yoe = y - era * 400
    doy = (153 * (month + (-3 if month > 2 else 9)) + 2) // 5 + day - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468


@dataclass(frozen=True, slots=True)
class ModeRange:
    """One mode activation range: box ``permanent_id`` active while AUX ``aux_index`` is in range.

    Steps are ``(us - 900) / 25``: step 0 = 900 µs, 48 = 2100 µs.
    """

    permanent_id: int
    aux_index: int
    start_step: int
    end_step: int

    @staticmethod
    def step(us: int) -> int:
        return max(0, min(48, (us - 900) // 25))

    @property
    def start_us(self) -> int:
        return 900 + 25 * self.start_step

    @property
    def end_us(self) -> int:
        return 900 + 25 * self.end_step


def encode_set_mode_range(index: int, r: ModeRange) -> bytes:
    """MSP_SET_MODE_RANGE payload for slot ``index``."""
    return bytes((index, r.permanent_id, r.aux_index, r.start_step, r.end_step))


def decode_mode_ranges(payload: bytes) -> tuple[ModeRange, ...]:
    """MSP_MODE_RANGES reply: every slot (4 bytes each); unused slots have an empty range."""
    return tuple(
        ModeRange(payload[k], payload[k + 1], payload[k + 2], payload[k + 3])
        for k in range(0, len(payload) - 3, 4)
    )


def encode_mode_ranges(ranges: Sequence[ModeRange]) -> bytes:
    return b"".join(bytes((r.permanent_id, r.aux_index, r.start_step, r.end_step)) for r in ranges)
