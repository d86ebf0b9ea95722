"""Wire-level HIL: the MSP-speaking simulated FC on a pty, the mocap publisher, the gripper
side channel, and one realtime wire-level mission."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
import os
import tty
from types import SimpleNamespace

import numpy as np
import pytest
import zmq

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.link import (
    BetaflightLink,
    acc_to_m_s2,
    attitude_to_rad,
    gyro_to_rad_s,
)
from swooper_rt.betaflight.msp import Cmd
from swooper_rt.betaflight.rc import RcEncoder
from swooper_rt.betaflight.setup import setup_problems
from swooper_rt.clock import WallClock
from swooper_rt.config import Config, load_config
from swooper_rt.drivers.gripper import ServoGripper, pulse_for_width
from swooper_rt.drivers.mocap import decode_pose
from swooper_rt.hil.fc_server import (
    FAILSAFE_DELAY_S,
    RX_LOSS_S,
    MspFcServer,
    SerialTask,
    internal_rc_order,
    msp_attitude,
    raw_acc,
    raw_gyro,
)
from swooper_rt.hil.scenario import find_scenario, load_scenario
from swooper_rt.hil.twin import Twin
from swooper_rt.hil.wire import (
    MocapPublisher,
    ServoPulseForward,
    WireEndpoints,
    run_wire_mission,
    wire_config,
)
from swooper_rt.samples import Inbox
from tests.conftest import CONFIG_DIR

pytestmark = pytest.mark.hil


def config() -> Config:
    return load_config(CONFIG_DIR / "hil.yaml")


@pytest.fixture
def twin():
    cfg = config()
    t = Twin(cfg, load_scenario(find_scenario("default")), seed=3)
    yield t
    t.close()


# --------------------------------------------------------------------------- units and signs


@pytest.mark.parametrize("lsb", [16.384, 16.4])
def test_raw_gyro_is_the_inverse_of_the_links_conversion(lsb: float) -> None:
    rng = np.random.default_rng(0)
    for w in rng.uniform(-30.0, 30.0, size=(50, 3)):
        back = gyro_to_rad_s(raw_gyro(w, lsb), lsb)
        assert np.allclose(back, w, atol=math.radians(0.5 / lsb) + 1e-12)


def test_raw_gyro_saturates_at_i16() -> None:
    assert raw_gyro([100.0, -100.0, 0.0], 16.384) == (32767, -32768, 0)


@pytest.mark.parametrize("one_g", [256.0, 2048.0])
def test_raw_acc_is_the_inverse_of_the_links_conversion(one_g: float) -> None:
    rng = np.random.default_rng(1)
    for f in rng.uniform(-40.0, 40.0, size=(50, 3)):
        back = acc_to_m_s2(raw_acc(f, one_g), one_g)
        assert np.allclose(back, f, atol=9.80665 * 0.5 / one_g + 1e-12)
    assert raw_acc([0.0, 0.0, 9.80665], one_g) == (0, 0, int(one_g))


def test_attitude_round_trips_through_the_link_with_betaflight_signs() -> None:
    a = msp_attitude(math.radians(20.0), math.radians(10.0), math.radians(30.0))
    assert a.roll_decideg == 200
    assert a.pitch_decideg == -100  # project pitch nose-down positive, Betaflight nose-up
    assert a.yaw_deg == 330  # counter-clockwise yaw is a heading west of north
    back = attitude_to_rad(a)
    assert np.allclose(back, np.radians([20.0, 10.0, 30.0]), atol=math.radians(1.0))


def test_msp_rc_reports_the_internal_channel_order() -> None:
    channels = (1100, 1200, 1300, 1400, 1900, 1000)
    assert internal_rc_order(channels, "AETR") == (1100, 1200, 1400, 1300, 1900, 1000)
    assert internal_rc_order(channels, "TAER") == (1200, 1300, 1400, 1100, 1900, 1000)


# --------------------------------------------------------------------------- the MSP server


def request(server: MspFcServer, cmd: int, payload: bytes = b"", version: int = 1):
    frames = msp.MspParser().feed(server.handle(msp.MspFrame(cmd, payload, version, "<"), 0.0))
    assert len(frames) == 1
    return frames[0]


def test_server_identifies_as_betaflight_with_the_config_rates(twin: Twin) -> None:
    cfg = config()
    s = MspFcServer(twin, cfg)
    assert msp.decode_fc_variant(request(s, Cmd.FC_VARIANT).payload) == "BTFL"
    assert msp.decode_api_version(request(s, Cmd.API_VERSION).payload).text == "1.47"
    tuning = msp.decode_rc_tuning(request(s, Cmd.RC_TUNING).payload)
    for k, v in tuning.rate_profile_fields().items():
        assert v == getattr(cfg.rates, k), k
    ids = msp.decode_box_ids(request(s, Cmd.BOXIDS).payload)
    names = msp.decode_box_names(request(s, Cmd.BOXNAMES).payload)
    assert ids[0] == msp.BoxId.ARM and names[0] == "ARM" and len(ids) == len(names)
    ranges = msp.decode_mode_ranges(request(s, Cmd.MODE_RANGES).payload)
    assert ranges[0].permanent_id == msp.BoxId.ARM
    assert ranges[0].start_us <= cfg.drivers.fc.arm_us <= ranges[0].end_us


def test_server_replies_in_the_version_asked_and_refuses_unknown_commands(twin: Twin) -> None:
    s = MspFcServer(twin, config())
    for version in (1, 2, 3):
        f = request(s, Cmd.API_VERSION, version=version)
        assert f.version == version and f.direction == ">"
    err = request(s, 77)
    assert err.direction == "!" and err.payload == b""
    assert s.counts["error_replies"] == 1


def test_status_reports_rxloss_until_rc_then_arms(twin: Twin) -> None:
    cfg = config()
    s = MspFcServer(twin, cfg)
    status = msp.decode_status(request(s, Cmd.STATUS_EX).payload)
    assert "RXLOSS" in status.arming_disable_names and not status.box_active(0)
    enc = RcEncoder(cfg.rates, cfg.drivers.fc)
    frame = msp.MspFrame(
        Cmd.SET_RAW_RC, msp.encode_set_raw_rc(enc.encode(0.0, np.zeros(3), True)), 1, "<"
    )
    for _ in range(10):
        s.handle(frame, twin.t)
        twin.step_to(twin.t + 0.02)
    status = msp.decode_status(request(s, Cmd.STATUS_EX).payload)
    assert status.arming_disable_names == () and status.box_active(0)
    assert twin.fc.armed


def test_multiple_msp_bundles_read_commands_only(twin: Twin) -> None:
    s = MspFcServer(twin, config())
    reply = request(s, 230, bytes((Cmd.RAW_IMU, Cmd.ATTITUDE, Cmd.SET_RAW_RC))).payload
    assert reply[0] == 18 and reply[19] == 6 and reply[26] == 0
    assert s.counts["rc_frames"] == 0


def test_failsafe_stage_two_disarms_after_the_delay(twin: Twin) -> None:
    cfg = config()
    s = MspFcServer(twin, cfg)
    enc = RcEncoder(cfg.rates, cfg.drivers.fc)
    frame = msp.encode_set_raw_rc(enc.encode(0.0, np.zeros(3), True))
    s.handle(msp.MspFrame(Cmd.SET_RAW_RC, frame, 1, "<"), 0.0)
    twin.step_to(0.1)
    assert twin.fc.armed
    s.check_failsafe(RX_LOSS_S + 0.01)
    assert s.failsafe_stage == 1
    twin.step_to(RX_LOSS_S + 0.1)
    assert twin.fc.armed and twin.fc.rc.throttle == 0.0
    assert "FAILSAFE" in msp.decode_status(request(s, Cmd.STATUS_EX).payload).arming_disable_names
    s.check_failsafe(RX_LOSS_S + FAILSAFE_DELAY_S + 0.01)
    twin.step_to(RX_LOSS_S + FAILSAFE_DELAY_S + 0.1)
    assert s.failsafe_stage == 2 and not twin.fc.armed


def test_serial_task_answers_one_command_per_run(twin: Twin) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    try:
        task = SerialTask(master, MspFcServer(twin, config()))
        os.write(slave, msp.encode(Cmd.API_VERSION) + b"\x00garbage" + msp.encode(Cmd.FC_VARIANT))
        assert task.run_once(0.0)
        parser = msp.MspParser()
        first = parser.feed(os.read(slave, 1024))
        assert [f.cmd for f in first] == [Cmd.API_VERSION]
        assert task.run_once(0.01)
        assert [f.cmd for f in parser.feed(os.read(slave, 1024))] == [Cmd.FC_VARIANT]
        assert not task.run_once(0.02)
        assert task.parser.stats["garbage_bytes"] > 0
        oversize = msp.encode(Cmd.SET_RAW_RC, bytes(200))
        os.write(slave, oversize)
        assert not task.run_once(0.03)
        assert task.parser.stats["oversize"] == 1
    finally:
        os.close(master)
        os.close(slave)


def test_betaflight_link_handshakes_and_flies_rc_through_the_pty(twin: Twin) -> None:
    """The daemon's unchanged link on the pty: identify() passes its checks, IMU arrives in SI,
    SET_RAW_RC reaches the twin's receiver and MSP_RC reads it back."""
    cfg = config()
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    wcfg = wire_config(cfg, WireEndpoints(os.ttyname(slave), "tcp://127.0.0.1:1"))
    task = SerialTask(master, MspFcServer(twin, wcfg))
    link = BetaflightLink(wcfg.drivers.fc, wcfg.rates)

    async def fc_side() -> None:
        clock = WallClock()
        t0 = clock.now()
        while True:
            t = clock.now() - t0
            twin.step_to(t)
            task.run_once(t)
            await asyncio.sleep(1.0 / cfg.hil.serial_update_rate_hz)

    async def main() -> tuple[dict, tuple[int, ...], Inbox]:
        server = asyncio.create_task(fc_side())
        try:
            info = await link.start()
            inbox = Inbox()
            enc = RcEncoder(wcfg.rates, wcfg.drivers.fc)
            link.set_rc(enc.encode(0.0, np.zeros(3), True))
            runner = asyncio.create_task(link.run(inbox, WallClock()))
            # at least 0.6 s, and until 20 IMU samples came (a loaded CI host is slower)
            await asyncio.sleep(0.6)
            for _ in range(50):
                if link.stats["imu_samples"] >= 20:
                    break
                await asyncio.sleep(0.1)
            rc = await link.read_rc()
            await link.close()
            await asyncio.wait_for(runner, 2.0)
            return info, rc, inbox
        finally:
            server.cancel()

    try:
        info, rc, inbox = asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)
    assert setup_problems(info, link.cfg, link.expected_rates) == []
    assert info["variant"] == "BTFL" and "RX_MSP" in info["features"]
    _, imu, status = inbox.drain()
    assert len(imu) >= 20
    level = np.mean([s.accel for s in imu], axis=0)
    assert level[2] == pytest.approx(9.81, abs=0.3) and abs(level[0]) < 0.3
    assert twin.fc.armed and status is not None and status.armed
    assert rc[3] == 1000 and rc[4] == wcfg.drivers.fc.arm_us  # R, P, Y, T, AUX1
    assert link.stats["timeouts"] == 0


# --------------------------------------------------------------------------- mocap and gripper


def test_mocap_publisher_sends_schema_poses_at_the_mocap_rate(twin: Twin) -> None:
    cfg = config()
    pub = MocapPublisher(twin, cfg)
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVTIMEO, 2000)
    sub.connect(pub.endpoint)
    try:
        assert pub.endpoint.startswith("tcp://127.0.0.1:")
        import time

        time.sleep(0.3)
        twin.step_to(1.0)
        pub.publish_due(1.0)
        poses = []
        # the messages cross a TCP socket: drain until it stays quiet for 0.5 s (a NOBLOCK
        # drain straight after publishing saw 1 of 150 poses once in a CI run)
        while sub.poll(500):
            poses.append(decode_pose(sub.recv_multipart()))
        drone = [p for p in poses if p.body == cfg.drivers.mocap.drone_body]
        assert len(drone) == pytest.approx(cfg.hil.mocap_rate_hz * 1.0, abs=2)
        assert {p.body for p in poses} == {"drone", "object"}
        assert all(b.seq == a.seq + 1 for a, b in itertools.pairwise(drone))
        assert drone[-1].position[2] == pytest.approx(twin.truth().position[2], abs=0.01)
    finally:
        sub.close(0)
        ctx.term()
        pub.close()


def test_the_servo_pulse_width_goes_to_the_twin_when_it_changes() -> None:
    cfg = config()
    g = dataclasses.replace(cfg.drivers.gripper, close_time_s=0.0, pin_factory="mock")
    sent: list[float] = []
    grip = ServoGripper(g)
    forward = ServoPulseForward(grip, SimpleNamespace(send=lambda m: sent.append(m[1])))
    try:
        assert sent[-1] == pytest.approx(
            pulse_for_width(g.initial_width, g.closed_pulse_s, g.open_pulse_s)
        )
        grip.command(-1.0, 0.0)
        forward.forward()
        assert sent[-1] == pytest.approx(g.closed_pulse_s)
        n = len(sent)
        grip.command(-1.0, 0.1)
        forward.forward()
        assert len(sent) == n  # unchanged pulse: nothing sent
        grip.command(0.0, 0.2)
        forward.forward()
        assert sent[-1] == pytest.approx((g.closed_pulse_s + g.open_pulse_s) / 2)
    finally:
        grip.close()


def test_wire_config_points_the_real_drivers_at_the_twin() -> None:
    cfg = wire_config(config(), WireEndpoints("/dev/pts/99", "tcp://127.0.0.1:5999"), "classical")
    d = cfg.drivers
    assert (d.fc.kind, d.fc.port, d.mocap.kind, d.mocap.endpoint, d.gripper.kind) == (
        "msp", "/dev/pts/99", "zmq", "tcp://127.0.0.1:5999", "gpiozero",
    )  # fmt: skip


# --------------------------------------------------------------------------- the mission


def test_wire_level_mission_succeeds_with_the_classical_controller() -> None:
    """Realtime (~12 s): the twin in its own process, the daemon's real MSP, mocap and servo
    drivers against it."""
    # A realtime run shares the host with the rest of the suite: one missed grasp without a
    # crash was seen in ~20 runs (a clean-clone CI run, 2026-12-15). That case alone is
    # flown once more; a crash, or a second miss, fails.
    scenario = load_scenario(find_scenario("default"))
    result = run_wire_mission(config(), scenario, 0, "classical")
    if not result.success and not result.crashed and result.reason == "no grasp":
        result = run_wire_mission(config(), scenario, 0, "classical")
    assert result.success, (result.reason, result.events)
    assert result.grasped and result.landed and not result.crashed
    assert result.final_phase == "DISARMED"
    assert 5.0 < result.mission_time_s < 30.0
    t = result.timing
    assert t["link_timeouts"] == 0 and t["link_rc_sent"] > 20 * result.mission_time_s
    assert t["link_imu_samples"] > 30 * result.mission_time_s
