"""Where the drone may be sent: the floor, the geofence and its reach (pure).

One set of rules for every point the drone flies to or works at (hover, grasp point,
terminal, landing) and for the object it grasps, used by the config check
(:mod:`swooper_rt.config`), the scenario check (:mod:`swooper_rt.hil.scenario`) and the
mission's commands (:mod:`swooper_rt.control.mission`), so that what ``check`` passes is
what the mission accepts. Points are body-origin positions in the world frame (m, z up).

- a flight point lies ``FLOOR_CLEARANCE_M`` above the floor (``mission.ground_height_m``;
  the take-off's lowest hover) and ``FENCE_MARGIN_M`` inside the geofence on every axis
  (the fallback controller overshoots a setpoint by a few cm, and a breach is a safety LAND);
- the object's centre lies above the floor and inside the geofence;
- the grasp point (object + ``mission.grasp_offset_m``) is above the object, since the
  fingers hang below the body;
- each leg (hover -> grasp point, grasp point -> terminal) is at most ``mission.max_reach_m``
  long horizontally: the approach and the lift have timeouts, and a target tens of metres
  away is a typo, not a mission;
- the object stands clear of the take-off column (``COLUMN_CLEARANCE_M``): the drone
  climbs straight up from home to the hover point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

Point = Sequence[float] | np.ndarray
"""A point (m, world): any 3-sequence of numbers, or a NumPy array."""

if TYPE_CHECKING:
    from swooper_rt.config import Config, MissionConfig, SafetyConfig

FLOOR_CLEARANCE_M = 0.2
"""Lowest flight point above the floor (m): the take-off's minimum hover height."""
FENCE_MARGIN_M = 0.1
"""How far inside the geofence a flight point must lie, on every axis (m)."""
COLUMN_CLEARANCE_M = 0.3
"""Least horizontal distance (m) between the object and the take-off column (home/hover)."""

_AXES = "xyz"


def _fmt(p: Point) -> str:
    return "[" + ", ".join(f"{float(v):.2f}" for v in p) + "]"


@dataclass(frozen=True)
class Airspace:
    """The floor height, the geofence box (m, world) and the reach of one leg (m)."""

    floor_z: float
    fence_min: tuple[float, float, float]
    fence_max: tuple[float, float, float]
    reach_m: float

    @classmethod
    def of(cls, mission: MissionConfig, safety: SafetyConfig) -> Airspace:
        g = safety.geofence
        return cls(
            float(mission.ground_height_m),
            (float(g.min[0]), float(g.min[1]), float(g.min[2])),
            (float(g.max[0]), float(g.max[1]), float(g.max[2])),
            float(mission.max_reach_m),
        )

    def flight_point_problem(self, p: Point) -> str | None:
        """Why the drone cannot fly to ``p`` (m, world), or None when it can."""
        if len(p) != 3 or not all(math.isfinite(float(v)) for v in p):
            return f"{list(p)} is not a finite 3-d point"
        low = self.floor_z + FLOOR_CLEARANCE_M
        if float(p[2]) < low:
            return (
                f"{_fmt(p)} m is below the floor: z must be at least {low:.2f} m "
                f"(floor {self.floor_z:.2f} m + {FLOOR_CLEARANCE_M} m)"
            )
        for i, axis in enumerate(_AXES):
            lo, hi = self.fence_min[i] + FENCE_MARGIN_M, self.fence_max[i] - FENCE_MARGIN_M
            if not lo <= float(p[i]) <= hi:
                return (
                    f"{_fmt(p)} m is outside the geofence: {axis} must be in "
                    f"[{lo:.2f}, {hi:.2f}] m ({FENCE_MARGIN_M} m inside it)"
                )
        return None

    def object_problem(self, p: Point) -> str | None:
        """Why an object centred at ``p`` (m, world) cannot be grasped, or None."""
        if len(p) != 3 or not all(math.isfinite(float(v)) for v in p):
            return f"{list(p)} is not a finite 3-d point"
        if float(p[2]) <= self.floor_z:
            return f"object {_fmt(p)} m is below the floor ({self.floor_z:.2f} m)"
        for i, axis in enumerate(_AXES):
            if not self.fence_min[i] <= float(p[i]) <= self.fence_max[i]:
                return (
                    f"object {_fmt(p)} m is outside the geofence on {axis} "
                    f"[{self.fence_min[i]:.2f}, {self.fence_max[i]:.2f}] m"
                )
        return None

    def reach_problem(self, a: Point, b: Point, what: str) -> str | None:
        """Why the leg ``a`` -> ``b`` (m, world) is too long, or None."""
        d = math.hypot(float(b[0]) - float(a[0]), float(b[1]) - float(a[1]))
        if d > self.reach_m:
            return f"{what} is {d:.2f} m away, beyond the reach of {self.reach_m:.2f} m"
        return None


@dataclass(frozen=True)
class GraspPlan:
    """The points of one grasp: the object, the grasp point and the terminal (m, world)."""

    object_position: tuple[float, float, float]
    grasp_point: tuple[float, float, float]
    terminal: tuple[float, float, float]


def grasp_plan(
    object_position: Point,
    mission: MissionConfig,
    terminal: Point | None = None,
) -> GraspPlan:
    """The grasp point (object + ``grasp_offset_m``) and the terminal point (``terminal``,
    else object + ``terminal_offset_m``) of a grasp of an object at ``object_position``."""
    o = tuple(float(v) for v in object_position)
    g = tuple(o[i] + float(mission.grasp_offset_m[i]) for i in range(3))
    if terminal is None:
        t = tuple(o[i] + float(mission.terminal_offset_m[i]) for i in range(3))
    else:
        t = tuple(float(v) for v in terminal)
    return GraspPlan(o, g, t)  # type: ignore[arg-type]


def grasp_problem(air: Airspace, plan: GraspPlan, start: Point) -> str | None:
    """Why the grasp ``plan`` cannot be flown from ``start`` (m, world), or None."""
    why = air.object_problem(plan.object_position)
    if why:
        return why
    why = air.flight_point_problem(plan.grasp_point)
    if why:
        return "grasp point " + why
    why = air.flight_point_problem(plan.terminal)
    if why:
        return "terminal point " + why
    return air.reach_problem(start, plan.grasp_point, "the grasp point") or air.reach_problem(
        plan.grasp_point, plan.terminal, "the terminal point (from the grasp point)"
    )


def config_problems(cfg: Config) -> list[tuple[str, str]]:
    """``(key, message)`` for every inconsistent limit or unflyable point of a config."""
    out: list[tuple[str, str]] = []
    m, s = cfg.mission, cfg.safety
    air = Airspace.of(m, s)
    if m.grasp_offset_m[2] <= 0.0:
        out.append(
            (
                "mission.grasp_offset_m[2]",
                f"must be above 0 (got {m.grasp_offset_m[2]}): the drone grasps from above, "
                "the fingers hang below its body",
            )
        )
    if s.arm_max_tilt_deg >= s.max_tilt_deg:
        out.append(
            (
                "safety.arm_max_tilt_deg",
                f"must be below safety.max_tilt_deg ({s.max_tilt_deg}): a drone allowed to arm "
                "would be in a tilt fault at once",
            )
        )
    if s.arm_max_speed_mps >= s.max_speed_mps:
        out.append(
            ("safety.arm_max_speed_mps", f"must be below safety.max_speed_mps ({s.max_speed_mps})")
        )
    if cfg.fallback.max_tilt_deg >= s.max_tilt_deg:
        out.append(
            (
                "fallback.max_tilt_deg",
                f"must be below safety.max_tilt_deg ({s.max_tilt_deg}): the fallback controller, "
                "which flies every recovery, would itself trip the tilt limit",
            )
        )
    if not s.geofence.min[2] <= m.ground_height_m:
        out.append(
            (
                "safety.geofence.min[2]",
                f"the geofence must contain home on the floor (mission.ground_height_m "
                f"{m.ground_height_m}); it starts at {s.geofence.min[2]}",
            )
        )
    hover_z = m.ground_height_m + max(m.hover_height_m, FLOOR_CLEARANCE_M)
    if hover_z > s.geofence.max[2] - FENCE_MARGIN_M:
        out.append(
            (
                "mission.hover_height_m",
                f"hover at {hover_z:.2f} m is not {FENCE_MARGIN_M} m inside the geofence "
                f"(max z {s.geofence.max[2]})",
            )
        )
    if m.land_touchdown_height_m >= m.hover_height_m:
        out.append(("mission.land_touchdown_height_m", "must be below mission.hover_height_m"))
    if math.hypot(m.grasp_offset_m[0], m.grasp_offset_m[1]) > COLUMN_CLEARANCE_M:
        out.append(
            (
                "mission.grasp_offset_m",
                f"the grasp point must be within {COLUMN_CLEARANCE_M} m of the object horizontally",
            )
        )
    off = m.terminal_offset_m
    if math.hypot(off[0], off[1]) > m.max_reach_m:
        out.append(
            (
                "mission.terminal_offset_m",
                f"{math.hypot(off[0], off[1]):.2f} m from the object, beyond "
                f"mission.max_reach_m ({m.max_reach_m})",
            )
        )
    highest_object = s.geofence.max[2]
    if highest_object + off[2] < air.floor_z + FLOOR_CLEARANCE_M:
        out.append(
            (
                "mission.terminal_offset_m[2]",
                f"{off[2]} m puts the terminal point below the floor for any object inside the "
                "geofence",
            )
        )
    return out


def scene_problems(
    air: Airspace,
    mission: MissionConfig,
    home: Point,
    object_position: Point,
    terminal: Point | None,
) -> list[tuple[str, str]]:
    """``(what, message)`` for a scene: ``what`` is ``home``, ``hover``, ``object``,
    ``grasp point`` or ``terminal``. ``home`` is where the drone takes off (on the floor),
    the hover point straight above it."""
    out: list[tuple[str, str]] = []
    hx, hy = float(home[0]), float(home[1])
    h = air.floor_z + max(mission.hover_height_m, FLOOR_CLEARANCE_M)
    hover = (hx, hy, h)
    for i, axis in enumerate("xy"):
        if (
            not air.fence_min[i] + FENCE_MARGIN_M
            <= float(home[i])
            <= air.fence_max[i] - FENCE_MARGIN_M
        ):
            out.append(("home", f"home {_fmt(home)} m is outside the geofence on {axis}"))
    why = air.flight_point_problem(hover)
    if why:
        out.append(("hover", "hover point " + why))
    plan = grasp_plan(object_position, mission, terminal)
    why = air.object_problem(plan.object_position)
    if why:
        out.append(("object", why))
    d = math.hypot(plan.object_position[0] - hx, plan.object_position[1] - hy)
    if d < COLUMN_CLEARANCE_M:
        out.append(
            (
                "object",
                f"object {d:.2f} m from the take-off column (home {_fmt(home)}): it must stand at "
                f"least {COLUMN_CLEARANCE_M} m clear of where the drone climbs and hovers",
            )
        )
    why = air.flight_point_problem(plan.grasp_point)
    if why:
        out.append(("grasp point", "grasp point " + why))
    why = air.reach_problem(hover, plan.grasp_point, "the grasp point (from the hover point)")
    if why:
        out.append(("grasp point", why))
    why = air.flight_point_problem(plan.terminal)
    if why:
        out.append(("terminal", "terminal point " + why))
    why = air.reach_problem(
        plan.grasp_point, plan.terminal, "the terminal point (from the grasp point)"
    )
    if why:
        out.append(("terminal", why))
    return out
