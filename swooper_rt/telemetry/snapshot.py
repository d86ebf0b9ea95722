"""A compact, immutable copy of one tick for the telemetry threads.

``pack`` runs on the control tick: it copies every number of a
:class:`~swooper_rt.control.core.TickResult` into one float64 row in the fixed
:data:`FIELDS` layout (one ``np.concatenate``) and keeps references to the
tick's immutable parts (samples, strings). Everything after that (rerun, the
flight recorder) reads the row by field name on its own thread.

Units and frames are those of the core: SI, world z-up, body FLU, quaternions
``(w, x, y, z)`` body -> world, Euler ZYX as ``(roll, pitch, yaw)``. Missing
values (no object yet, no target, no battery reading) are NaN.

Every row carries the tick's two telemetry times, stamped once per tick by a
:class:`MissionTimeline` that all sinks of a run share: ``mission_t``, seconds since
the run's first tick (the same origin on the lockstep, the wall and the drone's
clock, whose raw ``t`` is the event loop's monotonic time), and ``wall_time``, the
Unix time when the tick was handed to the sinks. A live rerun view and the rerun
recording converted from the flight log read the same stamps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from swooper_rt.control.contract import ACT_DIM, OBS_DIM
from swooper_rt.control.core import TickResult
from swooper_rt.samples import ImuSample, PoseSample

SCALARS: tuple[str, ...] = (
    "t",  # s, runtime clock (simulated in lockstep, monotonic on a wall clock)
    "mission_t",  # s since the run's first tick (MissionTimeline)
    "wall_time",  # s since the Unix epoch when the tick reached the sinks
    "period_s",  # s since the previous tick start
    "compute_s",  # s of wall time spent in the tick
    "mocap_age",  # s
    "imu_age",  # s
    "mocap_rate_hz",
    "estimate_valid",  # 0/1
    "object_yaw",  # rad
    "object_tilt",  # rad
    "object_age",  # s
    "object_valid",  # 0/1
    "thrust_cmd",  # m/s^2, mass-normalised collective thrust
    "gripper_cmd",  # normalised width, -1 closed, +1 open
    "throttle",  # mixer throttle sent, 0..1
    "ote_gain",  # m/s^2 at full motor output
    "ote_hover_throttle",  # 0..1
    "ote_valid",  # 0/1
    "desired_yaw",  # rad
    "gripper_width",  # measured normalised width
    "armed",  # 0/1
    "battery_v",  # V
    "level",  # safety Level as int
)
VECTORS: tuple[tuple[str, int], ...] = (
    ("position", 3),  # m, world
    ("velocity", 3),  # m/s, world
    ("quaternion", 4),  # w, x, y, z, body -> world
    ("euler", 3),  # roll, pitch, yaw rad
    ("omega", 3),  # rad/s, body FLU (measured)
    ("accel", 3),  # m/s^2 specific force, body FLU
    ("object_position", 3),  # m, world
    ("object_quaternion", 4),
    ("observation", OBS_DIM),
    ("raw_action", ACT_DIM),  # NaN when the fallback flew
    ("action", ACT_DIM),  # clipped action applied
    ("rates_cmd", 3),  # rad/s, body FLU (commanded)
    ("desired_position", 3),  # m, world
    ("grasp_point", 3),  # m, world
    ("terminal", 3),  # m, world
)
FIELDS: tuple[tuple[str, int], ...] = tuple((n, 1) for n in SCALARS) + VECTORS
"""The row layout: (name, width) in order."""


def _slices() -> dict[str, slice | int]:
    out: dict[str, slice | int] = {}
    i = 0
    for name, width in FIELDS:
        out[name] = i if width == 1 else slice(i, i + width)
        i += width
    return out


INDEX: dict[str, slice | int] = _slices()
"""Field name -> column index (scalars) or slice (vectors) in a row."""
ROW_WIDTH = sum(w for _, w in FIELDS)
_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)


@dataclass(frozen=True, slots=True)
class TickSnapshot:
    """One tick, owned by the telemetry threads (see module docstring)."""

    tick: int
    row: np.ndarray  # (ROW_WIDTH,) float64 in the FIELDS layout
    channels: tuple[int, ...]  # RC channels sent, µs
    phase: str
    pilot: str
    reasons: tuple[str, ...]
    events: tuple[str, ...]
    mocap: tuple[PoseSample, ...]
    imu: tuple[ImuSample, ...]

    def get(self, name: str) -> np.ndarray | float:
        """One field by name: a float for scalars, an array view for vectors."""
        i = INDEX[name]
        return float(self.row[i]) if isinstance(i, int) else self.row[i]


class MissionTimeline:
    """The telemetry times of one run (module docstring): the first tick stamped is the
    origin of ``mission_t``; each tick is stamped once, so every sink sharing this
    timeline records the same two times for it."""

    def __init__(self) -> None:
        self.origin: float | None = None
        """Runtime clock time of the run's first tick (s), once a tick was stamped."""
        self._last: TickResult | None = None
        self._stamp = (math.nan, math.nan)

    def stamp(self, r: TickResult) -> tuple[float, float]:
        """``(mission_t, wall_time)`` of tick ``r`` (s)."""
        if r is not self._last:
            if self.origin is None:
                self.origin = r.t
            self._last, self._stamp = r, (r.t - self.origin, time.time())
        return self._stamp


def _opt(x: float | None) -> float:
    return math.nan if x is None else float(x)


def pack(r: TickResult, tick: int, timeline: MissionTimeline) -> TickSnapshot:
    """Copy one tick into a :class:`TickSnapshot` (cheap: one concatenate, no deep copies)."""
    est, obj, cmd = r.estimate, r.object, r.command
    have_obj = obj is not None
    mission_t, wall_time = timeline.stamp(r)
    scalars = (
        r.t,
        mission_t,
        wall_time,
        r.period_s,
        r.compute_s,
        est.mocap_age,
        est.imu_age,
        est.mocap_rate_hz,
        est.valid,
        obj.yaw if have_obj else math.nan,
        obj.tilt if have_obj else math.nan,
        obj.age if have_obj else math.nan,
        obj.valid if have_obj else False,
        cmd.thrust,
        r.gripper,
        r.throttle,
        r.ote_gain,
        r.ote_hover_throttle,
        r.ote_valid,
        r.desired_yaw,
        r.gripper_width,
        r.armed,
        _opt(r.battery_v),
        int(r.level),
    )
    row = np.concatenate(
        (
            np.array(scalars, dtype=np.float64),
            est.position,
            est.velocity,
            est.quaternion,
            est.euler,
            est.omega,
            est.accel,
            obj.position if have_obj else _NAN3,
            obj.quaternion if have_obj else _NAN4,
            r.observation,
            r.raw_action,
            r.action,
            cmd.rates,
            r.desired_position,
            _NAN3 if r.grasp_point is None else r.grasp_point,
            _NAN3 if r.terminal is None else r.terminal,
        ),
        dtype=np.float64,
    )
    return TickSnapshot(
        tick,
        row,
        tuple(r.channels),
        r.phase.value,
        r.pilot,
        tuple(r.reasons),
        tuple(r.events),
        tuple(r.mocap),
        tuple(r.imu),
    )
