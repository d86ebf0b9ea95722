"""Scenario sets: what ``swooper-rt eval --scenarios`` accepts.

A set is one of

- a scenario file (one scenario),
- a set file (``scenarios: [file, ...]``, see :func:`~swooper_rt.hil.scenario.load_scenarios`),
- a directory: every scenario file in it (``*.yaml``, sorted by name; set files in the
  directory are skipped so that their members are not counted twice),
- a name: a file or directory of ``config/scenarios`` (``table1``, ``table1_a``, ``faults``).

Errors are :class:`~swooper_rt.config.ConfigError` naming the file.
"""

from __future__ import annotations

from pathlib import Path

from swooper_rt.config import ConfigError, read_yaml
from swooper_rt.hil.scenario import SCENARIOS_DIR, Scenario, load_scenarios


def resolve_set_path(name_or_path: str | Path) -> Path:
    """The file or directory a set argument names (a path, or a name in config/scenarios)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    for c in (SCENARIOS_DIR / p, SCENARIOS_DIR / f"{p}.yaml"):
        if c.exists():
            return c
    raise ConfigError(str(name_or_path), "", "no such scenario file, set file or directory")


def is_set_file(path: Path) -> bool:
    """Whether a YAML file is a set file (a mapping with a ``scenarios`` key)."""
    raw = read_yaml(path, path.name)
    return "scenarios" in raw


def load_scenario_set(name_or_path: str | Path) -> list[Scenario]:
    """The scenarios of a set argument, in order; ConfigError if there are none."""
    path = resolve_set_path(name_or_path)
    if path.is_dir():
        files = sorted(f for f in path.glob("*.yaml") if f.is_file() and not is_set_file(f))
        if not files:
            raise ConfigError(str(path), "", "directory holds no scenario files")
        out: list[Scenario] = []
        for f in files:
            out += load_scenarios(f)
        return out
    return load_scenarios(path)


def unique_names(scenarios: list[Scenario]) -> list[str]:
    """Scenario names, suffixed ``#2``, ``#3`` ... where a name repeats."""
    seen: dict[str, int] = {}
    names = []
    for s in scenarios:
        n = seen.get(s.name, 0) + 1
        seen[s.name] = n
        names.append(s.name if n == 1 else f"{s.name}#{n}")
    return names
