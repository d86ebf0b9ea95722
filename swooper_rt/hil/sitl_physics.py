"""Firmware-in-the-loop physics: the twin flown by Betaflight SITL's motor outputs, in its own
process at 1 kHz.

Started by :func:`start_physics_process` as ``python -m swooper_rt.hil.sitl_physics --child
FD`` (a socketpair as control pipe, the wire twin's protocol: ``("gripper", pulse_s)`` and
``("stop",)`` in; ``("truth", Truth, crashed, new events)`` at 30 Hz and at the end ``("done",
events, truth, stats)`` out). Every physics step (:data:`PHYSICS_HZ`, wall clock) it

- takes the newest SITL motor packet (UDP 9002, motors M1..M4 = rear right, front right,
  rear left, front left, 0..1) into :class:`ExternalMotorFc`,
- steps the pybullet twin,
- sends the twin's state to UDP 9003 (:func:`swooper_rt.betaflight.sitl.pack_state`: FLU -> the
  firmware's axes, IMU noise and bias of the twin),

and publishes mocap on ZMQ as the wire twin does. Two measured causes of the earlier
take-off crashes are designed out here:

- **The firmware's clock.** The SITL sets ``simRate = dt_packet / dt_received`` for every
  state packet whose timestamp advanced by less than 20 ms, and runs its clock at that rate
  until the next packet. Packets that queue up while its UDP thread is not scheduled arrive
  microseconds apart: ``simRate`` jumps to ~100, the firmware's time leaps past the 150 ms
  RX timeout, RXLOSS, failsafe, the motors stop in flight.
  :func:`~swooper_rt.betaflight.sitl.state_timestamp` steps by 25 ms (> 20 ms) per packet, so
  ``simRate`` stays at its initial 1.0 and the firmware runs on the wall clock like the daemon.
- **CPU starvation.** On a loaded 2-core host the SITL's PID thread and this loop were
  descheduled for 10-20 ms at a time: motor outputs reached the physics 270 times/s instead
  of 1000 and were held up to 20 ms, enough to make the default-gain rate loop oscillate at
  ~10 Hz and diverge. :func:`raise_priority` puts this loop and the SITL's threads on
  ``SCHED_FIFO`` (or, without the privilege, nice -10); both are light (about 15-20 % of a
  core each).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing.connection
import os
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt.betaflight.sitl import (
    MOTOR_FORMAT,
    MOTOR_PORT,
    STATE_PORT,
    SimState,
    SitlError,
    motors_in_betaflight_order,
    pack_state,
    state_timestamp,
)
from swooper_rt.config import Config
from swooper_rt.drivers.gripper import width_for_pulse
from swooper_rt.hil.airframe import MOTOR_SPIN_YAW, Airframe
from swooper_rt.hil.scenario import Scenario
from swooper_rt.hil.simfc import MIN_BATTERY_GAIN
from swooper_rt.hil.twin import Twin
from swooper_rt.hil.wire import MocapPublisher
from swooper_rt.realtime import raise_priority

PHYSICS_HZ = 1000.0
"""Physics and state-packet rate (Hz); pybullet DIRECT steps this scene in ~40 µs."""
TRUTH_RATE_HZ = 30.0
MIN_SLEEP_S = 0.0002
"""Every loop iteration sleeps at least this long, so a late loop never spins at RT priority."""
READY_TIMEOUT_S = 60.0


class ExternalMotorFc:
    """Stands in for the twin's :class:`~swooper_rt.hil.simfc.SimFc`: motor commands (0..1,
    motors 1..4) come from outside (the SITL) instead of a simulated rate loop.

    Same motor model as SimFc: first-order lag with the airframe's time constant,
    thrust ``k ((1-q) u + q u^2)`` with the battery's sagging gain, rotor drag torque.
    """

    def __init__(
        self, airframe: Airframe, thrust_gain: float = 1.0, battery_sag_per_min: float = 0.0
    ) -> None:
        self.airframe = airframe
        self.thrust_gain = thrust_gain
        self.battery_sag_per_min = battery_sag_per_min
        self.commands: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._motor = [0.0, 0.0, 0.0, 0.0]
        self._yaw_k = tuple(airframe.torque_per_thrust_m * s for s in MOTOR_SPIN_YAW)
        self.armed_time_s = 0.0
        self.rc_rejected = 0
        self.commands_rejected = 0
        self.arming_disable_flags: tuple[str, ...] = ()
        self.airmode_active = False

    @property
    def armed(self) -> bool:
        """Whether the firmware is driving the motors (any output above zero)."""
        return max(self.commands) > 0.0

    @property
    def motor(self) -> list[float]:
        return list(self._motor)

    @property
    def battery_gain(self) -> float:
        return max(MIN_BATTERY_GAIN, 1.0 - self.battery_sag_per_min * self.armed_time_s / 60.0)

    def set_commands(self, motors: Sequence[float]) -> None:
        """Motor outputs 0..1, motors 1..4 (Betaflight order); bad packets are counted."""
        values = [float(m) for m in motors]
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            self.commands_rejected += 1
            return
        c = [min(1.0, max(0.0, v)) for v in values]
        self.commands = (c[0], c[1], c[2], c[3])

    def push_rc(self, t: float, channels_us: Sequence[int]) -> None:
        self.rc_rejected += 1

    def rebase(self, start_time: float) -> None:
        """Nothing is timed inside (the twin's rebase hook)."""

    def step(self, t: float, dt: float, gyro: Sequence[float], tilt: float) -> list[float]:
        """Advance the motor lag by ``dt``; per-motor thrust (N), motors 1..4."""
        if self.armed:
            self.armed_time_s += dt
        a = 1.0 - math.exp(-dt / self.airframe.motor_time_constant_s)
        self._motor = [m + a * (c - m) for m, c in zip(self._motor, self.commands, strict=True)]
        k = self.airframe.max_thrust_per_motor_n * self.thrust_gain * self.battery_gain
        q = self.airframe.thrust_curve_quadratic
        return [k * ((1.0 - q) * u + q * u * u) for u in self._motor]

    def yaw_torque(self, thrusts: Sequence[float]) -> float:
        k = self._yaw_k
        return k[0] * thrusts[0] + k[1] * thrusts[1] + k[2] * thrusts[2] + k[3] * thrusts[3]


def attach_external_motors(twin: Twin) -> ExternalMotorFc:
    """Replace the twin's simulated FC by motor commands from outside; returns the new FC."""
    old = twin.fc
    fc = ExternalMotorFc(twin.airframe, old.thrust_gain, old.battery_sag_per_min)
    twin.fc = fc  # type: ignore[assignment]
    return fc


def sim_state(twin: Twin) -> SimState:
    """The twin's state as the SITL's sensors see it (project frames; IMU noise and bias)."""
    truth = twin.truth()
    gyro, accel = twin.imu_sample()
    return SimState(
        gyro=gyro,
        specific_force=accel,
        quaternion=truth.quaternion,
        velocity=truth.velocity,
        position=truth.position,
    )


def percentile_ms(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile of ``values`` (s) in ms, rounded to 0.01; 0 when empty."""
    return round(float(np.percentile(np.asarray(values), q)) * 1e3, 2) if values else 0.0


class SitlPhysics:
    """The physics process's realtime loop: twin + SITL UDP + mocap publisher + control pipe."""

    def __init__(
        self,
        cfg: Config,
        scenario: Scenario,
        seed: int,
        conn: multiprocessing.connection.Connection | None = None,
        physics_hz: float = PHYSICS_HZ,
        host: str = "127.0.0.1",
    ) -> None:
        cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, physics_hz=physics_hz))
        self.cfg = cfg
        self.conn = conn
        self.host = host
        self._rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._rx.bind((host, MOTOR_PORT))
        except OSError as e:
            self._rx.close()
            raise SitlError(f"cannot bind UDP {MOTOR_PORT} (another SITL user?): {e}") from e
        self._rx.setblocking(False)
        self._tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.twin = Twin(cfg, scenario, seed)
        self.motors = attach_external_motors(self.twin)
        self.mocap = MocapPublisher(self.twin, cfg)
        g = cfg.drivers.gripper
        self._pulses = (g.closed_pulse_s, g.open_pulse_s)
        self._stop = False
        self._sent_events = 0
        self.state_packets = 0
        self.motor_packets = 0
        self.bad_motor_packets = 0
        self.late_steps = 0
        self.priority = "none"
        self._last_motor_t: float | None = None
        self._motor_ages: list[float] = []
        self._rate_sq = [0.0, 0.0, 0.0]
        self._rate_n = 0
        self._loop_gaps: list[float] = []

    def stop(self) -> None:
        self._stop = True

    def poll_motors(self, now: float) -> None:
        """Drain the motor socket into the motor model (newest packet wins)."""
        latest = None
        while True:
            try:
                data = self._rx.recv(64)
            except (BlockingIOError, InterruptedError):
                break
            if len(data) != MOTOR_FORMAT.size:
                self.bad_motor_packets += 1
                continue
            latest = motors_in_betaflight_order(MOTOR_FORMAT.unpack(data))
            self.motor_packets += 1
        if latest is not None:
            self.motors.set_commands(latest)
            self._last_motor_t = now

    def _add_rates(self) -> None:
        w = self.twin.truth().omega
        for i in range(3):
            self._rate_sq[i] += float(w[i]) ** 2
        self._rate_n += 1

    def rate_rms_dps(self) -> tuple[float, float, float]:
        """RMS of the true body rates (deg/s, FLU) over the armed steps: how calm the
        firmware's rate loop holds the airframe."""
        n = max(1, self._rate_n)
        r = [round(math.degrees(math.sqrt(q / n)), 2) for q in self._rate_sq]
        return r[0], r[1], r[2]

    def send_state(self) -> None:
        packet = pack_state(state_timestamp(self.state_packets), sim_state(self.twin))
        with contextlib.suppress(OSError):
            self._tx.sendto(packet, (self.host, STATE_PORT))
            self.state_packets += 1

    def _control(self) -> None:
        conn = self.conn
        if conn is None:
            return
        try:
            while conn.poll():
                msg = conn.recv()
                if msg[0] == "gripper":
                    self.twin.set_gripper_target(width_for_pulse(float(msg[1]), *self._pulses))
                elif msg[0] == "stop":
                    self._stop = True
        except (EOFError, OSError):
            self._stop = True

    def _report(self) -> None:
        if self.conn is None:
            return
        events = self.twin.events
        new = events[self._sent_events :]
        self._sent_events = len(events)
        try:
            self.conn.send(("truth", self.twin.truth(), self.twin.crashed, list(new)))
        except (BrokenPipeError, OSError):
            self._stop = True

    def run(self, max_s: float, realtime_priority: bool = True) -> None:
        """Step, exchange and publish in real time until stopped or the twin's time reaches
        ``max_s`` (s); a second call continues from the twin's time."""
        self._stop = False
        if realtime_priority:
            self.priority = raise_priority()
        dt = 1.0 / self.cfg.hil.physics_hz
        p_report = 1.0 / TRUTH_RATE_HZ
        t0 = time.monotonic() - self.twin.physics_time
        prev = self.twin.physics_time
        k, n_report = int(prev / dt), int(prev * TRUTH_RATE_HZ)
        while not self._stop:
            now = time.monotonic() - t0
            if now > max_s:
                break
            self._loop_gaps.append(now - prev)
            prev = now
            self.poll_motors(now)
            if self.motors.armed and self._last_motor_t is not None:
                self._motor_ages.append(now - self._last_motor_t)
                self._add_rates()
            if now - self.twin.physics_time > 2.0 * dt:
                self.late_steps += 1
            self.twin.step_to(now)
            self.send_state()
            self.mocap.publish_due(self.twin.physics_time)
            if now >= n_report * p_report:
                self._control()
                self._report()
                n_report = int(now / p_report) + 1
            k = max(k + 1, int(now / dt))
            delay = (k + 1) * dt - (time.monotonic() - t0)
            time.sleep(max(delay, MIN_SLEEP_S))

    def stats(self) -> dict[str, Any]:
        """Loop and link figures of the run (counts; times in ms)."""
        return {
            "physics_hz": self.cfg.hil.physics_hz,
            "priority": self.priority,
            "state_packets": self.state_packets,
            "motor_packets": self.motor_packets,
            "bad_motor_packets": self.bad_motor_packets,
            "motor_commands_rejected": self.motors.commands_rejected,
            "late_physics_steps": self.late_steps,
            "loop_gap_p99_ms": percentile_ms(self._loop_gaps[1:], 99),
            "loop_gap_max_ms": percentile_ms(self._loop_gaps[1:], 100),
            "motor_age_p50_ms": percentile_ms(self._motor_ages, 50),
            "motor_age_p99_ms": percentile_ms(self._motor_ages, 99),
            "motor_age_max_ms": percentile_ms(self._motor_ages, 100),
            **dict(
                zip(
                    ("rate_rms_roll_dps", "rate_rms_pitch_dps", "rate_rms_yaw_dps"),
                    self.rate_rms_dps(),
                    strict=True,
                )
            ),
            "mocap_published": self.mocap.published,
            "twin_time_s": round(self.twin.physics_time, 3),
        }

    def close(self) -> None:
        self.mocap.close()
        self._rx.close()
        self._tx.close()
        self.twin.close()


def serve_physics(
    cfg: Config,
    scenario: Scenario,
    seed: int,
    conn: multiprocessing.connection.Connection,
    realtime_priority: bool = True,
) -> None:
    """Process entry: run the physics, report the mocap endpoint, stream truth, hand back
    the events and stats."""
    try:
        physics = SitlPhysics(cfg, scenario, seed, conn)
    except Exception as e:
        conn.send(("error", f"SITL physics process failed to start: {e!r}"))
        return
    try:
        conn.send(("ready", physics.mocap.endpoint))
        physics.run(cfg.hil.max_mission_s + 120.0, realtime_priority)
        conn.send(("done", list(physics.twin.events), physics.twin.truth(), physics.stats()))
    except (BrokenPipeError, OSError):
        pass
    finally:
        physics.close()


def start_physics_process(
    cfg: Config, scenario: Scenario, seed: int, realtime_priority: bool = True
) -> tuple[subprocess.Popen[bytes], multiprocessing.connection.Connection, str]:
    """Start ``python -m swooper_rt.hil.sitl_physics --child FD``, hand it the config,
    scenario and seed, and wait for its mocap endpoint. Call only while holding the SITL
    host lock (it binds UDP 9002)."""
    ours, theirs = socket.socketpair()
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    proc = subprocess.Popen(
        [sys.executable, "-m", "swooper_rt.hil.sitl_physics", "--child", str(theirs.fileno())],
        pass_fds=(theirs.fileno(),),
        env=env,
        stdin=subprocess.DEVNULL,
    )
    theirs.close()
    conn = multiprocessing.connection.Connection(ours.detach())
    try:
        conn.send(("init", cfg, scenario, seed, realtime_priority))
        if not conn.poll(READY_TIMEOUT_S):
            raise SitlError("the SITL physics process did not come up")
        msg = conn.recv()
    except (EOFError, OSError, SitlError) as e:
        proc.kill()
        proc.wait(5)
        conn.close()
        raise SitlError(f"SITL physics process failed: {e}") from e
    if msg[0] != "ready":
        proc.wait(5)
        conn.close()
        raise SitlError(str(msg[1]))
    return proc, conn, str(msg[1])


def child_main(fd: int) -> int:
    """Entry of the process started by :func:`start_physics_process`."""
    conn = multiprocessing.connection.Connection(fd)
    try:
        _, cfg, scenario, seed, realtime_priority = conn.recv()
    except (EOFError, OSError, ValueError):
        return 1
    serve_physics(cfg, scenario, seed, conn, realtime_priority)
    conn.close()
    return 0


if __name__ == "__main__":
    # Through the module's own name, so objects pickled here resolve in the daemon.
    from swooper_rt.hil import sitl_physics

    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(sitl_physics.child_main(int(sys.argv[2])))
    sys.exit(2)
