"""Live telemetry in rerun (rerun-sdk 0.41): a 3D scene, time series, events.

Entities (world z-up, SI; timeline ``mission``: ``TickResult.t`` in seconds):

- ``world/drone`` (pose), ``world/drone/axes`` (body FLU axes, x red, y green,
  z blue), ``world/drone/gripper`` (two fingers at the measured width),
  ``world/object``, ``world/table`` (under the object's first pose),
  ``world/grasp_point``, ``world/terminal``, ``world/desired``,
  ``world/trajectory`` (the path so far), ``world/velocity`` (arrow);
- ``plots/...``: position and yaw error, speed, body rates (commanded vs
  measured, per axis), collective thrust command, throttle sent and OTE hover
  throttle, OTE gain, gripper command and width, mission phase (index into
  :data:`PHASES`), safety level, loop period and compute time, battery;
- ``events``: the tick's events and changes of the safety reasons (TextLog).

:class:`RerunSink` is the tick sink (bounded queue, background thread, see
:mod:`.worker`); :class:`RerunScene` does the logging and is also used by
``swooper-rt replay --rerun-save``.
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
import rerun.blueprint as rrb

from swooper_rt.config import Config
from swooper_rt.control.mission import Phase
from swooper_rt.telemetry.snapshot import TickSnapshot
from swooper_rt.telemetry.worker import BackgroundSink

APP_ID = "swooper-rt"
TIMELINE = "mission"
PHASES: tuple[str, ...] = tuple(p.value for p in Phase)
DEFAULT_PORT = 9876
TRAJECTORY_POINTS = 6000
TRAJECTORY_EVERY = 5
"""Re-log the trajectory strip every this many ticks (it grows; the tick rate needs no more)."""

FINGER_HALF = (0.01, 0.005, 0.04)
"""Rerun scene: half sizes of one gripper finger (m, body FLU)."""

SERIES: dict[str, tuple[str, ...]] = {
    "plots/position_error": ("x", "y", "z"),
    "plots/yaw_error": ("yaw",),
    "plots/speed": ("speed",),
    "plots/rates/roll": ("commanded", "measured"),
    "plots/rates/pitch": ("commanded", "measured"),
    "plots/rates/yaw": ("commanded", "measured"),
    "plots/thrust": ("collective thrust command",),
    "plots/throttle": ("throttle sent", "OTE hover throttle"),
    "plots/ote_gain": ("OTE gain",),
    "plots/gripper": ("command", "width"),
    "plots/phase": ("phase",),
    "plots/safety_level": ("level",),
    "plots/timing/period_ms": ("period",),
    "plots/timing/compute_us": ("compute",),
    "plots/battery_v": ("battery",),
}
"""Time-series entity -> series names (one Scalars of that many values per tick)."""


def blueprint() -> rrb.Blueprint:
    """The default layout: 3D scene and events left, the time series right."""
    plots = [
        rrb.TimeSeriesView(name="position error (m)", origin="/plots/position_error"),
        rrb.TimeSeriesView(name="yaw error (rad)", origin="/plots/yaw_error"),
        rrb.TimeSeriesView(name="speed (m/s)", origin="/plots/speed"),
        rrb.TimeSeriesView(name="body rates (rad/s)", origin="/plots/rates"),
        rrb.TimeSeriesView(name="thrust cmd (m/s²)", origin="/plots/thrust"),
        rrb.TimeSeriesView(name="throttle", origin="/plots/throttle"),
        rrb.TimeSeriesView(name="OTE gain", origin="/plots/ote_gain"),
        rrb.TimeSeriesView(name="gripper", origin="/plots/gripper"),
        rrb.TimeSeriesView(name="phase / safety", contents=["/plots/phase", "/plots/safety_level"]),
        rrb.TimeSeriesView(name="loop timing", origin="/plots/timing"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="scene", origin="/world"),
                rrb.TextLogView(name="events", origin="/events"),
                row_shares=[3, 1],
            ),
            rrb.Grid(*plots),
            column_shares=[3, 2],
        ),
    )


def _xyzw(q_wxyz: np.ndarray) -> rr.Quaternion:
    return rr.Quaternion(xyzw=[q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


def _finite(v: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(v)))


class RerunScene:
    """Logs snapshots into one ``RecordingStream`` (any thread, one at a time)."""

    def __init__(self, rec: rr.RecordingStream, cfg: Config) -> None:
        self.rec = rec
        self.cfg = cfg
        t = cfg.telemetry
        self.object_half = np.asarray(t.object_size_m, dtype=float) / 2
        self.table_xy = np.asarray(t.table_footprint_m, dtype=float)
        self.gripper_span = float(t.gripper_span_m)
        self.gripper_offset = np.asarray(t.gripper_offset_m, dtype=float)
        self.ground_z = float(cfg.mission.ground_height_m)
        self._trajectory: deque[np.ndarray] = deque(maxlen=TRAJECTORY_POINTS)
        self._table_done = False
        self._grasp: np.ndarray | None = None
        self._terminal: np.ndarray | None = None
        self._reasons: tuple[str, ...] = ()
        self._n = 0

    def setup(self) -> None:
        """Static parts: coordinates, body axes, series styles."""
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/drone/axes",
            rr.Arrows3D(
                vectors=np.eye(3) * 0.15,
                colors=[[230, 40, 40], [40, 200, 40], [40, 90, 230]],
                labels=["x", "y", "z"],
            ),
            static=True,
        )
        rec.log(
            "world/drone/body",
            rr.Boxes3D(half_sizes=[[0.09, 0.09, 0.02]], colors=[[90, 90, 90]]),
            static=True,
        )
        for path, names in SERIES.items():
            rec.log(path, rr.SeriesLines(names=list(names)), static=True)

    def log(self, s: TickSnapshot) -> None:
        """One tick on the ``mission`` timeline."""
        rec = self.rec
        rec.set_time(TIMELINE, duration=s.get("t"))
        self._log_scene(s)
        self._log_series(s)
        for ev in s.events:
            rec.log("events", rr.TextLog(ev, level="INFO"))
        if s.reasons != self._reasons:
            self._reasons = s.reasons
            text = "; ".join(s.reasons) if s.reasons else "all clear"
            rec.log("events/safety", rr.TextLog(text, level="WARN" if s.reasons else "INFO"))
        self._n += 1

    def _log_scene(self, s: TickSnapshot) -> None:
        rec = self.rec
        pos = np.asarray(s.get("position"))
        quat = np.asarray(s.get("quaternion"))
        if _finite(pos) and _finite(quat):
            rec.log("world/drone", rr.Transform3D(translation=pos, quaternion=_xyzw(quat)))
            self._trajectory.append(pos.copy())
            vel = np.asarray(s.get("velocity"))
            if _finite(vel):
                rec.log("world/velocity", rr.Arrows3D(origins=[pos], vectors=[vel]))
        width = s.get("gripper_width")
        width = width if math.isfinite(width) else s.get("gripper_cmd")
        sep = self.gripper_span * (min(max(width, -1.0), 1.0) + 1.0) / 2.0
        half_gap = sep / 2 + 0.005
        centres = [self.gripper_offset + np.array([0.0, y, 0.0]) for y in (half_gap, -half_gap)]
        rec.log(
            "world/drone/gripper",
            rr.Boxes3D(centers=centres, half_sizes=[FINGER_HALF] * 2, colors=[[240, 170, 0]]),
        )
        opos = np.asarray(s.get("object_position"))
        oq = np.asarray(s.get("object_quaternion"))
        if s.get("object_valid") > 0 and _finite(opos) and _finite(oq):
            rec.log(
                "world/object",
                rr.Boxes3D(
                    centers=[opos],
                    half_sizes=[self.object_half],
                    quaternions=[_xyzw(oq)],
                    colors=[[200, 60, 200]],
                ),
            )
            if not self._table_done:
                self._log_table(opos)
        self._log_targets(s)
        desired = np.asarray(s.get("desired_position"))
        if _finite(desired):
            rec.log("world/desired", rr.Points3D([desired], radii=0.015, colors=[[0, 200, 255]]))
        if self._trajectory and self._n % TRAJECTORY_EVERY == 0:
            rec.log(
                "world/trajectory",
                rr.LineStrips3D([np.asarray(self._trajectory)], colors=[[255, 255, 255]]),
            )

    def _log_table(self, object_position: np.ndarray) -> None:
        top = float(object_position[2] - self.object_half[2])
        height = top - self.ground_z
        if height <= 0:
            return
        centre = [object_position[0], object_position[1], self.ground_z + height / 2]
        size = [self.table_xy[0], self.table_xy[1], height]
        self.rec.log(
            "world/table", rr.Boxes3D(centers=[centre], sizes=[size], colors=[[140, 100, 60]])
        )
        self._table_done = True

    def _log_targets(self, s: TickSnapshot) -> None:
        for name, attr, colour in (
            ("grasp_point", "_grasp", [0, 255, 120]),
            ("terminal", "_terminal", [255, 80, 80]),
        ):
            p = np.asarray(s.get(name))
            if not _finite(p):
                continue
            last = getattr(self, attr)
            if last is None or not np.array_equal(last, p):
                setattr(self, attr, p.copy())
                self.rec.log(
                    f"world/{name}",
                    rr.Points3D([p], radii=0.025, colors=[colour], labels=[name.replace("_", " ")]),
                )

    def _log_series(self, s: TickSnapshot) -> None:
        obs = np.asarray(s.get("observation"))
        rates_cmd = np.asarray(s.get("rates_cmd"))
        omega = np.asarray(s.get("omega"))
        values: dict[str, list[float]] = {
            "plots/position_error": [
                float(v)
                for v in np.asarray(s.get("position")) - np.asarray(s.get("desired_position"))
            ],
            "plots/yaw_error": [float(obs[5])],
            "plots/speed": [float(np.linalg.norm(s.get("velocity")))],
            "plots/rates/roll": [float(rates_cmd[0]), float(omega[0])],
            "plots/rates/pitch": [float(rates_cmd[1]), float(omega[1])],
            "plots/rates/yaw": [float(rates_cmd[2]), float(omega[2])],
            "plots/thrust": [s.get("thrust_cmd")],
            "plots/throttle": [s.get("throttle"), s.get("ote_hover_throttle")],
            "plots/ote_gain": [s.get("ote_gain")],
            "plots/gripper": [s.get("gripper_cmd"), s.get("gripper_width")],
            "plots/phase": [float(PHASES.index(s.phase)) if s.phase in PHASES else math.nan],
            "plots/safety_level": [s.get("level")],
            "plots/timing/period_ms": [s.get("period_s") * 1e3],
            "plots/timing/compute_us": [s.get("compute_s") * 1e6],
            "plots/battery_v": [s.get("battery_v")],
        }
        for path, vals in values.items():
            if any(math.isfinite(v) for v in vals):
                self.rec.log(path, rr.Scalars(vals))


def open_stream(
    save: str | None = None,
    connect: str | None = None,
    spawn: bool = False,
    recording_id: str | None = None,
) -> rr.RecordingStream:
    """A recording stream sending to a file, a viewer URL and/or a spawned viewer."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    sinks: list = []
    if spawn:
        rec.spawn(port=DEFAULT_PORT, connect=False, default_blueprint=blueprint())
        connect = connect or f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
    if connect:
        sinks.append(rr.GrpcSink(connect))
    if save:
        sinks.append(rr.FileSink(save))
    if not sinks:
        raise ValueError("rerun: no sink (give a file, a viewer URL or spawn)")
    rec.set_sinks(*sinks, default_blueprint=blueprint())
    return rec


class RerunSink(BackgroundSink):
    """The tick sink streaming to rerun (see module docstring); ``close()`` flushes."""

    name = "rerun"

    def __init__(self, rec: rr.RecordingStream, cfg: Config, queue_size: int) -> None:
        self.rec = rec
        self.scene = RerunScene(rec, cfg)
        self.scene.setup()
        super().__init__(queue_size)

    @classmethod
    def from_args(cls, args: argparse.Namespace, cfg: Config) -> RerunSink:
        """From ``--rerun`` / ``--rerun-connect URL`` / ``--rerun-save FILE``, else the config."""
        t = cfg.telemetry
        save = getattr(args, "rerun_save", None) or (t.rerun_file if t.rerun == "save" else None)
        connect = getattr(args, "rerun_connect", None) or (
            t.rerun_url if t.rerun == "connect" else None
        )
        spawn = bool(getattr(args, "rerun", False)) or t.rerun == "spawn"
        return cls(open_stream(save, connect, spawn), cfg, t.queue_size)

    def consume(self, snap: TickSnapshot) -> None:
        self.scene.log(snap)

    def finish(self) -> None:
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
