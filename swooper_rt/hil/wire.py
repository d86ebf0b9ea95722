"""Wire-level HIL (``swooper-rt --hil --wire``): the twin in its own process, the daemon's
real drivers against it.

The twin process (:func:`serve_twin`, started by :func:`run_wire_mission` as
``python -m swooper_rt.hil.wire --child FD`` with a socketpair as its control
pipe, or by hand with ``python -m swooper_rt.hil.wire --serve``) runs in real
time on the wall clock and exposes

- a pty (``os.openpty()``; the slave's path from ``os.ttyname``) on which
  :class:`~swooper_rt.hil.fc_server.MspFcServer` speaks Betaflight's MSP,
  one command per serial-task run at ``hil.serial_update_rate_hz``;
- a ZMQ PUB socket on loopback (ephemeral port) publishing the drone and
  object poses in the project's mocap schema at ``hil.mocap_rate_hz``.

The daemon side is :func:`swooper_rt.app.build_runtime` of the drone's driver kinds
(:func:`wire_config`): :class:`~swooper_rt.betaflight.link.BetaflightLink` on the pty path,
:class:`~swooper_rt.drivers.mocap.ZmqMocap` on the endpoint and
:class:`~swooper_rt.drivers.gripper.ServoGripper` on gpiozero's mock pins, on the
:class:`~swooper_rt.clock.WallClock`. The gripper's side channel: the servo's pulse width is
forwarded over the control pipe (:class:`ServoPulseForward`) and the twin turns it back into
a servo target with the calibrated end pulses, so the servo driver's pulse mapping and slew
limit are in the loop.

The same pipe streams the twin's ground truth (30 Hz) and its events to the
daemon for scoring only; nothing in the daemon's control path reads it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import multiprocessing.connection
import os
import signal
import socket
import subprocess
import sys
import time
import tty
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt.app import build_runtime, choose_pilot, with_controller
from swooper_rt.clock import WallClock, run_realtime
from swooper_rt.config import (
    Config,
    default_config_path,
    find_config,
    load_config,
)
from swooper_rt.drivers.gripper import ServoGripper, width_for_pulse
from swooper_rt.drivers.mocap import encode_pose
from swooper_rt.hil.airframe import Airframe, load_airframe
from swooper_rt.hil.events import Event
from swooper_rt.hil.fc_server import MspFcServer, SerialTask
from swooper_rt.hil.scenario import Scenario, find_scenario, load_scenario
from swooper_rt.hil.scoring import MissionResult, MissionWatch, score
from swooper_rt.hil.twin import Truth, Twin
from swooper_rt.loop import Sink
from swooper_rt.realtime import raise_process_priority, raised_priority

TRUTH_RATE_HZ = 30.0
SHUTDOWN_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class WireEndpoints:
    """Where the twin process listens: the FC's pty path and the mocap PUB endpoint."""

    pty_path: str
    mocap_endpoint: str


def wire_config(cfg: Config, endpoints: WireEndpoints, controller: str | None = None) -> Config:
    """The daemon's config with its real drivers pointed at the twin process."""
    d = cfg.drivers
    drivers = dataclasses.replace(
        d,
        mocap=dataclasses.replace(d.mocap, kind="zmq", endpoint=endpoints.mocap_endpoint),
        fc=dataclasses.replace(d.fc, kind="msp", port=endpoints.pty_path, receiver="msp"),
        gripper=dataclasses.replace(d.gripper, kind="gpiozero", pin_factory="mock"),
    )
    control = cfg.control
    if controller:
        control = dataclasses.replace(control, controller=controller)  # type: ignore[arg-type]
    return dataclasses.replace(cfg, drivers=drivers, control=control)


# --------------------------------------------------------------------------- twin process


class MocapPublisher:
    """Publishes the twin's mocap samples (drone and object) on a ZMQ PUB socket."""

    def __init__(self, twin: Twin, cfg: Config, endpoint: str = "tcp://127.0.0.1:*") -> None:
        import zmq

        self._twin = twin
        self._ctx = zmq.Context()
        self._sock = self._ctx.socket(zmq.PUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.SNDHWM, 1000)
        self._sock.bind(endpoint)
        self.endpoint: str = self._sock.getsockopt(zmq.LAST_ENDPOINT).decode()
        m = cfg.drivers.mocap
        self._bodies = (("drone", m.drone_body), ("object", m.object_body))
        self.k = 0
        self.published = 0

    def publish_due(self, t: float) -> None:
        """Publish every sample whose delivery time is at or before twin time ``t`` (s)."""
        model = self._twin.mocap
        while model.delivery_time(self.k) <= t:
            for body, name in self._bodies:
                sample = self._twin.mocap_sample(body, self.k)
                if sample is not None:
                    t_src, pos, quat = sample
                    self._sock.send_multipart(encode_pose(name, self.k, t_src, pos, quat))
                    self.published += 1
            self.k += 1

    def close(self) -> None:
        self._sock.close(linger=0)
        self._ctx.term()


class TwinServer:
    """The twin process's realtime loop: physics, serial task, mocap publisher, control pipe.

    ``conn`` (a multiprocessing connection) carries ``("gripper", pulse_s)`` and
    ``("stop",)`` in, and ``("truth", Truth, crashed, new events)`` and at the
    end ``("done", events, stats)`` out. Without ``conn`` it runs until
    :meth:`stop` (the ``--serve`` entry point).
    """

    def __init__(
        self,
        cfg: Config,
        scenario: Scenario,
        seed: int,
        conn: multiprocessing.connection.Connection | None = None,
    ) -> None:
        self.cfg = cfg
        self.twin = Twin(cfg, scenario, seed)
        self.server = MspFcServer(self.twin, cfg)
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.serial = SerialTask(self.master, self.server)
        self.mocap = MocapPublisher(self.twin, cfg)
        self.endpoints = WireEndpoints(os.ttyname(self._slave), self.mocap.endpoint)
        self.conn = conn
        self._stop = False
        self._sent_events = 0
        self.late_steps = 0
        g = cfg.drivers.gripper
        self._pulses = (g.closed_pulse_s, g.open_pulse_s)

    def stop(self) -> None:
        self._stop = True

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

    def run(self, max_s: float) -> None:
        """Serve in real time until stopped (or ``max_s`` of twin time passed)."""
        hil = self.cfg.hil
        t0 = time.monotonic()
        p_phys, p_serial, p_report = (
            1.0 / hil.physics_hz,
            1.0 / hil.serial_update_rate_hz,
            (1.0 / TRUTH_RATE_HZ),
        )
        n_phys = n_serial = n_report = 0
        while not self._stop:
            now = time.monotonic() - t0
            if now > max_s:
                break
            if now >= n_phys * p_phys:
                if now - n_phys * p_phys > p_phys:
                    self.late_steps += 1
                self.twin.step_to(now)
                n_phys = int(now / p_phys) + 1
            if now >= n_serial * p_serial:
                self.serial.run_once(self.twin.t)
                n_serial = max(n_serial + 1, int(now / p_serial))
            self.mocap.publish_due(self.twin.physics_time)
            self._control()  # the servo pulse reaches the twin within one physics step
            if now >= n_report * p_report:
                self._report()
                n_report = int(now / p_report) + 1
            nxt = min(n_phys * p_phys, n_serial * p_serial, n_report * p_report)
            delay = nxt - (time.monotonic() - t0)
            if delay > 0:
                time.sleep(delay)

    def stats(self) -> dict[str, Any]:
        return {
            **self.server.counts,
            "mocap_published": self.mocap.published,
            "late_physics_steps": self.late_steps,
            "msp_garbage_bytes": self.serial.parser.stats["garbage_bytes"],
            "msp_oversize": self.serial.parser.stats["oversize"],
            "twin_time_s": round(self.twin.physics_time, 3),
        }

    def close(self) -> None:
        self.mocap.close()
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self.twin.close()


def serve_twin(
    cfg: Config, scenario: Scenario, seed: int, conn: multiprocessing.connection.Connection
) -> None:
    """Process entry: serve the twin, report endpoints, stream truth, hand back the events."""
    try:
        server = TwinServer(cfg, scenario, seed, conn)
    except Exception as e:
        conn.send(("error", f"twin process failed to start: {e!r}"))
        return
    try:
        conn.send(("ready", server.endpoints))
        server.run(cfg.hil.max_mission_s + 30.0)
        with_events = list(server.twin.events)
        conn.send(("done", with_events, server.twin.truth(), server.stats()))
    except (BrokenPipeError, OSError):
        pass
    finally:
        server.close()


# --------------------------------------------------------------------------- daemon side


@dataclass
class TwinProxy:
    """The daemon's view of the twin process's ground truth, for scoring only.

    Has the members of :class:`~swooper_rt.hil.twin.Twin` that
    :func:`~swooper_rt.hil.scoring.score` and the mission watch read.
    """

    conn: multiprocessing.connection.Connection
    airframe: Airframe | None = None
    latest: Truth | None = None
    crashed: bool = False
    events: list[Event] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    done: bool = False

    def pump(self) -> None:
        """Take every message the twin process has sent so far."""
        try:
            while self.conn.poll():
                self._take(self.conn.recv())
        except (EOFError, OSError):
            self.done = True

    def _take(self, msg: tuple) -> None:
        if msg[0] == "truth":
            _, self.latest, self.crashed, new = msg
            self.events.extend(new)
        elif msg[0] == "done":
            _, self.events, self.latest, self.stats = msg
            self.crashed = any(e.kind == "crash" for e in self.events)
            self.done = True

    def truth(self) -> Truth:
        if self.latest is None:
            z = np.zeros(3)
            q = np.array([1.0, 0.0, 0.0, 0.0])
            return Truth(0.0, z, q, z, z, z, q, 1.0, 0.0, False, False)
        return self.latest

    def finish(self, timeout_s: float) -> None:
        """Ask the twin process to stop and wait for its final events."""
        try:
            self.conn.send(("stop",))
        except (BrokenPipeError, OSError):
            return
        deadline = time.monotonic() + timeout_s
        while not self.done and time.monotonic() < deadline:
            if self.conn.poll(0.05):
                try:
                    self._take(self.conn.recv())
                except (EOFError, OSError):
                    return


class ServoPulseForward:
    """The daemon's servo line as the twin's servo sees it: the ``gpiozero`` gripper (on a
    mock pin: no GPIO here) asks for a pulse width, which goes to the twin process when it
    changes (:meth:`forward`, called after every tick and by the harness's pump, which
    covers the start and the shutdown; the twin's servo then takes 100 ms to close). The
    daemon's drivers stay exactly the drone's."""

    def __init__(self, gripper: object, conn: multiprocessing.connection.Connection) -> None:
        if not isinstance(gripper, ServoGripper):
            raise TypeError(f"the wire HIL needs drivers.gripper.kind 'gpiozero', got {gripper}")
        self._servo = gripper
        self._conn = conn
        self._last: float | None = None
        self.forward()

    def forward(self) -> None:
        pulse = self._servo.pulse_s
        if pulse > 0.0 and pulse != self._last:
            self._last = pulse
            with contextlib.suppress(BrokenPipeError, OSError):
                self._conn.send(("gripper", pulse))


def start_twin_process(
    cfg: Config, scenario: Scenario, seed: int
) -> tuple[subprocess.Popen[bytes], multiprocessing.connection.Connection, WireEndpoints]:
    """Start the twin process (``python -m swooper_rt.hil.wire --child FD``), hand it the
    config, scenario and seed over a socketpair, and wait until it reports its endpoints."""
    ours, theirs = socket.socketpair()
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    proc = subprocess.Popen(
        [sys.executable, "-m", "swooper_rt.hil.wire", "--child", str(theirs.fileno())],
        pass_fds=(theirs.fileno(),),
        env=env,
        stdin=subprocess.DEVNULL,
    )
    theirs.close()
    raise_process_priority(proc.pid)  # the simulation keeps its time on a loaded host
    conn = multiprocessing.connection.Connection(ours.detach())
    try:
        conn.send(("init", cfg, scenario, seed))
        if not conn.poll(cfg.hil.wire_ready_timeout_s):
            raise RuntimeError("wire HIL: the twin process did not come up")
        msg = conn.recv()
    except (EOFError, OSError, RuntimeError) as e:
        proc.kill()
        proc.wait(5)
        conn.close()
        raise RuntimeError(f"wire HIL: twin process failed: {e}") from e
    if msg[0] != "ready":
        proc.wait(5)
        conn.close()
        raise RuntimeError(str(msg[1]))
    return proc, conn, msg[1]


def child_main(fd: int) -> int:
    """Entry of the twin process started by :func:`start_twin_process`."""
    # a Ctrl-C reaches the whole foreground process group: the twin keeps flying while
    # the daemon lands, and stops when the daemon says so
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = multiprocessing.connection.Connection(fd)
    try:
        msg = conn.recv()
    except (EOFError, OSError):
        return 1
    _, cfg, scenario, seed = msg
    serve_twin(cfg, scenario, seed, conn)
    conn.close()
    return 0


def run_wire_mission(
    cfg: Config,
    scenario: Scenario,
    seed: int = 0,
    controller: str | None = None,
    policy_file: str | None = None,
    sinks: Sequence[Sink] = (),
) -> MissionResult:
    """Fly one realtime mission with the daemon's real drivers against the twin process;
    ``sinks``: telemetry (rerun, flight recorder) fed every tick."""
    wall0 = time.perf_counter()
    twin_cfg = with_controller(cfg, controller)
    proc, conn, endpoints = start_twin_process(twin_cfg, scenario, seed)
    proxy = TwinProxy(conn, load_airframe(twin_cfg.resolve(twin_cfg.hil.airframe)))
    try:
        wcfg = wire_config(cfg, endpoints, controller)
        choice = choose_pilot(wcfg, wcfg.control.controller, policy_file)
        rt = build_runtime(wcfg, WallClock(), pilot=choice, auto=True, sinks=sinks)
        rt.core.set_terminal(scenario.terminal_point(wcfg.mission))
        servo = ServoPulseForward(rt.gripper, conn)
        # at the tick, as a PWM line changes when the driver sets it: forwarded only by the
        # pump (every 10 ms) and read by the twin at 30 Hz, the close came up to 43 ms
        # after the command, and the classical grasp (one tick of margin at 1.3 m/s) missed
        # in 3 of 5 missions in a row
        rt.loop.sinks.append(lambda r: servo.forward())
        watch = MissionWatch(proxy, rt, max_mission_s=wcfg.hil.max_mission_s)  # type: ignore[arg-type]
        t_start = 0.0

        def stop_when(r: Any) -> bool:
            return watch(r.retimed(r.t - t_start))

        async def pump() -> None:
            while True:
                proxy.pump()
                servo.forward()
                await asyncio.sleep(1.0 / TRUTH_RATE_HZ)

        async def main() -> None:
            nonlocal t_start
            # the truth pump runs through start and shutdown: a twin process blocked on a
            # full pipe stops serving the pty and the mocap the daemon is waiting on
            pumping = asyncio.create_task(pump(), name="truth-pump")
            try:
                await rt.start()
                t_start = rt.clock.now()
                await rt.run(stop_when=stop_when)
            finally:
                pumping.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await pumping

        with raised_priority():
            run_realtime(main())
        proxy.finish(SHUTDOWN_TIMEOUT_S)
        result = score(rt, proxy, watch, seed, time.perf_counter() - wall0, scenario)  # type: ignore[arg-type]
        last = rt.loop.last
        mission_t = round(last.t - t_start, 6) if last is not None else 0.0
        timing = {**result.timing, **{f"link_{k}": v for k, v in rt.fc.stats.items()}}
        return dataclasses.replace(
            result, mission_time_s=mission_t, timing=timing, landed=bool(result.landed)
        )
    finally:
        proxy.finish(1.0)
        conn.close()
        try:
            proc.wait(SHUTDOWN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(2.0)


# --------------------------------------------------------------------------- --serve


def serve_main(argv: list[str] | None = None) -> int:
    """``python -m swooper_rt.hil.wire --serve``: print the endpoints as one JSON line, serve
    until SIGINT/SIGTERM, then print the twin's events as one JSON line."""
    ap = argparse.ArgumentParser(prog="python -m swooper_rt.hil.wire")
    ap.add_argument("--serve", action="store_true", required=True)
    ap.add_argument("--config", default=None)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    cfg = load_config(find_config(args.config) if args.config else default_config_path(True))
    server = TwinServer(cfg, load_scenario(find_scenario(args.scenario)), args.seed)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    e = server.endpoints
    print(json.dumps({"pty": e.pty_path, "mocap": e.mocap_endpoint}), flush=True)
    try:
        server.run(float("inf"))
        events = [{"t": ev.t, "kind": ev.kind, **ev.details} for ev in server.twin.events]
        print(json.dumps({"events": events, "stats": server.stats()}), flush=True)
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    # Through the module's own name, so objects pickled here resolve in the daemon.
    from swooper_rt.hil import wire

    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(wire.child_main(int(sys.argv[2])))
    sys.exit(wire.serve_main(sys.argv[1:]))
