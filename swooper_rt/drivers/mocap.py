"""Motion-capture poses over ZMQ: the wire schema and the onboard SUB driver.

Wire schema, version 1 (docs/mocap.md has the full table). One ZMQ message
per pose of one rigid body, two frames::

    frame 0  topic    body name, UTF-8 (exact match; SUB prefix matching is re-checked)
    frame 1  payload  76 bytes, little-endian, no padding:
             u8  version   = 1
             u8  flags     bit 0: quality field is meaningful; bits 1-7 zero
             u16 reserved  = 0
             u32 seq       per-body counter of the publisher, +1 per pose
             f64 t_source  publisher's monotonic clock, s (arbitrary epoch)
             f64 x3        position, m, world (z up)
             f64 x4        quaternion w, x, y, z, body -> world
             f32 quality   0..1 when flag bit 0 is set, else written as 1.0

Binary rather than JSON: a fixed 76-byte payload makes the length check the
first line of defence against garbage, f64 values round-trip exactly, NaN and
infinity cannot hide in non-standard JSON, and it is several times cheaper
to encode and decode (measured numbers in docs/mocap.md).

The driver :class:`ZmqMocap` connects a SUB socket (no CONFLATE, so every
pose arrives in order; ``RCVHWM`` bounds the queue), watches the socket's file
descriptor in the event loop and, at each wake-up, takes every queued message
(at most ``MAX_BATCH``, then it yields), dates each pose ``t = clock.now() -
latency_s`` and puts a :class:`~swooper_rt.samples.PoseSample` into the inbox. A
malformed message is counted by reason and dropped; the task never dies of its
input. One wake-up per burst rather than one awaited ``zmq.asyncio`` receive per
pose: the relay sends the drone and the object back to back, and the
per-message future of ``zmq.asyncio`` was the largest share of the daemon's own
CPU in a wire-HIL run (docs/performance.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import zmq

from swooper_rt.clock import Clock
from swooper_rt.config import Config, MocapDriverConfig
from swooper_rt.drivers.base import DriverError
from swooper_rt.samples import Inbox, PoseSample

SCHEMA_VERSION = 1
FLAG_HAS_QUALITY = 0x01
KNOWN_FLAGS = FLAG_HAS_QUALITY
PAYLOAD = struct.Struct("<BBHId3d4df")
PAYLOAD_SIZE = PAYLOAD.size
MAX_TOPIC_BYTES = 255
MAX_BATCH = 64
"""Messages :class:`ZmqMocap` takes per wake-up before it lets the event loop run (a flood
cannot hold the tick back; at 150 Hz per body a wake-up finds one or two)."""
QUATERNION_NORM_TOLERANCE = 0.1

MALFORMED_REASONS = (
    "part_count",
    "topic",
    "short",
    "long",
    "version",
    "flags",
    "reserved",
    "non_finite",
    "zero_quaternion",
    "quaternion_norm",
    "quality",
)


class MalformedPose(ValueError):
    """A message that is not a valid version-1 pose; ``reason`` is one of MALFORMED_REASONS."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True, slots=True)
class WirePose:
    """One decoded pose message (quaternion normalised to unit length)."""

    body: str
    seq: int
    t_source: float
    position: tuple[float, float, float]  # m, world
    quaternion: tuple[float, float, float, float]  # w, x, y, z, body -> world
    quality: float | None


def encode_pose(
    body: str,
    seq: int,
    t_source: float,
    position: Sequence[float] | np.ndarray,
    quaternion: Sequence[float] | np.ndarray,
    quality: float | None = None,
) -> list[bytes]:
    """The two ZMQ frames ``[topic, payload]`` of one pose (schema version 1).

    ``position`` in m (world), ``quaternion`` as (w, x, y, z) body -> world,
    ``seq`` wraps modulo 2**32. Raises ``ValueError`` on a body name that is
    empty or longer than 255 UTF-8 bytes, or on vectors of the wrong length.
    """
    topic = body.encode("utf-8")
    if not topic or len(topic) > MAX_TOPIC_BYTES:
        raise ValueError(f"body name must be 1..{MAX_TOPIC_BYTES} UTF-8 bytes, got {body!r}")
    p = [float(v) for v in position]
    q = [float(v) for v in quaternion]
    if len(p) != 3 or len(q) != 4:
        raise ValueError(f"position needs 3 and quaternion 4 values, got {len(p)} and {len(q)}")
    flags = 0 if quality is None else FLAG_HAS_QUALITY
    payload = PAYLOAD.pack(
        SCHEMA_VERSION,
        flags,
        0,
        seq & 0xFFFFFFFF,
        float(t_source),
        *p,
        *q,
        1.0 if quality is None else float(quality),
    )
    return [topic, payload]


def decode_pose(frames: Sequence[bytes]) -> WirePose:
    """Decode and validate one pose message; raise :class:`MalformedPose` with the reason."""
    if len(frames) != 2:
        raise MalformedPose("part_count", f"expected 2 frames [topic, payload], got {len(frames)}")
    topic, payload = bytes(frames[0]), bytes(frames[1])
    if not topic or len(topic) > MAX_TOPIC_BYTES:
        raise MalformedPose("topic", f"topic of {len(topic)} bytes")
    try:
        body = topic.decode("utf-8")
    except UnicodeDecodeError as e:
        raise MalformedPose("topic", f"topic is not UTF-8 ({e})") from e
    if len(payload) < PAYLOAD_SIZE:
        raise MalformedPose("short", f"payload {len(payload)} bytes, expected {PAYLOAD_SIZE}")
    if len(payload) > PAYLOAD_SIZE:
        raise MalformedPose("long", f"payload {len(payload)} bytes, expected {PAYLOAD_SIZE}")
    version, flags, reserved, seq, t_source, *values = PAYLOAD.unpack(payload)
    if version != SCHEMA_VERSION:
        raise MalformedPose("version", f"schema version {version}, this reader knows 1")
    if flags & ~KNOWN_FLAGS:
        raise MalformedPose("flags", f"unknown flag bits 0x{flags & ~KNOWN_FLAGS:02x}")
    if reserved != 0:
        raise MalformedPose("reserved", f"reserved field is {reserved}, expected 0")
    if not all(math.isfinite(v) for v in (t_source, *values)):
        raise MalformedPose(
            "non_finite", "NaN or infinity in time, position, quaternion or quality"
        )
    qw, qx, qy, qz = values[3:7]
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if norm < 1e-9:
        raise MalformedPose("zero_quaternion", "quaternion has zero length")
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise MalformedPose("quaternion_norm", f"quaternion length {norm:.4f}, expected 1")
    quality: float | None = None
    if flags & FLAG_HAS_QUALITY:
        quality = float(values[7])
        if not 0.0 <= quality <= 1.0:
            raise MalformedPose("quality", f"quality {quality}, expected 0..1")
    x, y, z = values[0:3]
    quaternion = (qw / norm, qx / norm, qy / norm, qz / norm)
    return WirePose(body, seq, t_source, (x, y, z), quaternion, quality)


class RateMeter:
    """Event rate over a sliding window, from event times (s) handed in by the caller."""

    def __init__(self, window_s: float) -> None:
        if window_s <= 0.0:
            raise ValueError(f"rate window must be positive, got {window_s}")
        self.window_s = window_s
        self._times: deque[float] = deque()

    def add(self, t: float) -> None:
        self._times.append(t)
        self._prune(t)

    def rate(self, now: float | None = None) -> float:
        """Events per second in the window ending at ``now`` (default: the newest event).

        ``(n - 1) / span`` with span from the oldest event in the window to
        ``now`` (at least to the newest event), so a steady stream reads its
        true rate as soon as two events arrived, and a stopped one decays to 0.
        Events that all share one time stamp give 0 (no span to measure).
        """
        if not self._times:
            return 0.0
        end = self._times[-1] if now is None else max(now, self._times[-1])
        self._prune(end)
        if len(self._times) < 2:
            return 0.0
        span = end - self._times[0]
        return (len(self._times) - 1) / span if span > 0.0 else 0.0

    def _prune(self, now: float) -> None:
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()


class ZmqMocap:
    """:class:`~swooper_rt.drivers.base.MocapSource` over a ZMQ SUB socket.

    Subscribes to ``cfg.drone_body`` and ``cfg.object_body`` only; any other
    topic that reaches it (SUB matches prefixes) is counted as
    ``dropped_unknown_body``. ``context`` lets a test share an ``inproc``
    context; otherwise the driver owns one.
    """

    def __init__(self, cfg: MocapDriverConfig, context: zmq.Context | None = None) -> None:
        if cfg.drone_body == cfg.object_body:
            raise DriverError(
                f"drivers.mocap: drone_body and object_body are both {cfg.drone_body!r}"
            )
        self._cfg = cfg
        self._own_context = context is None
        self._context = context
        self._socket: zmq.Socket | None = None
        self._watch: tuple[asyncio.AbstractEventLoop, int, asyncio.Event] | None = None
        self._bodies = (cfg.drone_body, cfg.object_body)
        self._counts: Counter[str] = Counter()
        self._meters = {b: RateMeter(cfg.rate_window_s) for b in self._bodies}
        self._last_seq: dict[str, int] = {}
        self._last_receive: float | None = None

    async def start(self) -> None:
        """Create the SUB socket and connect it; a bad endpoint raises :class:`DriverError`."""
        if self._socket is not None:
            return
        if self._context is None:
            self._context = zmq.Context()
        sock = self._context.socket(zmq.SUB)
        try:
            sock.setsockopt(zmq.RCVHWM, self._cfg.rcvhwm)
            sock.setsockopt(zmq.LINGER, 0)
            for body in self._bodies:
                sock.setsockopt(zmq.SUBSCRIBE, body.encode("utf-8"))
            sock.connect(self._cfg.endpoint)
        except zmq.ZMQError as e:
            sock.close(linger=0)
            raise DriverError(
                f"mocap: cannot connect SUB to drivers.mocap.endpoint {self._cfg.endpoint!r}: {e}"
            ) from e
        self._socket = sock

    async def run(self, inbox: Inbox, clock: Clock) -> None:
        """Receive poses and deliver them into ``inbox``, dated on ``clock``, until closed.

        ZMQ's descriptor is edge-triggered: readable means "look at the socket", so each
        wake-up drains the queue until ZMQ says it is empty."""
        if self._socket is None:
            await self.start()
        sock = self._socket
        assert sock is not None
        loop = asyncio.get_running_loop()
        readable = asyncio.Event()
        fd = sock.getsockopt(zmq.FD)
        loop.add_reader(fd, readable.set)
        self._watch = (loop, fd, readable)
        try:
            while self._socket is not None:
                readable.clear()
                if self._take_queued(sock, inbox, clock) == MAX_BATCH:
                    await asyncio.sleep(0)  # more queued: let the tick run first
                    continue
                await readable.wait()
        finally:
            self._unwatch()

    def _take_queued(self, sock: zmq.Socket, inbox: Inbox, clock: Clock) -> int:
        """Deliver up to ``MAX_BATCH`` queued messages; how many were taken. Reading
        ``EVENTS`` also re-arms the descriptor for the next message."""
        for n in range(MAX_BATCH):
            try:
                if self._socket is None or not sock.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                    return n
                frames = sock.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return n
            except zmq.ZMQError as e:
                if self._socket is None:
                    return n
                raise DriverError(f"mocap: receive on {self._cfg.endpoint!r} failed: {e}") from e
            sample = self.accept(frames, clock.now())
            if sample is not None:
                inbox.put_mocap(sample)
        return MAX_BATCH

    def _unwatch(self) -> None:
        """Stop watching the descriptor (before it closes: a closed fd in select is EBADF)."""
        if self._watch is not None:
            loop, fd, readable = self._watch
            self._watch = None
            with contextlib.suppress(Exception):
                loop.remove_reader(fd)
            readable.set()

    def accept(self, frames: Sequence[bytes], now: float) -> PoseSample | None:
        """Validate one received message at receive time ``now`` (s); the sample or None."""
        self._counts["received"] += 1
        try:
            pose = decode_pose(frames)
        except MalformedPose as e:
            self._counts["dropped_malformed"] += 1
            self._counts[f"malformed_{e.reason}"] += 1
            return None
        if pose.body not in self._meters:
            self._counts["dropped_unknown_body"] += 1
            return None
        self._track_seq(pose.body, pose.seq)
        self._meters[pose.body].add(now)
        self._last_receive = now
        self._counts["delivered"] += 1
        return PoseSample(
            body=pose.body,
            t=now - self._cfg.latency_s,
            t_source=pose.t_source,
            position=pose.position,
            quaternion=pose.quaternion,
            quality=1.0 if pose.quality is None else pose.quality,
            seq=pose.seq,
        )

    @property
    def stats(self) -> Mapping[str, int]:
        """Counters: received, delivered, dropped_malformed (+ malformed_<reason>),
        dropped_unknown_body, seq_gaps (poses lost upstream), seq_restarts."""
        return dict(self._counts)

    def rates_hz(self, now: float | None = None) -> dict[str, float]:
        """Receive rate per body (Hz) over the sliding window ending at ``now``."""
        end = self._last_receive if now is None else now
        return {b: m.rate(end) for b, m in self._meters.items()}

    async def close(self) -> None:
        """Close the socket (and the driver's own context); safe to call twice."""
        if self._socket is not None:
            self._unwatch()
            sock, self._socket = self._socket, None
            sock.close(linger=0)
        if self._own_context and self._context is not None:
            self._context.term()
            self._context = None

    def _track_seq(self, body: str, seq: int) -> None:
        last = self._last_seq.get(body)
        self._last_seq[body] = seq
        if last is None:
            return
        ahead = (seq - last) & 0xFFFFFFFF
        if ahead == 0 or ahead > 0x7FFFFFFF:
            self._counts["seq_restarts"] += 1
        elif ahead > 1:
            self._counts["seq_gaps"] += ahead - 1


def build(cfg: Config, plant: object = None) -> ZmqMocap:
    """The ``zmq`` kind of ``drivers.mocap`` (no plant: the poses come off the network)."""
    return ZmqMocap(cfg.drivers.mocap)
