# ruff: noqa: RUF009 -- rng() builds range-checked dataclass fields, as in config.py
"""Scenario files: where the object stands relative to the drone, and how the twin is perturbed.

A scenario (``config/scenarios/*.yaml``, documented in docs/hil.md) places the
object relative to the drone's hover pose at policy start, in that pose's yaw
frame, exactly like Table I of the paper. A *set* file holds only
``scenarios: [file, ...]`` (paths relative to the set file). Errors are
:class:`~swooper_rt.config.ConfigError` naming file and key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from swooper_rt.config import (
    CONFIG_DIR,
    ConfigError,
    MissionConfig,
    SafetyConfig,
    Vec3,
    convert,
    read_yaml,
    rng,
)
from swooper_rt.geometry import Airspace, scene_problems
from swooper_rt.hil.objects import ObjectSpec, load_object, object_spec_from_raw
from swooper_rt.hil.world import Layout

SCENARIOS_DIR = CONFIG_DIR / "scenarios"


@dataclass(frozen=True)
class DropoutWindow:
    """Mocap delivers nothing for ``body`` between ``start_s`` and ``end_s`` (twin time, s)."""

    body: Literal["drone", "object", "both"] = "both"
    start_s: float = rng(0.0, 0.0, 1e6)
    end_s: float = rng(0.0, 0.0, 1e6)

    def covers(self, body: str, t: float) -> bool:
        return (self.body in ("both", body)) and self.start_s <= t < self.end_s


@dataclass(frozen=True)
class Perturbations:
    """Deviations of the twin from the nominal drone; ``null`` keeps the hil config's value."""

    mass_factor: float = rng(1.0, 0.5, 2.0)
    thrust_gain_factor: float = rng(1.0, 0.5, 1.5)
    command_latency_s: float | None = rng(None, 0.0, 0.5)
    mocap_noise_m: float | None = rng(None, 0.0, 0.1)
    mocap_latency_s: float | None = rng(None, 0.0, 0.5)
    battery_sag_per_min: float | None = rng(None, 0.0, 0.5)
    mocap_dropouts: list[DropoutWindow] = field(default_factory=list)


@dataclass(frozen=True)
class ScenarioFile:
    """The keys of one scenario file."""

    name: str = ""
    description: str = ""
    object_position_m: Vec3 = rng([0.85, 0.05, -0.15], -20.0, 20.0)
    """Object centre relative to the hover pose at policy start, in its yaw frame (m)."""
    object_yaw_deg: float = rng(0.0, -180.0, 180.0)
    """Object yaw relative to the hover yaw (deg)."""
    object: str = "foam_block"
    """Name of a ``config/objects`` file, or an inline mapping of ObjectSpec keys."""
    terminal_m: Vec3 | None = rng(None, -20.0, 20.0)
    """Terminal point relative to the object's initial centre (world, m); null = mission default."""
    hover_xy_m: tuple[float, float] = rng([0.0, 0.0], -100.0, 100.0)
    hover_yaw_deg: float = rng(0.0, -180.0, 180.0)
    table_size_m: tuple[float, float] = rng([0.4, 0.4], 0.05, 5.0)
    perturbations: Perturbations = field(default_factory=Perturbations)


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario: the file's keys, the resolved object, and where it came from."""

    spec: ScenarioFile
    obj: ObjectSpec
    source: str = ""

    @property
    def name(self) -> str:
        return self.spec.name or (Path(self.source).stem if self.source else "scenario")

    def hover_pose(self, mission: MissionConfig) -> tuple[np.ndarray, float]:
        """(position (3,) m world, yaw rad) of the hover pose at policy start."""
        x, y = self.spec.hover_xy_m
        return np.array([x, y, mission.hover_height_m]), math.radians(self.spec.hover_yaw_deg)

    def object_pose(self, mission: MissionConfig) -> tuple[np.ndarray, float]:
        """(centre (3,) m world, yaw rad) of the object at t = 0."""
        hover, yaw = self.hover_pose(mission)
        rx, ry, rz = self.spec.object_position_m
        c, s = math.cos(yaw), math.sin(yaw)
        pos = hover + np.array([c * rx - s * ry, s * rx + c * ry, rz])
        return pos, yaw + math.radians(self.spec.object_yaw_deg)

    def terminal_point(self, mission: MissionConfig) -> np.ndarray:
        """Terminal point (3,) m world."""
        obj, _ = self.object_pose(mission)
        off = (
            self.spec.terminal_m if self.spec.terminal_m is not None else mission.terminal_offset_m
        )
        return obj + np.asarray(off, dtype=float)

    def layout(self, mission: MissionConfig) -> Layout:
        """Initial scene: drone on the ground under the hover pose, object on its table."""
        hover, yaw = self.hover_pose(mission)
        obj, obj_yaw = self.object_pose(mission)
        return Layout(
            drone_xy=(float(hover[0]), float(hover[1])),
            drone_yaw=yaw,
            object_position=(float(obj[0]), float(obj[1]), float(obj[2])),
            object_yaw=obj_yaw,
            table_size_xy=self.spec.table_size_m,
        )

    def check(self, mission: MissionConfig, safety: SafetyConfig | None = None) -> None:
        """Raise ConfigError when the scene cannot be built or flown with this mission and
        safety config (floor, geofence, reach: swooper_rt/geometry.py), naming the key."""
        file = Path(self.source).name if self.source else "scenario"
        air = Airspace.of(mission, safety if safety is not None else SafetyConfig())
        hover, _ = self.hover_pose(mission)
        home = (float(hover[0]), float(hover[1]), mission.ground_height_m)
        obj, _ = self.object_pose(mission)
        terminal = self.terminal_point(mission)
        keys = {
            "home": "hover_xy_m",
            "hover": "hover_xy_m",
            "object": "object_position_m",
            "grasp point": "object_position_m",
            "terminal": "terminal_m" if self.spec.terminal_m is not None else "object_position_m",
        }
        if obj[2] - self.obj.height_m / 2.0 < 0.0:
            raise ConfigError(
                file,
                "object_position_m[2]",
                f"object bottom {obj[2] - self.obj.height_m / 2.0:.3f} m is below the ground "
                f"(hover height {mission.hover_height_m} m)",
            )
        for what, message in scene_problems(air, mission, home, obj, terminal):
            raise ConfigError(file, keys[what], message)


def _check_file(spec: ScenarioFile, file: str) -> None:
    for i, w in enumerate(spec.perturbations.mocap_dropouts):
        if w.end_s <= w.start_s:
            raise ConfigError(
                file, f"perturbations.mocap_dropouts[{i}].end_s", "must be after start_s"
            )


def scenario_from_raw(raw: dict, file: str, folder: Path, source: str = "") -> Scenario:
    """Validate a scenario mapping read from ``file`` (objects searched from ``folder``)."""
    raw = dict(raw)
    obj_raw = raw.pop("object", "foam_block")
    if isinstance(obj_raw, dict):
        obj = object_spec_from_raw(obj_raw, file, "object")
        raw["object"] = obj.name
    elif isinstance(obj_raw, str):
        try:
            obj = load_object(obj_raw, (folder.parent / "objects", folder))
        except ConfigError as exc:
            raise ConfigError(file, "object", f"unknown object {obj_raw!r} ({exc})") from None
        raw["object"] = obj_raw
    else:
        raise ConfigError(file, "object", "expected an object name or a mapping")
    spec = convert(raw, ScenarioFile, file, "")
    _check_file(spec, file)
    return Scenario(spec, obj, source)


def find_scenario(name_or_path: str) -> Path:
    """A scenario by path, or by name in the shipped ``config/scenarios`` folder."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    for c in (SCENARIOS_DIR / name_or_path, SCENARIOS_DIR / f"{name_or_path}.yaml"):
        if c.is_file():
            return c
    return p


MAX_SCENARIOS = 10000
"""Most scenarios one set may expand to (sets may list sets)."""


def load_scenarios(path: str | Path, _within: tuple[Path, ...] = ()) -> list[Scenario]:
    """All scenarios of a scenario file (one) or a set file (its list, in order). A set
    that lists itself, directly or through other sets, is an error."""
    path = Path(path)
    if path.resolve() in _within:
        chain = " -> ".join(p.name for p in (*_within, path.resolve()))
        raise ConfigError(path.name, "scenarios", f"a set that includes itself ({chain})")
    raw = read_yaml(path, path.name)
    if "scenarios" not in raw:
        return [scenario_from_raw(raw, path.name, path.parent, str(path.resolve()))]
    extra = sorted(set(raw) - {"scenarios", "name", "description"})
    if extra:
        raise ConfigError(path.name, extra[0], "unknown key in a scenario set")
    items = raw["scenarios"]
    if not isinstance(items, list) or not items:
        raise ConfigError(path.name, "scenarios", "expected a non-empty list of file names")
    out: list[Scenario] = []
    for i, item in enumerate(items):
        if not isinstance(item, str):
            raise ConfigError(path.name, f"scenarios[{i}]", "expected a file name")
        sub = path.parent / item
        if not sub.is_file():
            raise ConfigError(path.name, f"scenarios[{i}]", f"file not found: {item}")
        out += load_scenarios(sub, (*_within, path.resolve()))
        if len(out) > MAX_SCENARIOS:
            raise ConfigError(path.name, "scenarios", f"expands to more than {MAX_SCENARIOS}")
    return out


def load_scenario(path: str | Path) -> Scenario:
    """The single scenario of a scenario file (a set file is an error)."""
    path = Path(path)
    items = load_scenarios(path)
    if len(items) != 1 or Path(items[0].source) != path.resolve():
        raise ConfigError(path.name, "scenarios", "is a scenario set; load it with load_scenarios")
    return items[0]
