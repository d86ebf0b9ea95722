"""Scenario sets for ``swooper-rt eval``: file, set file, directory, shipped names, errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from swooper_rt.config import ConfigError
from swooper_rt.evaluation.randomize import (
    Randomization,
    draw_perturbations,
    randomized_scenario,
    trial_seeds,
)
from swooper_rt.evaluation.sets import load_scenario_set, resolve_set_path, unique_names
from swooper_rt.hil.scenario import Perturbations

SCENARIO = """name: {name}
object_position_m: [0.9, 0.0, -0.15]
object_yaw_deg: {yaw}
object: foam_block
"""


def write_scenario(folder: Path, name: str, yaw: float = 0.0) -> Path:
    p = folder / f"{name}.yaml"
    p.write_text(SCENARIO.format(name=name, yaw=yaw))
    return p


@pytest.fixture
def scen_dir(tmp_path: Path, config_dir: Path) -> Path:
    """A scenarios folder beside a copy of the shipped objects (objects resolve from ../objects)."""
    shutil.copytree(config_dir / "objects", tmp_path / "objects")
    d = tmp_path / "scenarios"
    d.mkdir()
    return d


def test_single_scenario_file(scen_dir: Path) -> None:
    p = write_scenario(scen_dir, "one", 10.0)
    (s,) = load_scenario_set(p)
    assert s.name == "one" and s.spec.object_yaw_deg == 10.0


def test_set_file_keeps_order(scen_dir: Path) -> None:
    write_scenario(scen_dir, "b")
    write_scenario(scen_dir, "a")
    (scen_dir / "set.yaml").write_text("scenarios: [b.yaml, a.yaml, b.yaml]\n")
    got = load_scenario_set(scen_dir / "set.yaml")
    assert [s.name for s in got] == ["b", "a", "b"]
    assert unique_names(got) == ["b", "a", "b#2"]


def test_directory_takes_scenarios_sorted_and_skips_set_files(scen_dir: Path) -> None:
    write_scenario(scen_dir, "zeta", 30.0)
    write_scenario(scen_dir, "alpha", -30.0)
    (scen_dir / "all.yaml").write_text("scenarios: [zeta.yaml, alpha.yaml]\n")
    got = load_scenario_set(scen_dir)
    assert [s.name for s in got] == ["alpha", "zeta"]


def test_shipped_names_resolve() -> None:
    assert [s.name for s in load_scenario_set("table1")] == [f"table1_{c}" for c in "abcde"]
    yaws = [s.spec.object_yaw_deg for s in load_scenario_set("yaw_sweep")]
    assert yaws == list(range(-90, 91, 15))
    objects = [s.obj.name for s in load_scenario_set("objects")]
    assert sorted(objects) == ["cup", "foam_block", "pouch", "rubber_toy"]


@pytest.mark.parametrize(
    ("content", "key"),
    [
        ("scenarios: []\n", "scenarios"),
        ("scenarios: [missing.yaml]\n", "scenarios[0]"),
        ("scenarios: [a.yaml]\nextra: 1\n", "extra"),
    ],
)
def test_bad_set_files_name_the_key(scen_dir: Path, content: str, key: str) -> None:
    write_scenario(scen_dir, "a")
    (scen_dir / "bad.yaml").write_text(content)
    with pytest.raises(ConfigError) as exc:
        load_scenario_set(scen_dir / "bad.yaml")
    assert exc.value.key == key


def test_missing_path_and_empty_directory(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such scenario"):
        resolve_set_path(tmp_path / "nope.yaml")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="no scenario files"):
        load_scenario_set(tmp_path / "empty")


def test_randomisation_stays_in_range_and_keeps_scenario_choices() -> None:
    r = Randomization()
    gen = np.random.default_rng(1)
    base = Perturbations(mass_factor=1.1, mocap_noise_m=0.004)
    draws = [draw_perturbations(base, gen, r) for _ in range(300)]
    mass = np.array([d.mass_factor for d in draws]) / 1.1
    gain = np.array([d.thrust_gain_factor for d in draws])
    lat = np.array([d.command_latency_s for d in draws])
    assert mass.min() >= 0.8 - 1e-9 and mass.max() <= 1.2 + 1e-9
    assert mass.max() - mass.min() > 0.3  # it really spreads over the range
    assert gain.min() >= 0.85 - 1e-9 and gain.max() <= 1.15 + 1e-9
    assert lat.min() >= 0.0 and lat.max() <= 0.04 and lat.max() - lat.min() > 0.03
    assert all(d.mocap_noise_m == 0.004 for d in draws)  # fixed by the scenario: kept


def test_trial_seeds_are_reproducible_and_distinct() -> None:
    (s,) = load_scenario_set("table1_a")
    a_seed, a_gen = trial_seeds(0, 0, 3)
    b_seed, b_gen = trial_seeds(0, 0, 3)
    assert a_seed == b_seed
    ra, rb = randomized_scenario(s, a_gen), randomized_scenario(s, b_gen)
    assert ra.spec.perturbations == rb.spec.perturbations
    assert ra.spec.object_position_m == s.spec.object_position_m
    seeds = {trial_seeds(0, j, i)[0] for j in range(3) for i in range(20)}
    assert len(seeds) == 60
