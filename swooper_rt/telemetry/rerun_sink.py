"""Live telemetry in rerun (rerun-sdk 0.41): a 3D scene, state lanes, time series, events.

Timelines: ``mission`` (s since the run's first tick, the same in every mode and in a
log converted by ``swooper-rt replay --rerun-save``) and ``wall`` (Unix time). Entities
(world z-up, SI; names, colours and the layout in :mod:`.view`):

- ``world/drone`` (pose) with ``axes`` (body FLU, x red, y green, z blue), ``body``,
  ``gripper`` (two fingers at the measured width, green open, orange closed) and
  ``label`` (the phase and the pilot flying, by name); ``world/home``, ``world/object``,
  ``world/table`` (under the object's first pose), ``world/grasp_point`` (its label: the
  distance to go, then the closest pass and the speed there), ``world/terminal``,
  ``world/setpoint``,
  ``world/trajectory/<PHASE>`` (the path so far, one colour per phase),
  ``world/velocity`` (an arrow of the distance flown in :data:`.view.VELOCITY_ARROW_S`,
  labelled with the speed);
- ``phase``, ``pilot``, ``safety``, ``gripper``: the state lanes (:data:`.view.STATE_LANES`);
- ``plots/...``: the series of :data:`.view.PLOTS`;
- ``events``: the tick's events and changes of the safety reasons (TextLog).

:class:`RerunSink` is the tick sink (bounded queue, background thread, see
:mod:`.worker`); :class:`RerunScene` does the logging and is also used by
``swooper-rt replay --rerun-save``, so a live view and a replayed log show the same.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import rerun as rr

from swooper_rt.config import Config
from swooper_rt.control.safety import Level
from swooper_rt.telemetry.readout import NO_SETPOINT, FramingWatch, GraspPass, TrackingSplit
from swooper_rt.telemetry.snapshot import MissionTimeline, TickSnapshot
from swooper_rt.telemetry.view import (
    GRIPPER_COLOURS,
    PHASE_COLOURS,
    PLOTS,
    STATE_LANES,
    TIMELINE,
    VELOCITY_ARROW_S,
    WALL_TIMELINE,
    Framing,
    GripperState,
    blueprint,
    gripper_state,
)
from swooper_rt.telemetry.worker import BackgroundSink

APP_ID = "swooper-rt"
DEFAULT_PORT = 9876
TRAJECTORY_POINTS = 6000
"""Most trajectory points kept per stretch of a phase."""
TRAJECTORY_EVERY = 5
"""Re-log the current phase's trajectory every this many ticks (it grows; the tick rate
needs no more)."""

FINGER_HALF = (0.01, 0.005, 0.04)
"""Rerun scene: half sizes of one gripper finger (m, body FLU)."""
LABEL_OFFSET = (0.0, 0.0, 0.16)
"""Where the phase/pilot label floats relative to the drone (m, body FLU)."""
GRASP_LABEL_OFFSET = np.array([0.0, 0.0, -0.13])
"""Where the grasp point's label sits relative to it (m, world): below, clear of the
drone's label and the velocity arrow's."""
OPEN_COLOUR = GRIPPER_COLOURS[GripperState.OPEN.value]
CLOSED_COLOUR = GRIPPER_COLOURS[GripperState.CLOSED.value]

SERIES: dict[str, tuple[str, ...]] = {s.path: s.names for p in PLOTS for s in p.series}
"""Time-series entity -> series names."""
_LEVEL_NAMES = {int(level): level.name for level in Level}


def _xyzw(q_wxyz: np.ndarray) -> rr.Quaternion:
    return rr.Quaternion(xyzw=[q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


def _finite(v: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(v)))


class _Trajectory:
    """The path so far, one strip per stretch of a phase (m, world)."""

    def __init__(self) -> None:
        self.strips: dict[str, list[deque[np.ndarray]]] = {}
        self.phase: str | None = None

    def add(self, phase: str, position: np.ndarray) -> str | None:
        """Add a point; returns the phase whose stretch this point ended, if any."""
        ended = self.phase if self.phase is not None and phase != self.phase else None
        strips = self.strips.setdefault(phase, [])
        if phase != self.phase:
            # a new stretch starts where the last one ended: the path has no gaps
            start = [self.strips[self.phase][-1][-1]] if self.phase is not None else []
            strips.append(deque(start, maxlen=TRAJECTORY_POINTS))
            self.phase = phase
        strips[-1].append(position.copy())
        return ended


class RerunScene:
    """Logs snapshots into one ``RecordingStream`` (any thread, one at a time)."""

    def __init__(self, rec: rr.RecordingStream, cfg: Config) -> None:
        self.rec = rec
        t = cfg.telemetry
        self.object_half = np.asarray(t.object_size_m, dtype=float) / 2
        self.gripper_span = float(t.gripper_span_m)
        self.gripper_offset = np.asarray(t.gripper_offset_m, dtype=float)
        self.ground_z = float(cfg.mission.ground_height_m)
        self.closed_width = float(cfg.mission.grasp_closed_width)
        self.period_s = 1.0 / float(cfg.control.rate_hz)
        table_xy = (float(t.table_footprint_m[0]), float(t.table_footprint_m[1]))
        self.framing = FramingWatch(self.ground_z, float(cfg.mission.hover_height_m), table_xy)
        self.tracking = TrackingSplit()
        self.grasp_pass = GraspPass()
        self._trajectory = _Trajectory()
        self._framed = False
        self._blueprint_sent = False
        self._shown: dict[str, object] = {}
        """Entity -> what was last logged there, for the parts logged only when they change."""
        self._reasons: tuple[str, ...] = ()
        self._n = 0

    def setup(self) -> None:
        """Static parts: coordinates, body, series styles, state names and colours."""
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/drone/axes",
            rr.Arrows3D(
                vectors=np.eye(3) * 0.12,
                colors=[[230, 40, 40], [40, 200, 40], [40, 90, 230]],
            ),
            static=True,
        )
        rec.log(
            "world/drone/body",
            rr.Boxes3D(half_sizes=[[0.09, 0.09, 0.02]], colors=[[150, 150, 150]]),
            static=True,
        )
        for plot in PLOTS:
            for s in plot.series:
                style = (
                    rr.SeriesPoints(names=list(s.names), colors=list(s.colours), marker_sizes=[4.0])
                    if s.markers
                    else rr.SeriesLines(names=list(s.names), colors=list(s.colours))
                )
                rec.log(s.path, style, static=True)
        for lane, colours in STATE_LANES.items():
            rec.log(
                lane,
                rr.StateConfiguration(values=list(colours), colors=list(colours.values())),
                static=True,
            )

    def log(self, s: TickSnapshot) -> None:
        """One tick on the ``mission`` and ``wall`` timelines."""
        rec = self.rec
        now = s.get("mission_t")
        rec.set_time(TIMELINE, duration=now)
        wall = s.get("wall_time")
        if math.isfinite(wall):
            rec.set_time(WALL_TIMELINE, timestamp=wall)
        self._log_states(s)
        self._log_scene(s)
        self._log_series(s)
        for ev in s.events:
            rec.log("events", rr.TextLog(ev, level="INFO"))
        if s.reasons != self._reasons:
            self._reasons = s.reasons
            text = "safety: " + ("; ".join(s.reasons) if s.reasons else "all clear")
            rec.log("events", rr.TextLog(text, level="WARN" if s.reasons else "INFO"))
        if not self._framed:
            if self.framing.ready(now):
                self._send(self.framing.framing())
            elif not self._blueprint_sent and self.framing.late(now):
                self._send(None)
        self._n += 1

    def close(self) -> None:
        """At the end of the flight: the blueprint, if the flight was too short to send it."""
        if not self._blueprint_sent:
            self._send(self.framing.framing() if self.framing.home is not None else None)

    def _send(self, framing: Framing | None) -> None:
        self._blueprint_sent = True
        self._framed = framing is not None
        self.rec.send_blueprint(blueprint(framing, self.period_s))

    def _changed(self, entity: str, value: object) -> bool:
        """Whether ``value`` differs from what ``entity`` last showed (and remember it)."""
        if entity in self._shown and _same(self._shown[entity], value):
            return False
        self._shown[entity] = value
        return True

    def _width(self, s: TickSnapshot) -> float:
        """The gripper's measured width, else its command (-1 closed, +1 open)."""
        width = s.get("gripper_width")
        return width if math.isfinite(width) else s.get("gripper_cmd")

    def _log_states(self, s: TickSnapshot) -> None:
        level = int(s.get("level"))
        states = {
            "phase": s.phase,
            "pilot": s.pilot,
            "safety": _LEVEL_NAMES.get(level, str(level)),
            "gripper": gripper_state(self._width(s), self.closed_width).value,
        }
        for lane, state in states.items():
            if self._changed(lane, state):
                self.rec.log(lane, rr.StateChange(state=state))

    def _log_scene(self, s: TickSnapshot) -> None:
        rec = self.rec
        pos = np.asarray(s.get("position"))
        quat = np.asarray(s.get("quaternion"))
        valid = s.get("estimate_valid") > 0 and _finite(pos) and _finite(quat)
        opos = np.asarray(s.get("object_position"))
        oq = np.asarray(s.get("object_quaternion"))
        obj_valid = s.get("object_valid") > 0 and _finite(opos) and _finite(oq)
        terminal = np.asarray(s.get("terminal"))
        self.framing.see(
            s.get("mission_t"),
            pos if valid else None,
            opos if obj_valid else None,
            terminal if _finite(terminal) else None,
        )
        if valid:
            self._log_drone(s, pos, quat)
        label = f"{s.phase} · {s.pilot}"
        if self._changed("world/drone/label", label):
            colour = PHASE_COLOURS.get(s.phase, (255, 255, 255))
            rec.log(
                "world/drone/label",
                rr.Points3D([LABEL_OFFSET], radii=0.001, colors=[colour], labels=[label]),
            )
        self._log_gripper(s)
        if obj_valid:
            rec.log(
                "world/object",
                rr.Boxes3D(
                    centers=[opos],
                    half_sizes=[self.object_half],
                    quaternions=[_xyzw(oq)],
                    colors=[[200, 60, 200]],
                ),
            )
        self._log_fixtures()
        self._log_targets(s, pos if valid else None, terminal)
        desired = np.asarray(s.get("desired_position"))
        if (
            _finite(desired)
            and s.phase not in NO_SETPOINT
            and self._changed("world/setpoint", desired)
        ):
            rec.log("world/setpoint", rr.Points3D([desired], radii=0.012, colors=[[0, 200, 255]]))
        if self._trajectory.phase is not None and self._n % TRAJECTORY_EVERY == 0:
            self._log_trajectory(self._trajectory.phase)

    def _log_drone(self, s: TickSnapshot, pos: np.ndarray, quat: np.ndarray) -> None:
        rec = self.rec
        rec.log("world/drone", rr.Transform3D(translation=pos, quaternion=_xyzw(quat)))
        ended = self._trajectory.add(s.phase, pos)
        if ended is not None:
            self._log_trajectory(ended)  # the stretch's last points
        vel = np.asarray(s.get("velocity"))
        if _finite(vel):
            speed = float(np.linalg.norm(vel))
            rec.log(
                "world/velocity",
                rr.Arrows3D(
                    origins=[pos],
                    vectors=[vel * VELOCITY_ARROW_S],
                    colors=[[255, 255, 255]],
                    labels=[f"{speed:.2f} m/s"],
                    show_labels=speed > 0.2,
                ),
            )

    def _log_trajectory(self, phase: str) -> None:
        strips = [np.asarray(d) for d in self._trajectory.strips[phase] if len(d) > 1]
        if strips:
            colour = PHASE_COLOURS.get(phase, (255, 255, 255))
            self.rec.log(
                f"world/trajectory/{phase}",
                rr.LineStrips3D(strips, colors=[colour], radii=0.006),
            )

    def _log_gripper(self, s: TickSnapshot) -> None:
        """The fingers (body frame: they move with the drone), when the width changes."""
        width = round(self._width(s), 2)
        if not self._changed("world/drone/gripper", width):
            return
        sep = self.gripper_span * (min(max(width, -1.0), 1.0) + 1.0) / 2.0
        half_gap = sep / 2 + 0.005
        centres = [self.gripper_offset + np.array([0.0, y, 0.0]) for y in (half_gap, -half_gap)]
        is_open = gripper_state(width, self.closed_width) == GripperState.OPEN
        self.rec.log(
            "world/drone/gripper",
            rr.Boxes3D(
                centers=centres,
                half_sizes=[FINGER_HALF] * 2,
                colors=[OPEN_COLOUR if is_open else CLOSED_COLOUR],
            ),
        )

    def _log_fixtures(self) -> None:
        """Home and the table (under the object's first pose), once each is known."""
        f = self.framing
        if f.home is not None and self._changed("world/home", f.home):
            self.rec.log(
                "world/home",
                rr.Points3D([f.home], radii=0.02, colors=[[200, 200, 200]], labels=["home"]),
            )
        if f.object is not None and "world/table" not in self._shown:
            ox, oy, oz = f.object
            height = oz - self.object_half[2] - self.ground_z
            self._shown["world/table"] = f.object
            if height > 0:
                self.rec.log(
                    "world/table",
                    rr.Boxes3D(
                        centers=[[ox, oy, self.ground_z + height / 2]],
                        sizes=[[*f.table_xy_m, height]],
                        colors=[[140, 100, 60]],
                        labels=["table"],
                    ),
                )

    def _log_targets(self, s: TickSnapshot, pos: np.ndarray | None, terminal: np.ndarray) -> None:
        rec = self.rec
        grasp = np.asarray(s.get("grasp_point"))
        if _finite(grasp):
            distance = float(np.linalg.norm(pos - grasp)) if pos is not None else math.nan
            speed = float(np.linalg.norm(s.get("velocity")))
            text = self.grasp_pass.update(s.phase, distance, speed)
            if self._changed("world/grasp_point", (grasp, text)):
                rec.log(
                    "world/grasp_point", rr.Points3D([grasp], radii=0.02, colors=[[0, 255, 120]])
                )
                rec.log(
                    "world/grasp_point/label",
                    rr.Points3D(
                        [grasp + GRASP_LABEL_OFFSET],
                        radii=0.001,
                        colors=[[0, 255, 120]],
                        labels=[text],
                    ),
                )
        if _finite(terminal) and self._changed("world/terminal", terminal):
            rec.log(
                "world/terminal",
                rr.Points3D([terminal], radii=0.025, colors=[[255, 80, 80]], labels=["terminal"]),
            )

    def _log_series(self, s: TickSnapshot) -> None:
        rates_cmd = np.asarray(s.get("rates_cmd"))
        omega = np.asarray(s.get("omega"))
        tracking = self.tracking.update(
            s.get("mission_t"),
            s.phase,
            s.pilot,
            np.asarray(s.get("position")),
            np.asarray(s.get("desired_position")),
        )
        values: dict[str, list[float]] = {
            "plots/tracking/goal": [tracking.goal],
            "plots/tracking/setpoint": [tracking.setpoint],
            "plots/tracking/step": [tracking.step],
            "plots/speed": [float(np.linalg.norm(s.get("velocity")))],
            "plots/rates/roll": [float(rates_cmd[0]), float(omega[0])],
            "plots/rates/pitch": [float(rates_cmd[1]), float(omega[1])],
            "plots/rates/yaw": [float(rates_cmd[2]), float(omega[2])],
            "plots/thrust": [s.get("thrust_cmd")],
            "plots/throttle": [s.get("throttle"), s.get("ote_hover_throttle")],
            "plots/gripper": [s.get("gripper_cmd"), s.get("gripper_width")],
            "plots/battery_v": [s.get("battery_v")],
            "plots/timing/period_ms": [s.get("period_s") * 1e3],
            "plots/timing/compute_us": [s.get("compute_s") * 1e6],
            "plots/input_age_ms": [s.get("mocap_age") * 1e3, s.get("imu_age") * 1e3],
            "plots/ote_gain": [s.get("ote_gain")],
            "plots/yaw_error": [float(np.asarray(s.get("observation"))[5])],
        }
        # NaN too: every plot starts at the first tick, and a line breaks where it stops
        for path, vals in values.items():
            self.rec.log(path, rr.Scalars(vals))


def _same(a: object, b: object) -> bool:
    if isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b):
        return all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))
    return a == b


def open_stream(
    save: str | None = None,
    connect: str | None = None,
    spawn: bool = False,
    recording_id: str | None = None,
) -> rr.RecordingStream:
    """A recording stream sending to a file, a viewer URL and/or a spawned viewer (the
    blueprint comes from :class:`RerunScene`, once the camera can be framed)."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    sinks: list = []
    if spawn:
        rec.spawn(port=DEFAULT_PORT, connect=False)
        connect = connect or f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
    if connect:
        sinks.append(rr.GrpcSink(connect))
    if save:
        sinks.append(rr.FileSink(save))
    if not sinks:
        raise ValueError("rerun: no sink (give a file, a viewer URL or spawn)")
    rec.set_sinks(*sinks)
    return rec


class RerunSink(BackgroundSink):
    """The tick sink streaming to rerun (see module docstring); ``close()`` flushes."""

    name = "rerun"

    def __init__(
        self,
        rec: rr.RecordingStream,
        cfg: Config,
        queue_size: int,
        timeline: MissionTimeline | None = None,
    ) -> None:
        self.rec = rec
        self.scene = RerunScene(rec, cfg)
        self.scene.setup()
        super().__init__(queue_size, timeline=timeline)

    @classmethod
    def from_args(
        cls, args: argparse.Namespace, cfg: Config, timeline: MissionTimeline | None = None
    ) -> RerunSink:
        """From ``--rerun`` / ``--rerun-connect URL`` / ``--rerun-save FILE``, else the config;
        ``timeline``: the run's telemetry times when other sinks share them."""
        t = cfg.telemetry
        save = getattr(args, "rerun_save", None) or (t.rerun_file if t.rerun == "save" else None)
        connect = getattr(args, "rerun_connect", None) or (
            t.rerun_url if t.rerun == "connect" else None
        )
        spawn = bool(getattr(args, "rerun", False)) or t.rerun == "spawn"
        return cls(open_stream(save, connect, spawn), cfg, t.queue_size, timeline)

    def consume(self, snap: TickSnapshot) -> None:
        self.scene.log(snap)

    def finish(self) -> None:
        self.scene.close()
        self.rec.flush(timeout_sec=10.0)
        self.rec.disconnect()


@dataclass(frozen=True)
class CallOverhead:
    """Per-call time of a sink's ``__call__`` on the tick thread (µs)."""

    n: int
    median_us: float
    p99_us: float
    max_us: float
    dropped: int


def measure_call_overhead(sink, results: list, repeat: int = 1) -> CallOverhead:
    """Time ``sink(result)`` for each result (``repeat`` times) with ``perf_counter_ns``."""
    times: list[float] = []
    for _ in range(repeat):
        for r in results:
            t0 = time.perf_counter_ns()
            sink(r)
            times.append((time.perf_counter_ns() - t0) / 1e3)
    times.sort()
    p99 = times[min(len(times) - 1, int(0.99 * len(times)))]
    return CallOverhead(
        len(times), statistics.median(times), p99, times[-1], int(sink.counters.dropped)
    )
