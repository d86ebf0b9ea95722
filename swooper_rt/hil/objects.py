# ruff: noqa: RUF009 -- rng() builds range-checked dataclass fields, as in config.py
"""Graspable objects of the twin (``config/objects/*.yaml``).

Object frame: x along the approach (the drone flies along it), y across the
fingers (the grasped width), z up; the origin is the object's centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from swooper_rt.config import CONFIG_DIR, ConfigError, Vec3, convert, read_yaml, rng

OBJECTS_DIR = CONFIG_DIR / "objects"
RELEASE_MARGIN_M = 0.01
"""A held object is released once the fingers open this far (m) past the opening at which
they closed on it (the twin and the training environment)."""


@dataclass(frozen=True)
class ObjectSpec:
    """Shape, size and mass of one object. A cylinder uses ``size_m[0]`` as diameter."""

    name: str = "object"
    shape: Literal["box", "cylinder"] = "box"
    size_m: Vec3 = rng([0.08, 0.02, 0.14], 0.005, 2.0)
    mass_kg: float = rng(0.007, 0.0005, 5.0)
    friction: float = rng(0.8, 0.0, 5.0)

    @property
    def height_m(self) -> float:
        return self.size_m[2]

    @property
    def grasp_width_m(self) -> float:
        """Width between the fingers when grasped (m)."""
        return self.size_m[0] if self.shape == "cylinder" else self.size_m[1]


def object_spec_from_raw(raw: object, file: str, key: str) -> ObjectSpec:
    """Validate an inline object mapping (``key`` is its path in ``file``)."""
    return convert(raw, ObjectSpec, file, key)


def load_object(name_or_path: str, search: tuple[Path, ...] = ()) -> ObjectSpec:
    """An object by file path or by name in ``search`` folders, then ``config/objects``."""
    p = Path(name_or_path)
    candidates = [p] if p.suffix else []
    for folder in (*search, OBJECTS_DIR):
        candidates += [folder / name_or_path, folder / f"{name_or_path}.yaml"]
    for c in candidates:
        if c.is_file():
            spec = convert(read_yaml(c, c.name), ObjectSpec, c.name, "")
            return (
                spec if spec.name != "object" else ObjectSpec(**{**spec.__dict__, "name": c.stem})
            )
    raise ConfigError(f"{name_or_path}.yaml", "", "object file not found")
