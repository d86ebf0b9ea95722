"""Ground-side relay: a motion-capture system -> the swooper ZMQ pose schema.

Runs on the mocap PC (or any host that sees it), reads rigid bodies through
a pluggable :class:`FrameSource` and publishes each configured body as one
:func:`~swooper_rt.drivers.mocap.encode_pose` message on a ZMQ PUB socket.
``tools/mocap_relay.py`` is the command line.

Sources:

- :class:`MotionCaptureSource`: the PyPI ``motioncapture`` library
  (libmotioncapture, as used by Crazyswarm2) for Vicon, OptiTrack, Qualisys,
  VRPN, NOKOV, Motion Analysis, FZMotion and its own ``mock``. Imported
  lazily, so the relay's other sources work without it. Its quaternion is an
  ``Eigen::Quaternionf`` exposed to Python with named properties ``w, x, y,
  z`` (libmotioncapture ``src/python_bindings.cpp``); Eigen's raw
  coefficient order is ``(x, y, z, w)``, so the relay reads the named fields
  and never the raw order. ``position`` is a float32 array in metres in the
  mocap system's frame (configure the mocap system for z up).
- :class:`CircleSource` (``--type fake``): a synthetic trajectory, the first
  body flying a horizontal circle facing along its path, the others still;
  it exercises the whole relay path without a mocap system.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, TextIO

import numpy as np
import zmq

from swooper_rt.drivers.mocap import RateMeter, encode_pose

Frame = Mapping[str, tuple[np.ndarray, np.ndarray]]
"""Rigid bodies of one mocap frame: name -> (position m (3,), quaternion w,x,y,z (4,))."""

MOTIONCAPTURE_TYPES = (
    "vicon",
    "optitrack",
    "optitrack_closed_source",
    "qualisys",
    "vrpn",
    "nokov",
    "motionanalysis",
    "fzmotion",
    "mock",
)


TCP_PORTS = {"vicon": 801, "qualisys": 22222}
"""Server TCP ports probed before connecting: the libraries block (holding the GIL) in
``connect`` until the server answers (Vicon DataStream default 801, Qualisys QTM RT 22222)."""


class RelayError(RuntimeError):
    """The relay cannot start or its source failed; the message says why."""


def probe_tcp(host: str, port: int, timeout_s: float) -> None:
    """Raise :class:`RelayError` unless a TCP connection to ``host:port`` opens in time."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return
    except OSError as e:
        raise RelayError(
            f"no mocap server answering at {host}:{port} within {timeout_s} s ({e})"
        ) from e


class FrameSource(Protocol):
    """Where the relay's frames come from."""

    def next_frame(self) -> Frame:
        """Block until the next frame and return its rigid bodies."""
        ...

    def close(self) -> None: ...


class MotionCaptureSource:
    """Frames from the ``motioncapture`` library (``kind`` as in ``motioncapture.connect``)."""

    def __init__(
        self,
        kind: str,
        host: str,
        options: Mapping[str, str] | None = None,
        connect_timeout_s: float = 5.0,
    ) -> None:
        try:
            import motioncapture
        except ImportError as e:
            raise RelayError(
                "the 'motioncapture' package is needed for --type "
                f"{kind}; install it with: pip install motioncapture ({e})"
            ) from e
        cfg = {"hostname": host, **(options or {})}
        if kind in TCP_PORTS and connect_timeout_s > 0.0:
            probe_tcp(host, int(cfg.get("port", TCP_PORTS[kind])), connect_timeout_s)
        try:
            self._mc = motioncapture.connect(kind, cfg)
        except Exception as e:
            raise RelayError(f"motioncapture.connect({kind!r}, {cfg!r}) failed: {e}") from e

    def next_frame(self) -> Frame:
        self._mc.waitForNextFrame()
        return {name: rigid_body_pose(rb) for name, rb in self._mc.rigidBodies.items()}

    def close(self) -> None:
        self._mc = None


def rigid_body_pose(rb: Any) -> tuple[np.ndarray, np.ndarray]:
    """(position m, quaternion w,x,y,z) of a ``motioncapture.RigidBody``."""
    r = rb.rotation
    position = np.asarray(rb.position, dtype=float).reshape(3)
    return position, np.array([r.w, r.x, r.y, r.z], dtype=float)


def circle_pose(
    t: float, radius_m: float, period_s: float, height_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pose at ``t`` (s) on a counter-clockwise horizontal circle about the origin, facing ahead."""
    phase = 2.0 * math.pi * t / period_s
    position = np.array([radius_m * math.cos(phase), radius_m * math.sin(phase), height_m])
    yaw = phase + math.pi / 2.0
    return position, np.array([math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)])


class CircleSource:
    """Synthetic frames at ``rate_hz`` on absolute deadlines of ``clock`` (s).

    The first body follows :func:`circle_pose`; body ``i > 0`` stands still
    at ``(i, 0, 0)`` with identity attitude.
    """

    def __init__(
        self,
        bodies: Sequence[str],
        rate_hz: float = 150.0,
        radius_m: float = 1.0,
        period_s: float = 8.0,
        height_m: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not bodies:
            raise RelayError("the fake source needs at least one body")
        if rate_hz <= 0.0:
            raise RelayError(f"--rate must be positive, got {rate_hz}")
        self._bodies = list(bodies)
        self._period = 1.0 / rate_hz
        self._circle = (radius_m, period_s, height_m)
        self._clock = clock
        self._sleep = sleep
        self._t0 = clock()
        self._k = 0

    def next_frame(self) -> Frame:
        deadline = self._t0 + self._k * self._period
        delay = deadline - self._clock()
        if delay > 0.0:
            self._sleep(delay)
        t = self._k * self._period
        self._k += 1
        frame = {self._bodies[0]: circle_pose(t, *self._circle)}
        for i, name in enumerate(self._bodies[1:], start=1):
            frame[name] = (np.array([float(i), 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]))
        return frame

    def close(self) -> None:
        self._k = 0


def parse_bodies(spec: str) -> dict[str, str]:
    """``"drone,object"`` or ``"drone=Swooper,object=Foam"`` -> {published name: mocap name}."""
    bodies: dict[str, str] = {}
    for item in spec.split(","):
        item = item.strip()
        if not item:
            continue
        published, _, source = item.partition("=")
        published, source = published.strip(), (source.strip() or published.strip())
        if not published or published in bodies:
            raise RelayError(f"--bodies: bad or repeated entry {item!r} in {spec!r}")
        bodies[published] = source
    if not bodies:
        raise RelayError(f"--bodies: no body named in {spec!r}")
    return bodies


def pose_is_valid(position: np.ndarray, quaternion: np.ndarray) -> bool:
    """Finite values and a non-zero quaternion (occluded bodies often come as NaN)."""
    finite = bool(np.all(np.isfinite(position)) and np.all(np.isfinite(quaternion)))
    return finite and float(np.linalg.norm(quaternion)) > 1e-6


class Relay:
    """Publishes the configured bodies of every frame of ``source`` on a PUB socket at ``bind``.

    ``bodies`` maps the published name (the drone's ``drivers.mocap.*_body``)
    to the rigid-body name in the mocap system. ``clock`` stamps
    ``t_source`` (s, monotonic) and drives the rate statistics.
    """

    def __init__(
        self,
        source: FrameSource,
        bodies: Mapping[str, str],
        bind: str,
        sndhwm: int = 1000,
        context: zmq.Context | None = None,
        clock: Callable[[], float] = time.monotonic,
        rate_window_s: float = 1.0,
    ) -> None:
        self._source = source
        self._bodies = dict(bodies)
        self._clock = clock
        self._own_context = context is None
        self._context = context or zmq.Context()
        self._socket = self._context.socket(zmq.PUB)
        try:
            self._socket.setsockopt(zmq.SNDHWM, sndhwm)
            self._socket.setsockopt(zmq.LINGER, 0)
            self._socket.bind(bind)
        except zmq.ZMQError as e:
            self.close()
            raise RelayError(f"cannot bind PUB to {bind!r}: {e}") from e
        self.counts: Counter[str] = Counter()
        self._seq = dict.fromkeys(self._bodies, 0)
        self._meters = {name: RateMeter(rate_window_s) for name in self._bodies}
        self._frame_meter = RateMeter(rate_window_s)

    def step(self) -> int:
        """Relay one frame; the number of poses published."""
        frame = self._source.next_frame()
        now = self._clock()
        self.counts["frames"] += 1
        self._frame_meter.add(now)
        published = 0
        for name, source_name in self._bodies.items():
            pose = frame.get(source_name)
            if pose is None:
                self.counts[f"missing_{name}"] += 1
                continue
            position, quaternion = pose
            if not pose_is_valid(position, quaternion):
                self.counts[f"invalid_{name}"] += 1
                continue
            self._socket.send_multipart(
                encode_pose(name, self._seq[name], now, position, quaternion)
            )
            self._seq[name] += 1
            self._meters[name].add(now)
            self.counts[f"sent_{name}"] += 1
            published += 1
        return published

    def rates_hz(self, now: float | None = None) -> dict[str, float]:
        """Publish rate per body and of source frames (key ``frames``), Hz."""
        rates = {name: m.rate(now) for name, m in self._meters.items()}
        rates["frames"] = self._frame_meter.rate(now)
        return rates

    def report(self, now: float | None = None) -> str:
        """One status line: frame rate, and per body rate, sent, missing and invalid counts."""
        rates = self.rates_hz(now)
        parts = [f"frames {self.counts['frames']} ({rates['frames']:.1f} Hz)"]
        for name in self._bodies:
            c = self.counts
            parts.append(
                f"{name} {rates[name]:.1f} Hz sent {c[f'sent_{name}']} "
                f"missing {c[f'missing_{name}']} invalid {c[f'invalid_{name}']}"
            )
        return " | ".join(parts)

    def run(
        self,
        stop: threading.Event | None = None,
        max_frames: int = 0,
        report_every_s: float = 1.0,
        out: TextIO | None = None,
    ) -> None:
        """Relay frames until ``stop`` is set or ``max_frames`` (0: no limit) were read."""
        next_report = self._clock() + report_every_s
        while not (stop is not None and stop.is_set()):
            if max_frames and self.counts["frames"] >= max_frames:
                break
            self.step()
            now = self._clock()
            if out is not None and report_every_s > 0.0 and now >= next_report:
                print(self.report(now), file=out, flush=True)
                next_report = now + report_every_s
        if out is not None:
            print(self.report(), file=out, flush=True)

    def close(self) -> None:
        """Close the socket, the source and the relay's own context; safe to call twice."""
        if not self._socket.closed:
            self._socket.close(linger=0)
        self._source.close()
        if self._own_context and not self._context.closed:
            self._context.term()


def parse_options(items: Sequence[str]) -> dict[str, str]:
    """``["key=value", ...]`` -> dict, for the motioncapture backend's settings."""
    options: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise RelayError(f"--option expects key=value, got {item!r}")
        options[key] = value
    return options


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mocap_relay",
        description="Relay a motion-capture system's rigid bodies to the swooper ZMQ pose schema.",
    )
    p.add_argument(
        "--type",
        required=True,
        help=f"fake (synthetic circle) or a motioncapture type: {', '.join(MOTIONCAPTURE_TYPES)}",
    )
    p.add_argument("--host", default="localhost", help="mocap server host name or address")
    p.add_argument(
        "--bodies",
        default="drone,object",
        help="published names, optionally =mocap name: drone=Swooper,object=Foam",
    )
    p.add_argument("--bind", default="tcp://0.0.0.0:5560", help="ZMQ PUB endpoint to bind")
    p.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra motioncapture setting (repeatable), e.g. port=22222",
    )
    p.add_argument("--rate", type=float, default=150.0, help="fake source frame rate, Hz")
    p.add_argument("--stats-interval", type=float, default=1.0, help="seconds between reports")
    p.add_argument("--frames", type=int, default=0, help="stop after this many frames (0: never)")
    p.add_argument("--sndhwm", type=int, default=1000, help="ZMQ send high-water mark")
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=5.0,
        help="seconds to wait for a vicon/qualisys server before giving up (0: no probe)",
    )
    return p


def make_source(kind: str, host: str, bodies: Mapping[str, str], **kw: Any) -> FrameSource:
    """The frame source for ``--type``."""
    if kind == "fake":
        return CircleSource(list(bodies.values()), rate_hz=kw.get("rate_hz", 150.0))
    return MotionCaptureSource(
        kind, host, kw.get("options"), connect_timeout_s=kw.get("connect_timeout_s", 5.0)
    )


def main(argv: Sequence[str] | None = None, out: TextIO | None = None) -> int:
    """Command-line entry point; returns the process exit code."""
    args = build_parser().parse_args(argv)
    out = out or sys.stdout
    try:
        bodies = parse_bodies(args.bodies)
        source = make_source(
            args.type,
            args.host,
            bodies,
            rate_hz=args.rate,
            options=parse_options(args.option),
            connect_timeout_s=args.connect_timeout,
        )
        relay = Relay(source, bodies, args.bind, sndhwm=args.sndhwm)
    except RelayError as e:
        print(f"mocap_relay: {e}", file=sys.stderr)
        return 2
    mapping = ", ".join(f"{src} -> {pub}" for pub, src in bodies.items())
    print(f"mocap_relay: {args.type} -> {args.bind} ({mapping})", file=out, flush=True)
    try:
        relay.run(max_frames=args.frames, report_every_s=args.stats_interval, out=out)
    except KeyboardInterrupt:
        print(relay.report(), file=out, flush=True)
    except Exception as e:
        print(f"mocap_relay: source failed: {e}", file=sys.stderr)
        return 1
    finally:
        relay.close()
    return 0
