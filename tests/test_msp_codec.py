"""MSP framing and payload codecs: known byte vectors, round trips, parser behaviour."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.msp import Cmd, MspFrame, MspParser, MspVersion, encode


def test_crc8_dvb_s2_check_value() -> None:
    assert msp.crc8_dvb_s2(b"123456789") == 0xBC


def test_v1_request_bytes() -> None:
    assert encode(Cmd.API_VERSION) == b"$M<\x00\x01\x01"
    frame = encode(Cmd.SET_RAW_RC, struct.pack("<4H", 1500, 1500, 1000, 1500))
    assert frame[:5] == b"$M<\x08\xc8"
    body = frame[3:-1]
    x = 0
    for b in body:
        x ^= b
    assert frame[-1] == x


def test_v2_native_bytes_match_published_example() -> None:
    # MSP2 example from the INAV wiki: MSP_IDENT (100), empty payload.
    assert encode(100, b"", version=2) == bytes.fromhex("24583c00640000008f")


def test_v1_jumbo_layout() -> None:
    payload = bytes(range(256)) * 2
    frame = encode(Cmd.BOXNAMES, payload, direction=">")
    assert frame[:5] == b"$M>\xff\x74"
    assert struct.unpack_from("<H", frame, 5)[0] == 512
    assert frame[7:-1] == payload
    assert MspParser().feed(frame) == [MspFrame(116, payload, MspVersion.V1, ">")]


def test_v2_over_v1_layout() -> None:
    frame = encode(0x1F01, b"\x01\x02", version=3, direction=">")
    assert frame[:5] == b"$M>\x08\xff"
    inner = frame[5:-1]
    assert inner[:5] == b"\x00\x01\x1f\x02\x00"
    assert inner[-1] == msp.crc8_dvb_s2(inner[:-1])
    (f,) = MspParser().feed(frame)
    assert (f.cmd, f.payload, f.version, f.direction) == (0x1F01, b"\x01\x02", 3, ">")


def test_error_reply_is_returned_and_counted() -> None:
    p = MspParser()
    (f,) = p.feed(encode(Cmd.SET_RAW_RC, b"", direction="!"))
    assert f.direction == "!" and f.cmd == 200
    assert p.stats["error_replies"] == 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cmd": 256}, "0..255"),
        ({"cmd": 1, "direction": "?"}, "direction"),
        ({"cmd": 70000, "version": 2}, "0..65535"),
        ({"cmd": 1, "version": 4}, "version"),
        ({"cmd": 1, "payload": bytes(70000)}, "65535"),
    ],
)
def test_encode_rejects_what_the_wire_cannot_carry(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        encode(**kwargs)


def test_parser_split_at_every_position() -> None:
    frames = [
        MspFrame(102, bytes(range(18)), 1, ">"),
        MspFrame(0x3003, b"hello", 2, ">"),
        MspFrame(116, b"A;" * 200, 1, ">"),
        MspFrame(1, b"", 3, "<"),
    ]
    stream = b"".join(encode(f.cmd, f.payload, f.version, f.direction) for f in frames)
    for cut in range(len(stream) + 1):
        p = MspParser()
        out = p.feed(stream[:cut]) + p.feed(stream[cut:])
        assert out == frames
        assert p.stats["garbage_bytes"] == 0 and p.pending == 0


def test_garbage_between_frames_is_counted() -> None:
    a = encode(1, b"\x00\x01\x2f", direction=">")
    p = MspParser()
    out = p.feed(b"xyz" + a + b"$$M" + b"\x00" + a + b"M>")
    assert [f.cmd for f in out] == [1, 1]
    assert p.stats["garbage_bytes"] == 3 + 4 + 2


def test_bad_checksum_rejected_and_next_frame_found() -> None:
    good = encode(105, b"\xdc\x05" * 4, direction=">")
    bad = bytearray(good)
    bad[7] ^= 0x40
    p = MspParser()
    out = p.feed(bytes(bad) + good)
    assert out == [MspFrame(105, b"\xdc\x05" * 4, 1, ">")]
    assert p.stats["checksum_errors"] == 1
    assert p.stats["garbage_bytes"] == len(bad)


def test_absurd_length_rejected_without_waiting() -> None:
    p = MspParser(max_payload=1024)
    good = encode(108, b"\x01\x00\x02\x00\x03\x00", direction=">")
    out = p.feed(b"$M>\xff\x66\xff\xff" + good)
    assert out == [MspFrame(108, b"\x01\x00\x02\x00\x03\x00", 1, ">")]
    assert p.stats["oversize"] == 1
    out = p.feed(b"$X>\x00\x01\x00\x00\x80" + good)
    assert len(out) == 1 and p.stats["oversize"] == 2


def test_truncated_long_frame_is_abandoned_by_resync() -> None:
    good = encode(102, bytes(18), direction=">")
    p = MspParser()
    assert p.feed(encode(116, bytes(600), direction=">")[:40] + good) == []
    assert p.pending > 0
    assert p.resync() == [MspFrame(102, bytes(18), 1, ">")]
    assert p.pending == 0


def test_bad_v2_over_v1_inner_frame_is_rejected() -> None:
    body = b"\x00\x01\x1f\x05\x00ab"  # claims 5 payload bytes, has 2
    p = MspParser()
    assert p.feed(msp._v1_frame(255, body + b"\x00", ">")) == []
    assert p.stats["malformed"] == 1
    good = msp._v2_body(0x1F01, b"ab", 0)
    corrupt = good[:-1] + bytes((good[-1] ^ 1,))
    assert p.feed(msp._v1_frame(255, corrupt, ">")) == []
    assert p.stats["checksum_errors"] == 1


frame_st = st.builds(
    lambda version, cmd, payload, direction, flags: MspFrame(
        cmd if version != 1 else cmd & 0xFF if cmd & 0xFF != 255 else 254,
        payload,
        version,
        direction,
        flags if version != 1 else 0,
    ),
    st.sampled_from([1, 2, 3]),
    st.integers(0, 0xFFFF),
    st.binary(max_size=400),
    st.sampled_from(["<", ">", "!"]),
    st.integers(0, 255),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(frame_st, max_size=6), st.data())
def test_round_trip_any_frames_any_chunking(frames: list[MspFrame], data: st.DataObject) -> None:
    stream = b"".join(encode(f.cmd, f.payload, f.version, f.direction, f.flags) for f in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    p = MspParser()
    out: list[MspFrame] = []
    prev = 0
    for c in [*cuts, len(stream)]:
        out += p.feed(stream[prev:c])
        prev = c
    assert out == frames
    assert p.stats["frames"] == len(frames) and p.stats["bytes"] == len(stream)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=64) | st.sampled_from([b"$M>", b"$X<", b"$M!\xff"])))
def test_parser_never_raises_on_arbitrary_bytes(chunks: list[bytes]) -> None:
    p = MspParser()
    for c in chunks:
        for f in p.feed(c):
            assert f.direction in "<>!"
    p.resync()
    assert p.stats["bytes"] == sum(map(len, chunks))


# --------------------------------------------------------------------------- payloads


def test_rc_tuning_decodes_documented_offsets() -> None:
    raw = bytearray(24)
    raw[0], raw[1], raw[2], raw[3], raw[4] = 7, 5, 67, 68, 69
    raw[6], raw[7] = 50, 10
    raw[10], raw[11], raw[12], raw[13] = 3, 9, 8, 4
    raw[14], raw[15] = 1, 80
    struct.pack_into("<HHH", raw, 16, 1998, 1500, 1000)
    raw[22], raw[23] = 3, 42
    t = msp.decode_rc_tuning(bytes(raw))
    assert t.rates_type == "ACTUAL"
    assert t.rc_rate == (7, 8, 9) and t.expo == (5, 4, 3) and t.super_rate == (67, 68, 69)
    assert t.rate_limit == (1998, 1500, 1000)
    assert (t.thr_mid, t.thr_expo, t.thr_hover) == (50, 10, 42)
    assert (t.throttle_limit_type, t.throttle_limit_percent) == (1, 80)
    assert msp.encode_rc_tuning(t) == bytes(raw)
    assert msp.decode_rc_tuning(bytes(raw[:23])).thr_hover is None


def test_rc_tuning_maps_onto_rate_profile_config() -> None:
    from swooper_rt.config import RateProfileConfig

    t = msp.RcTuning("QUICK", (10, 11, 12), (1, 2, 3), (60, 61, 62), (1998,) * 3, 50, 0, 0, 100, 38)
    cfg = RateProfileConfig(**t.rate_profile_fields())
    assert cfg.rates_type == "QUICK" and cfg.rc_rate == (10, 11, 12) and cfg.thr_hover == 38


def _status(**kw: object) -> msp.Status:
    base = dict(
        cycle_time_us=125, i2c_errors=0, sensors=0x21, mode_flags=0b101, pid_profile=0,
        cpu_load=12, profile_count=4, rate_profile=2, arming_disable_count=29,
        arming_disable_flags=0, config_state=0, cpu_temp_c=0, rate_profile_count=4,
    )  # fmt: skip
    base.update(kw)
    return msp.Status(**base)  # type: ignore[arg-type]


def test_status_ex_layout_and_flag_names() -> None:
    flags = (1 << 2) | (1 << 8) | (1 << 9) | (1 << 12) | (1 << 28)
    s = _status(arming_disable_flags=flags, mode_flags=(1 << 33) | 1)
    raw = msp.encode_status(s)
    assert raw[15] == 1  # one extra mode-flag byte
    assert raw[16] == 0b10
    assert raw[17] == 29 and struct.unpack_from("<I", raw, 18)[0] == flags
    d = msp.decode_status(raw)
    assert d == s
    assert d.arming_disable_names == ("RXLOSS", "ANGLE", "BOOTGRACE", "CALIB", "ARM_SWITCH")
    assert d.box_active(0) and d.box_active(33) and not d.box_active(1)


def test_arming_switch_is_the_last_bit_on_every_version() -> None:
    assert msp.arming_disable_names(1 << 25, 26) == ("ARM_SWITCH",)  # 4.5
    assert msp.arming_disable_names(1 << 25, 29) == ("FLIP_SWITCH",)  # 4.6
    assert msp.arming_disable_names(1 << 30, 29) == ("BIT30",)
    names = ("NOGYRO", "MSP", "POS_HOLD_SW", "ARM_SWITCH")
    assert msp.arming_disable_names(msp.arming_disable_bits(names, 29), 29) == names


def test_status_plain_and_old_firmware() -> None:
    s = _status(profile_count=None, rate_profile=None, cpu_temp_c=None, rate_profile_count=None)
    raw = msp.encode_status(s, extended=False)
    assert msp.decode_status(raw, extended=False) == s
    with pytest.raises(msp.MspDecodeError, match="STATUS_EX"):
        msp.decode_status(raw[:15])


@settings(max_examples=100, deadline=None)
@given(
    st.tuples(*[st.integers(-32768, 32767)] * 9),
    st.tuples(*[st.integers(-32768, 32767)] * 3),
    st.tuples(st.integers(0, 255), st.integers(0, 65535), st.integers(0, 65535)),
)
def test_sensor_payload_round_trips(imu: tuple, att: tuple, an: tuple) -> None:
    r = msp.RawImu(imu[0:3], imu[3:6], imu[6:9])
    assert msp.decode_raw_imu(msp.encode_raw_imu(r)) == r
    a = msp.Attitude(*att)
    assert msp.decode_attitude(msp.encode_attitude(a)) == a
    g = msp.Analog(an[0], an[1], an[2], -5, an[1])
    assert msp.decode_analog(msp.encode_analog(g)) == g
    assert g.battery_v == pytest.approx(an[1] / 100)


def test_short_payloads_raise_decode_errors() -> None:
    for fn, n in [
        (msp.decode_raw_imu, 18),
        (msp.decode_attitude, 6),
        (msp.decode_analog, 7),
        (msp.decode_api_version, 3),
        (msp.decode_fc_variant, 4),
        (msp.decode_rc_tuning, 23),
        (msp.decode_feature_config, 4),
    ]:
        with pytest.raises(msp.MspDecodeError):
            fn(bytes(n - 1))
        fn(bytes(n))


def test_api_version_and_variant() -> None:
    v = msp.decode_api_version(b"\x00\x01\x2f")
    assert v.text == "1.47" and v.at_least(1, 47) and not v.at_least(1, 48)
    assert msp.decode_fc_variant(b"BTFL") == "BTFL"


def test_boxes_and_mode_ranges() -> None:
    assert msp.decode_box_ids(b"\x00\x01\x1b\x32") == (0, 1, 27, 50)
    assert msp.decode_box_names(b"ARM;ANGLE;MSP OVERRIDE;") == ("ARM", "ANGLE", "MSP OVERRIDE")
    r = msp.ModeRange(0, 0, msp.ModeRange.step(1700), msp.ModeRange.step(2100))
    assert (r.start_step, r.end_step, r.start_us, r.end_us) == (32, 48, 1700, 2100)
    assert msp.encode_set_mode_range(0, r) == bytes((0, 0, 0, 32, 48))
    assert msp.decode_mode_ranges(msp.encode_mode_ranges([r, r])) == (r, r)


def test_set_raw_rc_encodes_the_values_given() -> None:
    """The codec encodes; the link clamps (tests/test_betaflight_link.py)."""
    raw = msp.encode_set_raw_rc([500, 1500, 3000, 1000])
    assert msp.decode_rc(raw) == (500, 1500, 3000, 1000)
    with pytest.raises(ValueError, match="channels"):
        msp.encode_set_raw_rc([1500] * 19)
    with pytest.raises(ValueError, match="u16"):
        msp.encode_set_raw_rc([1500, 70000])


def test_feature_names() -> None:
    mask = (1 << 14) | (1 << 22)
    assert msp.feature_names(mask) == ("RX_MSP", "AIRMODE")
    assert msp.decode_feature_config(struct.pack("<I", mask)) == mask
