"""Mocap wire schema and the ZMQ SUB driver, over real loopback sockets."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import struct

import numpy as np
import pytest
import zmq
from hypothesis import given
from hypothesis import strategies as st

from swooper_rt.config import MocapDriverConfig
from swooper_rt.drivers.base import DriverError, MocapSource
from swooper_rt.drivers.mocap import (
    MALFORMED_REASONS,
    MAX_BATCH,
    PAYLOAD,
    PAYLOAD_SIZE,
    MalformedPose,
    RateMeter,
    ZmqMocap,
    decode_pose,
    encode_pose,
)
from swooper_rt.samples import Inbox

Q_YAW45 = (math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8))


class ManualClock:
    """A clock whose time the test sets."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    async def sleep_until(self, t: float) -> None:
        await asyncio.sleep(0)

    async def sleep(self, dt: float) -> None:
        await asyncio.sleep(0)


def raw_payload(**over: object) -> bytes:
    fields = {
        "version": 1,
        "flags": 0,
        "reserved": 0,
        "seq": 7,
        "t": 1.0,
        "p": (0.0, 0.0, 1.0),
        "q": (1.0, 0.0, 0.0, 0.0),
        "quality": 1.0,
    }
    fields.update(over)
    return PAYLOAD.pack(
        fields["version"],
        fields["flags"],
        fields["reserved"],
        fields["seq"],
        fields["t"],
        *fields["p"],
        *fields["q"],
        fields["quality"],
    )


MALFORMED_CASES: dict[str, list[bytes]] = {
    "part_count": [b"drone"],
    "topic": [b"drone\xff", raw_payload()],
    "short": [b"drone", raw_payload()[:-1]],
    "long": [b"drone", raw_payload() + b"\x00"],
    "version": [b"drone", raw_payload(version=2)],
    "flags": [b"drone", raw_payload(flags=0x80)],
    "reserved": [b"drone", raw_payload(reserved=1)],
    "non_finite": [b"drone", raw_payload(p=(0.0, math.nan, 1.0))],
    "zero_quaternion": [b"drone", raw_payload(q=(0.0, 0.0, 0.0, 0.0))],
    "quaternion_norm": [b"drone", raw_payload(q=(2.0, 0.0, 0.0, 0.0))],
    "quality": [b"drone", raw_payload(flags=1, quality=1.5)],
}


# --------------------------------------------------------------------------- schema


def test_payload_layout_is_76_bytes_little_endian() -> None:
    topic, payload = encode_pose("drone", 0x01020304, 2.5, (1.0, 2.0, 3.0), Q_YAW45, 0.5)
    assert topic == b"drone"
    assert PAYLOAD_SIZE == 76 and len(payload) == 76
    assert payload[0] == 1  # version
    assert payload[1] == 1  # flags: quality present
    assert payload[2:4] == b"\x00\x00"
    assert payload[4:8] == bytes([4, 3, 2, 1])
    assert struct.unpack_from("<d", payload, 8)[0] == 2.5
    assert struct.unpack_from("<3d", payload, 16) == (1.0, 2.0, 3.0)
    assert struct.unpack_from("<4d", payload, 40) == pytest.approx(Q_YAW45)
    assert struct.unpack_from("<f", payload, 72)[0] == 0.5


def test_roundtrip_is_exact() -> None:
    p = (0.123456789012345, -1.5e-3, 2.75)
    pose = decode_pose(encode_pose("object", 2**32 + 5, 12345.678901234, p, Q_YAW45, 0.25))
    assert pose.body == "object"
    assert pose.seq == 5  # wraps modulo 2**32
    assert pose.t_source == 12345.678901234
    assert tuple(pose.position) == p
    np.testing.assert_allclose(pose.quaternion, Q_YAW45, rtol=0, atol=1e-15)
    assert pose.quality == 0.25
    assert decode_pose(encode_pose("d", 0, 0.0, p, Q_YAW45)).quality is None


def test_decoded_quaternion_is_normalised() -> None:
    pose = decode_pose(encode_pose("d", 0, 0.0, (0, 0, 0), (1.05, 0.0, 0.0, 0.0)))
    assert pose.quaternion == pytest.approx([1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("reason", MALFORMED_REASONS)
def test_each_malformed_kind_has_its_reason(reason: str) -> None:
    with pytest.raises(MalformedPose) as e:
        decode_pose(MALFORMED_CASES[reason])
    assert e.value.reason == reason


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("", 0, 0.0, (0, 0, 0), (1, 0, 0, 0)), "body name"),
        (("d", 0, 0.0, (0, 0), (1, 0, 0, 0)), "position needs 3"),
    ],
)
def test_encode_rejects_bad_arguments(args: tuple, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        encode_pose(*args)


# --------------------------------------------------------------------------- rates


def test_rate_meter_reads_steady_rate_and_decays() -> None:
    m = RateMeter(1.0)
    for k in range(300):
        m.add(10.0 + k / 150.0)
    assert m.rate() == pytest.approx(150.0, rel=1e-6)
    last = 10.0 + 299 / 150.0
    assert m.rate(last + 0.5) < 110.0
    assert m.rate(last + 1.5) == 0.0
    burst = RateMeter(1.0)
    for _ in range(5):
        burst.add(3.0)
    assert burst.rate() == 0.0


# --------------------------------------------------------------------------- driver over ZMQ


@pytest.fixture
def pub() -> tuple[zmq.Socket, str]:
    ctx = zmq.Context()
    sock = ctx.socket(zmq.PUB)
    sock.setsockopt(zmq.LINGER, 0)
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    yield sock, f"tcp://127.0.0.1:{port}"
    sock.close(linger=0)
    ctx.term()


async def connected(
    sock: zmq.Socket, endpoint: str, clock: ManualClock, **cfg_kw: object
) -> tuple[ZmqMocap, Inbox, asyncio.Task]:
    """Start a driver on ``endpoint`` and wait until a probe pose gets through."""
    cfg = dataclasses.replace(MocapDriverConfig(endpoint=endpoint), **cfg_kw)
    drv = ZmqMocap(cfg)
    await drv.start()
    inbox = Inbox()
    task = asyncio.create_task(drv.run(inbox, clock))
    for _ in range(500):
        sock.send_multipart(encode_pose(cfg.drone_body, 0, 0.0, (0, 0, 0), (1, 0, 0, 0)))
        await asyncio.sleep(0.01)
        if inbox.mocap:
            break
    assert inbox.mocap, "subscription never connected"
    await asyncio.sleep(0.05)
    inbox.drain()
    return drv, inbox, task


async def wait_received(drv: ZmqMocap, n: int, timeout: float = 5.0) -> None:
    for _ in range(int(timeout / 0.01)):
        if drv.stats.get("received", 0) >= n:
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"received {drv.stats.get('received', 0)} of {n}")


async def stop(drv: ZmqMocap, task: asyncio.Task) -> None:
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    await drv.close()
    await drv.close()


async def test_driver_satisfies_protocol_and_sets_rcvhwm(pub: tuple[zmq.Socket, str]) -> None:
    drv = ZmqMocap(MocapDriverConfig(endpoint=pub[1], rcvhwm=37))
    assert isinstance(drv, MocapSource)
    await drv.start()
    assert drv._socket is not None
    assert drv._socket.getsockopt(zmq.RCVHWM) == 37
    assert drv._socket.getsockopt(zmq.CONFLATE) == 0
    await drv.close()


async def test_poses_flow_in_order_with_values_and_timestamps(
    pub: tuple[zmq.Socket, str],
) -> None:
    sock, endpoint = pub
    clock = ManualClock(100.0)
    drv, inbox, task = await connected(sock, endpoint, clock, latency_s=0.004)
    base = drv.stats["received"]
    clock.t = 250.0
    sent = []
    for k in range(1, 61):
        body = "drone" if k % 2 else "object"
        p = (0.01 * k, -0.02 * k, 1.0 + 0.001 * k)
        sock.send_multipart(encode_pose(body, k, 50.0 + k / 150.0, p, Q_YAW45, 0.9))
        sent.append((body, k, p))
    await wait_received(drv, base + 60)
    mocap, _, _ = inbox.drain()
    assert [(s.body, s.seq) for s in mocap] == [(b, k) for b, k, _ in sent]
    for s, (_, k, p) in zip(mocap, sent, strict=True):
        assert tuple(s.position) == p
        assert s.t_source == 50.0 + k / 150.0
        assert s.t == pytest.approx(250.0 - 0.004)
        np.testing.assert_allclose(s.quaternion, Q_YAW45, atol=1e-15)
        assert s.quality == pytest.approx(0.9)
    await stop(drv, task)


async def test_malformed_counted_by_reason_while_good_poses_flow(
    pub: tuple[zmq.Socket, str],
) -> None:
    sock, endpoint = pub
    drv, inbox, task = await connected(sock, endpoint, ManualClock(1.0))
    base = drv.stats["received"]
    n_good = 0
    for reason in MALFORMED_REASONS:
        sock.send_multipart(MALFORMED_CASES[reason])
        n_good += 1
        sock.send_multipart(encode_pose("drone", 100 + n_good, 1.0, (0, 0, n_good), (1, 0, 0, 0)))
    sock.send_multipart([b"drone", b"", b"extra"])
    await wait_received(drv, base + 2 * len(MALFORMED_REASONS) + 1)
    stats = drv.stats
    for reason in MALFORMED_REASONS:
        expected = 2 if reason == "part_count" else 1
        assert stats[f"malformed_{reason}"] == expected, reason
    assert stats["dropped_malformed"] == len(MALFORMED_REASONS) + 1
    mocap, _, _ = inbox.drain()
    assert [s.position[2] for s in mocap] == list(range(1, n_good + 1))
    assert not task.done()
    await stop(drv, task)


async def test_unknown_bodies_are_ignored(pub: tuple[zmq.Socket, str]) -> None:
    sock, endpoint = pub
    drv, inbox, task = await connected(sock, endpoint, ManualClock(1.0))
    base = drv.stats["received"]
    sock.send_multipart(encode_pose("ghost", 1, 0.0, (0, 0, 0), (1, 0, 0, 0)))
    sock.send_multipart(encode_pose("drone2", 1, 0.0, (0, 0, 0), (1, 0, 0, 0)))
    sock.send_multipart(encode_pose("objectX", 1, 0.0, (0, 0, 0), (1, 0, 0, 0)))
    sock.send_multipart(encode_pose("object", 1, 0.0, (0, 0, 5), (1, 0, 0, 0)))
    await wait_received(drv, base + 3)
    await asyncio.sleep(0.05)
    assert drv.stats["received"] == base + 3  # 'ghost' is filtered by the subscription
    assert drv.stats["dropped_unknown_body"] == 2  # prefix matches re-checked exactly
    mocap, _, _ = inbox.drain()
    assert [(s.body, s.position[2]) for s in mocap] == [("object", 5.0)]
    await stop(drv, task)


async def test_bad_endpoint_is_a_driver_error() -> None:
    drv = ZmqMocap(MocapDriverConfig(endpoint="nonsense://x"))
    with pytest.raises(DriverError, match="nonsense://x"):
        await drv.start()
    await drv.close()


def test_same_name_for_both_bodies_is_a_driver_error() -> None:
    with pytest.raises(DriverError, match="both 'a'"):
        ZmqMocap(MocapDriverConfig(drone_body="a", object_body="a"))


# --------------------------------------------------------------------------- accounting


def test_rates_per_body_from_receive_times() -> None:
    drv = ZmqMocap(MocapDriverConfig(rate_window_s=1.0))
    t = 0.0
    for k in range(600):
        t = k / 300.0
        body = "drone" if k % 2 == 0 else "object"
        if body == "object" and k % 4 == 3:
            continue  # object at half the drone's rate
        assert drv.accept(encode_pose(body, k, t, (0, 0, 0), (1, 0, 0, 0)), t) is not None
    rates = drv.rates_hz()
    assert rates["drone"] == pytest.approx(150.0, rel=0.01)
    assert rates["object"] == pytest.approx(75.0, rel=0.02)
    assert drv.rates_hz(t + 2.0) == {"drone": 0.0, "object": 0.0}


def test_sequence_gaps_and_restarts_are_counted() -> None:
    drv = ZmqMocap(MocapDriverConfig())
    for seq in (10, 11, 14, 15, 0, 1):
        drv.accept(encode_pose("drone", seq, 0.0, (0, 0, 0), (1, 0, 0, 0)), 0.0)
    assert drv.stats["seq_gaps"] == 2
    assert drv.stats["seq_restarts"] == 1
    assert drv.stats["delivered"] == 6


def test_sequence_wraps_around_without_restart() -> None:
    drv = ZmqMocap(MocapDriverConfig())
    for seq in (2**32 - 2, 2**32 - 1, 0, 2):
        drv.accept(encode_pose("object", seq, 0.0, (0, 0, 0), (1, 0, 0, 0)), 0.0)
    assert drv.stats["seq_gaps"] == 1
    assert "seq_restarts" not in drv.stats


@given(st.lists(st.binary(max_size=120), max_size=4))
def test_random_frames_never_raise_anything_but_malformed(frames: list[bytes]) -> None:
    try:
        pose = decode_pose(frames)
    except MalformedPose as e:
        assert e.reason in MALFORMED_REASONS
    else:
        assert np.all(np.isfinite(pose.position))
        assert np.linalg.norm(pose.quaternion) == pytest.approx(1.0)


@given(st.binary(min_size=PAYLOAD_SIZE, max_size=PAYLOAD_SIZE))
def test_random_payloads_are_accepted_or_counted(payload: bytes) -> None:
    drv = ZmqMocap(MocapDriverConfig())
    sample = drv.accept([b"drone", payload], 1.0)
    stats = drv.stats
    assert stats["received"] == 1
    assert (sample is not None) == (stats.get("delivered", 0) == 1)
    assert stats.get("dropped_malformed", 0) + stats.get("delivered", 0) == 1


async def test_close_while_running_ends_the_task_quietly(pub: tuple[zmq.Socket, str]) -> None:
    drv = ZmqMocap(MocapDriverConfig(endpoint=pub[1]))
    await drv.start()
    task = asyncio.create_task(drv.run(Inbox(), ManualClock()))
    await asyncio.sleep(0.05)
    await drv.close()
    await asyncio.wait_for(task, 2.0)
    assert task.exception() is None


async def test_a_queued_flood_is_taken_in_batches_that_let_the_loop_run(
    pub: tuple[zmq.Socket, str],
) -> None:
    """Everything queued arrives, in order, but never more than MAX_BATCH per turn of the
    event loop: a flood of poses cannot hold the control tick back."""
    sock, endpoint = pub
    clock = ManualClock(5.0)
    drv, inbox, task = await connected(sock, endpoint, clock)
    base = drv.stats["received"]
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    n = 3 * MAX_BATCH + 5
    for k in range(1, n + 1):
        sock.send_multipart(encode_pose("drone", k, float(k), (0, 0, 1), (1, 0, 0, 0)))
    await asyncio.sleep(0.3)  # all of it in the SUB socket's queue, none taken yet
    seen_between: list[int] = []

    async def other_work() -> None:
        while drv.stats["received"] < base + n:
            seen_between.append(drv.stats["received"] - base)
            await asyncio.sleep(0)

    task = asyncio.create_task(drv.run(inbox, clock))
    try:
        await asyncio.wait_for(other_work(), 5.0)
    finally:
        await stop(drv, task)
    mocap, _, _ = inbox.drain()
    assert [s.seq for s in mocap] == list(range(1, n + 1))
    # the other task ran between batches of at most MAX_BATCH poses (a batch may be
    # shorter: a non-blocking receive can find the queue momentarily empty while ZMQ's
    # I/O thread still moves messages into it), so n poses took at least four turns
    steps = np.diff([0, *seen_between, n])
    assert steps.max() <= MAX_BATCH
    assert len(set(seen_between) - {0}) >= n // MAX_BATCH
