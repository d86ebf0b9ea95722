"""The rerun view of a flight: what the scene logs under which name and colour, the
blueprint that lays it out, and the camera that frames home, table and terminal.

The view opens ready to watch (rerun 0.41): rerun's own panels collapsed, the
``mission`` timeline selected; left, the 3D scene from a fixed camera above the
mission's state lanes (phase, pilot, safety and gripper by name, in the colours the
trajectory is drawn in) and the events; right, the time series, one quantity and
unit per plot, every line named, all on one linked time axis.

Everything here is pure (no rerun stream): :class:`~swooper_rt.telemetry.rerun_sink.RerunScene`
logs with these names, and :func:`blueprint` builds the layout from the same tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import rerun.blueprint as rrb
from rerun.blueprint.components import LinkAxis
from rerun.blueprint.encodings import TextLogColumn, TextLogColumnKind, TimelineColumn

from swooper_rt.control.phases import Phase
from swooper_rt.control.safety import Level

TIMELINE = "mission"
"""Seconds since the run's first tick (``TickSnapshot`` field ``mission_t``)."""
WALL_TIMELINE = "wall"
"""Unix time of each tick (``wall_time``)."""

Rgb = tuple[int, int, int]

PHASE_COLOURS: dict[str, Rgb] = {
    Phase.IDLE.value: (120, 120, 120),
    Phase.ARMED.value: (170, 170, 170),
    Phase.TAKEOFF.value: (70, 140, 255),
    Phase.HOVER.value: (0, 200, 210),
    Phase.APPROACH.value: (255, 165, 0),
    Phase.GRASP.value: (255, 60, 60),
    Phase.LIFT.value: (235, 80, 235),
    Phase.TERMINAL.value: (160, 110, 255),
    Phase.LAND.value: (80, 200, 80),
    Phase.DISARMED.value: (95, 95, 95),
    Phase.ABORT.value: (255, 240, 0),
}
"""Mission phase -> colour, in the state lane and on the trajectory."""

PILOT_COLOURS: dict[str, Rgb] = {
    "policy": (255, 130, 0),
    "classical": (255, 215, 0),
    "fallback": (70, 140, 255),
    "blind": (255, 40, 40),
    "off": (95, 95, 95),
}
"""Who flies a tick (``TickResult.pilot``: the learned policy, the classical trajectory
pilot, the fallback controller, the blind descent, nobody) -> colour."""
LEVEL_COLOURS: dict[str, Rgb] = {
    Level.NOMINAL.name: (80, 200, 80),
    Level.HOLD.name: (255, 215, 0),
    Level.LAND.name: (255, 140, 0),
    Level.BLIND_DESCENT.name: (255, 40, 40),
    Level.DISARM.name: (170, 0, 0),
}


class GripperState(Enum):
    """The gripper by name, from its normalised width (:func:`gripper_state`)."""

    OPEN = "open"
    MOVING = "moving"
    CLOSED = "closed"


GRIPPER_COLOURS: dict[str, Rgb] = {
    GripperState.OPEN.value: (80, 200, 80),
    GripperState.MOVING.value: (170, 170, 170),
    GripperState.CLOSED.value: (255, 130, 0),
}
GRIPPER_OPEN_WIDTH = 0.9
"""Normalised width (-1 closed, +1 open) at or above which the gripper reads "open"."""

STATE_LANES: dict[str, dict[str, Rgb]] = {
    "phase": PHASE_COLOURS,
    "pilot": PILOT_COLOURS,
    "safety": LEVEL_COLOURS,
    "gripper": GRIPPER_COLOURS,
}
"""State-lane entity -> its states and their colours (the lane shows the state's name)."""

VELOCITY_ARROW_S = 0.3
"""The velocity arrow is the distance flown in this long (m per m/s)."""
SETPOINT_STEP_MPS = 3.0
"""A setpoint moving faster than this between two ticks stepped (faster than the drone
flies): the jump is drawn as a step, not as tracking error."""


def gripper_state(width: float, closed_width: float) -> GripperState:
    """The gripper's state from its normalised width (-1 closed, +1 open): closed at or
    below ``closed_width`` (``mission.grasp_closed_width``)."""
    if width >= GRIPPER_OPEN_WIDTH:
        return GripperState.OPEN
    return GripperState.CLOSED if width <= closed_width else GripperState.MOVING


def is_setpoint_step(step_m: float, dt_s: float) -> bool:
    """Whether the setpoint moving ``step_m`` (m) in ``dt_s`` (s) between two ticks stepped."""
    return step_m > SETPOINT_STEP_MPS * dt_s


@dataclass(frozen=True)
class Series:
    """One entity of a plot: its lines (or markers) by name, in these colours."""

    path: str
    names: tuple[str, ...]
    colours: tuple[Rgb, ...]
    markers: bool = False


@dataclass(frozen=True)
class Plot:
    """A time-series view: a title with the unit, its series, an optional fixed y range."""

    title: str
    series: tuple[Series, ...]
    y_range: tuple[float, float] | None = None


_RED, _GREEN, _BLUE = (240, 70, 70), (70, 200, 70), (80, 140, 255)
_PALE = {_RED: (255, 175, 175), _GREEN: (175, 240, 175), _BLUE: (175, 205, 255)}


def _line(path: str, name: str, colour: Rgb) -> tuple[Series, ...]:
    return (Series(path, (name,), (colour,)),)


TRACKING = Plot(
    "distance to target (m)",
    (
        Series("plots/tracking/goal", ("to the pilot's goal",), ((255, 130, 0),)),
        Series("plots/tracking/setpoint", ("to the fallback's setpoint",), ((70, 140, 255),)),
        Series("plots/tracking/step", ("setpoint step",), ((255, 255, 255),), markers=True),
    ),
)
SPEED = Plot("speed (m/s)", _line("plots/speed", "speed", (230, 230, 230)))
RATES: tuple[Plot, ...] = tuple(
    Plot(
        f"{axis} rate (rad/s)",
        (Series(f"plots/rates/{axis}", (f"{axis} commanded", f"{axis} measured"), (_PALE[c], c)),),
    )
    for axis, c in (("roll", _RED), ("pitch", _GREEN), ("yaw", _BLUE))
)
DRIVE: tuple[Plot, ...] = (
    Plot("collective thrust (m/s²)", _line("plots/thrust", "commanded", (0, 200, 210))),
    Plot(
        "throttle (0..1)",
        (Series("plots/throttle", ("sent", "OTE hover"), ((0, 200, 210), (255, 215, 0))),),
    ),
    Plot(
        "gripper (+1 = open)",
        (Series("plots/gripper", ("commanded", "measured"), ((170, 170, 170), (255, 130, 0))),),
        y_range=(-1.15, 1.15),
    ),
)
PERIOD = Plot("loop period (ms)", _line("plots/timing/period_ms", "period", (170, 170, 170)))
HEALTH: tuple[Plot, ...] = (
    Plot("battery (V)", _line("plots/battery_v", "battery", (80, 200, 80))),
    PERIOD,
    Plot("tick compute (µs)", _line("plots/timing/compute_us", "compute", (255, 215, 0))),
    Plot(
        "input age (ms)",
        (Series("plots/input_age_ms", ("mocap", "IMU"), ((0, 200, 210), (255, 130, 0))),),
    ),
    Plot("OTE gain (m/s²)", _line("plots/ote_gain", "at full throttle", (235, 80, 235))),
    Plot("yaw error (rad)", _line("plots/yaw_error", "yaw - desired", (80, 140, 255))),
)
"""The run's health: small plots under the scene."""
PLOTS: tuple[Plot, ...] = (TRACKING, SPEED, *RATES, *DRIVE, *HEALTH)
"""Every time-series view."""


@dataclass(frozen=True)
class Framing:
    """What the fixed camera must show (m, world z-up): home, the table under the
    object, the terminal point, and the hover point (``hover_height_m`` above the
    ground, over home)."""

    home: tuple[float, float, float]
    object: tuple[float, float, float] | None = None
    terminal: tuple[float, float, float] | None = None
    ground_z: float = 0.0
    hover_height_m: float = 1.0
    table_xy_m: tuple[float, float] = (0.4, 0.4)


FIELD_OF_VIEW_RAD = math.radians(55.0)
"""The 3D view's vertical field of view (rerun's eye)."""
SCENE_ASPECT = 1.4
"""Width / height of the scene view the camera is framed for (the blueprint's layout)."""
CAMERA_ELEVATION_RAD = math.radians(20.0)
CAMERA_AZIMUTH_RAD = math.radians(-15.0)
"""Turn of the camera from square-on to the path (negative: a little from home's end)."""
CAMERA_MARGIN = 1.08

Vec3 = tuple[float, float, float]

HEADROOM_M = 0.3
"""Room kept above the flight's points: the drone's body and its label."""


def framing_points(f: Framing) -> list[Vec3]:
    """The points the camera keeps in view: home on the ground and at hover height, the
    table's foot and top corners, the terminal point (with :data:`HEADROOM_M` above the
    flight's points)."""
    hx, hy, _ = f.home
    pts = [(hx, hy, f.ground_z), (hx, hy, f.ground_z + f.hover_height_m + HEADROOM_M)]
    if f.object is not None:
        ox, oy, oz = f.object
        ax, ay = f.table_xy_m[0] / 2, f.table_xy_m[1] / 2
        pts += [
            (ox + sx * ax, oy + sy * ay, z)
            for sx in (-1, 1)
            for sy in (-1, 1)
            for z in (f.ground_z, oz)
        ]
    if f.terminal is not None:
        tx, ty, tz = f.terminal
        pts += [(tx, ty, tz), (tx, ty, tz + HEADROOM_M)]
    return pts


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def camera_for(f: Framing) -> tuple[Vec3, Vec3]:
    """``(eye position, look target)`` (m, world) of a camera beside the flight: it looks
    across the line from home to the terminal (or to the object) from the right, a little
    from home's end and above, back far enough that every :func:`framing_points` point is
    inside the field of view."""
    pts = framing_points(f)
    lo = [min(p[i] for p in pts) for i in range(3)]
    hi = [max(p[i] for p in pts) for i in range(3)]
    target: Vec3 = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)
    goal = f.terminal or f.object or (f.home[0] + 1.0, f.home[1], f.home[2])
    path = math.atan2(goal[1] - f.home[1], goal[0] - f.home[0])
    # horizontal bearing from the target to the eye: the path's right, turned toward home
    bearing = path - math.pi / 2 - CAMERA_AZIMUTH_RAD
    ce = math.cos(CAMERA_ELEVATION_RAD)
    back: Vec3 = (ce * math.cos(bearing), ce * math.sin(bearing), math.sin(CAMERA_ELEVATION_RAD))
    right: Vec3 = (-math.sin(bearing), math.cos(bearing), 0.0)
    up: Vec3 = (-back[2] * math.cos(bearing), -back[2] * math.sin(bearing), ce)
    tan_v = math.tan(FIELD_OF_VIEW_RAD / 2)
    tan_h = tan_v * SCENE_ASPECT
    distance = 0.0
    for p in pts:
        d = _sub(p, target)
        towards = _dot(d, back)  # nearer the eye than the target
        need = max(abs(_dot(d, right)) / tan_h, abs(_dot(d, up)) / tan_v) + towards
        distance = max(distance, need)
    distance *= CAMERA_MARGIN
    eye: Vec3 = (
        target[0] + distance * back[0],
        target[1] + distance * back[1],
        target[2] + distance * back[2],
    )
    return eye, target


def _time_series(p: Plot, y_range: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
    y_range = y_range or p.y_range
    return rrb.TimeSeriesView(
        name=p.title,
        contents=[f"/{s.path}" for s in p.series],
        axis_x=rrb.TimeAxis(link=LinkAxis.LinkToGlobal),
        axis_y=rrb.ScalarAxis(range=y_range) if y_range is not None else None,
        plot_legend=rrb.PlotLegend(corner="LeftTop"),
    )


def blueprint(framing: Framing | None = None, period_s: float = 1 / 30) -> rrb.Blueprint:
    """The layout (module docstring); ``framing`` fixes the 3D camera (rerun's own until
    home is known); the loop period plot spans 0 to twice the control period ``period_s``
    (s): a steady loop is a flat line in the middle, a late or missed tick stands out."""
    eye = None
    if framing is not None:
        position, target = camera_for(framing)
        eye = rrb.EyeControls3D(position=position, look_target=target, eye_up=(0.0, 0.0, 1.0))
    scene = rrb.Spatial3DView(name="scene", origin="/world", eye_controls=eye)
    lanes = rrb.StateTimelineView(
        name="phase, pilot, safety, gripper",
        contents=[f"/{path}" for path in STATE_LANES],
        time_view=rrb.TimeAxis(link=LinkAxis.LinkToGlobal),
    )
    events = rrb.TextLogView(
        name="events",
        origin="/events",
        columns=rrb.TextLogColumns(
            timeline_columns=[TimelineColumn(TIMELINE)],
            text_log_columns=[
                TextLogColumn(TextLogColumnKind.LogLevel),
                TextLogColumn(TextLogColumnKind.Body),
            ],
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                scene,
                events,
                rrb.Grid(
                    *(
                        _time_series(p, (0.0, 2e3 * period_s) if p is PERIOD else None)
                        for p in HEALTH
                    ),
                    grid_columns=3,
                ),
                row_shares=[11, 3, 5],
            ),
            rrb.Vertical(
                lanes,
                _time_series(TRACKING),
                _time_series(SPEED),
                rrb.Horizontal(*(_time_series(p) for p in RATES)),
                rrb.Horizontal(*(_time_series(p) for p in DRIVE)),
                row_shares=[4, 4, 3, 3, 3],
            ),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        collapse_panels=True,
    )
