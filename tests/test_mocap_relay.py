"""The ground relay: sources -> ZMQ schema -> the onboard ZmqMocap driver."""

from __future__ import annotations

import asyncio
import io
import itertools
import math
import socket
import sys
import threading

import numpy as np
import pytest

from swooper_rt.config import MocapDriverConfig
from swooper_rt.drivers.mocap import ZmqMocap
from swooper_rt.drivers.mocap_relay import (
    CircleSource,
    MotionCaptureSource,
    Relay,
    RelayError,
    circle_pose,
    main,
    parse_bodies,
    probe_tcp,
)
from swooper_rt.samples import Inbox


class ManualClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    async def sleep_until(self, t: float) -> None:
        await asyncio.sleep(0)

    async def sleep(self, dt: float) -> None:
        await asyncio.sleep(0)


class ListSource:
    """Frames handed in by the test, one per ``next_frame``."""

    def __init__(self, frames: list[dict]) -> None:
        self.frames = list(frames)
        self.closed = False

    def next_frame(self) -> dict:
        return self.frames.pop(0)

    def close(self) -> None:
        self.closed = True


class SimTime:
    """A monotonic clock and sleep for pacing tests without waiting."""

    def __init__(self) -> None:
        self.t = 1000.0

    def clock(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


async def relay_into_driver(
    relay: Relay, endpoint: str, n_poses: int, timeout: float = 10.0
) -> tuple[ZmqMocap, Inbox]:
    """Run ``relay`` in a thread until the driver has received ``n_poses`` poses."""
    drv = ZmqMocap(MocapDriverConfig(endpoint=endpoint))
    await drv.start()
    inbox = Inbox(limit=100000)
    task = asyncio.create_task(drv.run(inbox, ManualClock(5.0)))
    stop = threading.Event()
    thread = threading.Thread(target=relay.run, kwargs={"stop": stop, "report_every_s": 0})
    thread.start()
    try:
        for _ in range(int(timeout / 0.01)):
            if len(inbox.mocap) >= n_poses:
                break
            await asyncio.sleep(0.01)
    finally:
        stop.set()
        thread.join(5.0)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        await drv.close()
        relay.close()
    assert len(inbox.mocap) >= n_poses, f"driver got {len(inbox.mocap)} of {n_poses} poses"
    return drv, inbox


def test_circle_pose_is_on_the_circle_and_faces_ahead() -> None:
    for t in (0.0, 1.3, 4.0, 7.9):
        p, q = circle_pose(t, 1.5, 8.0, 1.2)
        assert math.hypot(p[0], p[1]) == pytest.approx(1.5)
        assert p[2] == 1.2
        yaw = 2.0 * math.atan2(q[3], q[0])
        velocity_dir = math.atan2(p[0], -p[1])  # tangent of a counter-clockwise circle
        assert math.remainder(yaw - velocity_dir, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_circle_source_paces_on_absolute_deadlines() -> None:
    sim = SimTime()
    src = CircleSource(["drone", "object"], rate_hz=150.0, clock=sim.clock, sleep=sim.sleep)
    t0 = sim.t
    for _ in range(151):
        frame = src.next_frame()
    assert sim.t - t0 == pytest.approx(1.0)
    assert set(frame) == {"drone", "object"}
    np.testing.assert_array_equal(frame["object"][0], [1.0, 0.0, 0.0])


async def test_fake_relay_publishes_what_the_driver_receives(tmp_path) -> None:
    endpoint = f"ipc://{tmp_path}/mocap.sock"
    rate = 300.0
    relay = Relay(
        CircleSource(["drone", "object"], rate_hz=rate), parse_bodies("drone,object"), endpoint
    )
    drv, inbox = await relay_into_driver(relay, endpoint, 200)
    mocap, _, _ = inbox.drain()
    drone = [s for s in mocap if s.body == "drone"]
    obj = [s for s in mocap if s.body == "object"]
    assert len(drone) > 50 and len(obj) > 50
    seqs = [s.seq for s in drone]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # in order, none lost once joined
    for s in drone:
        p, q = circle_pose(s.seq / rate, 1.0, 8.0, 1.0)
        np.testing.assert_allclose(s.position, p, atol=1e-12)
        np.testing.assert_allclose(s.quaternion, q, atol=1e-12)
        assert s.t == pytest.approx(5.0 - MocapDriverConfig().latency_s)
    assert all(np.array_equal(s.position, [1.0, 0.0, 0.0]) for s in obj)
    t_src = [s.t_source for s in drone]
    assert all(b > a for a, b in itertools.pairwise(t_src))
    assert drv.stats.get("dropped_malformed", 0) == 0
    assert "seq_gaps" not in drv.stats


async def test_relay_renames_mocap_bodies(tmp_path) -> None:
    endpoint = f"ipc://{tmp_path}/mocap.sock"
    bodies = parse_bodies("drone=Swooper1, object=FoamBlock")
    relay = Relay(CircleSource(["Swooper1", "FoamBlock"], rate_hz=300.0), bodies, endpoint)
    _, inbox = await relay_into_driver(relay, endpoint, 20)
    assert {s.body for s in inbox.mocap} == {"drone", "object"}


def test_missing_and_invalid_bodies_are_counted_not_published(tmp_path) -> None:
    p = np.array([0.0, 0.0, 1.0])
    frames = [
        {"drone": (p, IDENTITY), "object": (p, IDENTITY)},
        {"drone": (p, IDENTITY)},
        {"drone": (np.array([np.nan, 0.0, 0.0]), IDENTITY), "object": (p, np.zeros(4))},
    ]
    src = ListSource(frames)
    sim = SimTime()
    relay = Relay(src, parse_bodies("drone,object"), f"ipc://{tmp_path}/r.sock", clock=sim.clock)
    assert [relay.step(), relay.step(), relay.step()] == [2, 1, 0]
    c = relay.counts
    assert (c["sent_drone"], c["sent_object"]) == (2, 1)
    assert (c["missing_object"], c["invalid_drone"], c["invalid_object"]) == (1, 1, 1)
    assert "missing 1 invalid 1" in relay.report()
    relay.close()
    relay.close()
    assert src.closed


def test_relay_rate_statistics() -> None:
    sim = SimTime()
    src = CircleSource(["drone"], rate_hz=120.0, clock=sim.clock, sleep=sim.sleep)
    relay = Relay(src, {"drone": "drone"}, "inproc://rates", clock=sim.clock)
    for _ in range(240):
        relay.step()
    rates = relay.rates_hz()
    assert rates["drone"] == pytest.approx(120.0, rel=1e-6)
    assert rates["frames"] == pytest.approx(120.0, rel=1e-6)
    assert relay.rates_hz(sim.t + 5.0)["drone"] == 0.0
    relay.close()


def test_cli_fake_runs_and_reports(tmp_path) -> None:
    out = io.StringIO()
    code = main(
        [
            "--type",
            "fake",
            "--bind",
            f"ipc://{tmp_path}/c.sock",
            "--rate",
            "500",
            "--frames",
            "100",
            "--stats-interval",
            "0.05",
        ],
        out=out,
    )
    assert code == 0
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("mocap_relay: fake ->")
    assert lines[-1].startswith("frames 100 ")
    assert "drone" in lines[-1] and "sent 100" in lines[-1]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--type", "fake", "--bodies", ","], "no body"),
        (["--type", "fake", "--bodies", "a,a"], "repeated"),
        (["--type", "fake", "--bind", "nonsense://x"], "cannot bind"),
        (["--type", "mock", "--option", "novalue"], "key=value"),
        (["--type", "definitely_not_a_mocap"], "Unknown motion capture type"),
    ],
)
def test_cli_errors_exit_2_with_a_message(argv, needle, capsys) -> None:
    assert main(argv, out=io.StringIO()) == 2
    assert needle in capsys.readouterr().err


def test_missing_motioncapture_package_is_a_clear_error(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "motioncapture", None)
    with pytest.raises(RelayError, match="pip install motioncapture"):
        MotionCaptureSource("vicon", "192.0.2.1")


def test_unreachable_server_is_refused_before_connect() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RelayError, match=f"127.0.0.1:{port}"):
        probe_tcp("127.0.0.1", port, 1.0)


def test_motioncapture_quaternion_order_becomes_wxyz() -> None:
    pytest.importorskip("motioncapture")
    q = np.array([1.0, 2.0, 3.0, 4.0]) / math.sqrt(30.0)
    spec = "drone(0.5,-0.25,1.5,{:.7f},{:.7f},{:.7f},{:.7f})".format(*q)
    src = MotionCaptureSource("mock", "", {"rigid_bodies": spec, "frequency": "1000"})
    frame = src.next_frame()
    position, quaternion = frame["drone"]
    np.testing.assert_allclose(position, [0.5, -0.25, 1.5], atol=1e-6)
    np.testing.assert_allclose(quaternion, q, atol=1e-6)
    src.close()


async def test_motioncapture_mock_through_relay_to_driver(tmp_path) -> None:
    pytest.importorskip("motioncapture")
    endpoint = f"ipc://{tmp_path}/m.sock"
    spec = "drone(0,0,1,0.7071068,0,0,0.7071068);object(1,2,0,1,0,0,0)"
    src = MotionCaptureSource("mock", "", {"rigid_bodies": spec, "frequency": "500"})
    relay = Relay(src, parse_bodies("drone,object"), endpoint)
    _, inbox = await relay_into_driver(relay, endpoint, 10)
    drone = next(s for s in inbox.mocap if s.body == "drone")
    obj = next(s for s in inbox.mocap if s.body == "object")
    yaw = 2.0 * math.atan2(drone.quaternion[3], drone.quaternion[0])
    assert yaw == pytest.approx(math.pi / 2, abs=1e-6)
    np.testing.assert_allclose(obj.position, [1.0, 2.0, 0.0], atol=1e-6)
