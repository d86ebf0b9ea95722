"""Fuzzing of the shipped config, airframe, scenario and object files.

Random, seeded mutations of every shipped file (keys deleted, duplicated, renamed
or retyped; values made NaN, infinite, huge, negative or of the wrong type; YAML
syntax broken; bytes truncated or flipped). Property: the file loads cleanly, or
the loader raises :class:`ConfigError` naming the file, and for a mutation of one
key a key of that file. ``SWOOPER_FUZZ_EXAMPLES`` sets the number of mutations per
file (default 25 for CI; e.g. 2000 for the long run).
"""

from __future__ import annotations

import copy
import math
import os
import random
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from swooper_rt.config import ConfigError, load_config
from swooper_rt.hil.airframe import load_airframe
from swooper_rt.hil.objects import load_object
from swooper_rt.hil.scenario import load_scenarios

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = int(os.environ.get("SWOOPER_FUZZ_EXAMPLES", "25"))

Path_ = tuple[str | int, ...]


def shipped_files() -> list[str]:
    """Config-relative names of every file fuzzed here."""
    cfg = ROOT / "config"
    names = ["drone.yaml", "hil.yaml", "airframe/swooper.yaml"]
    names += sorted(str(p.relative_to(cfg)) for p in (cfg / "scenarios").glob("*.yaml"))
    names += sorted(str(p.relative_to(cfg)) for p in (cfg / "objects").glob("*.yaml"))
    return names


def loader_for(rel: str) -> Callable[[Path], Any]:
    """The runtime's loader of a config-relative file name."""
    if rel.startswith("airframe/"):
        return load_airframe
    if rel.startswith("scenarios/"):
        return load_scenarios
    if rel.startswith("objects/"):
        return lambda p: load_object(str(p))
    return load_config


def leaf_paths(node: Any, prefix: Path_ = ()) -> Iterator[Path_]:
    """Every key path (dict keys and list indices) of a parsed YAML tree."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from leaf_paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*prefix, i)
            yield from leaf_paths(v, (*prefix, i))


def parent_of(tree: Any, path: Path_) -> Any:
    node = tree
    for k in path[:-1]:
        node = node[k]
    return node


WRONG_VALUES: list[Any] = [
    "text",
    "",
    [1, 2],
    [],
    {"a": 1},
    {},
    True,
    False,
    None,
    0,
    -1,
    math.nan,
    math.inf,
    -math.inf,
    1e300,
    -1e300,
    10**30,
    -(10**30),
    1e-300,
    [math.nan, 0.0, 0.0],
    ["x", "y", "z"],
]


@dataclass
class Mutation:
    """One mutation of a file: its new bytes, and the key path it touched (None: text-level)."""

    kind: str
    data: bytes
    path: Path_ | None


def mutate_tree(tree: dict, rnd: random.Random) -> tuple[str, dict, Path_]:
    """A key-level mutation of a parsed file."""
    tree = copy.deepcopy(tree)
    paths = list(leaf_paths(tree))
    path = rnd.choice(paths)
    parent = parent_of(tree, path)
    key = path[-1]
    kind = rnd.choice(["delete", "rename", "retype", "negate", "scale", "list_len"])
    if kind == "delete":
        del parent[key]
    elif kind == "rename" and isinstance(parent, dict):
        parent[f"{key}_x"] = parent.pop(key)
    elif kind == "negate" and isinstance(parent[key], int | float) and parent[key] is not True:
        parent[key] = -parent[key] if parent[key] else -1
    elif kind == "scale" and isinstance(parent[key], int | float) and parent[key] is not True:
        parent[key] = parent[key] * rnd.choice([1e6, 1e-6, 1e200, 0.0])
    elif kind == "list_len" and isinstance(parent[key], list):
        if parent[key] and rnd.random() < 0.5:
            parent[key].pop()
        else:
            parent[key].append(parent[key][0] if parent[key] else 1.0)
    else:
        kind = "retype"
        parent[key] = copy.deepcopy(rnd.choice(WRONG_VALUES))
    return kind, tree, path


def mutate_text(data: bytes, rnd: random.Random) -> tuple[str, bytes]:
    """A byte- or syntax-level mutation of a file (flipped bytes may make it non-UTF-8)."""
    kind = rnd.choice(["truncate", "flip", "syntax", "duplicate_line", "tab"])
    if kind == "truncate":
        return kind, data[: rnd.randrange(len(data))]
    if kind == "flip":
        b = bytearray(data)
        for _ in range(rnd.randint(1, 3)):
            i = rnd.randrange(len(b))
            b[i] = rnd.randrange(256)
        return kind, bytes(b)
    lines = data.split(b"\n")
    i = rnd.randrange(len(lines))
    if kind == "syntax":
        lines.insert(i, rnd.choice([b"key: [1, 2", b"{", b": :", b"- - ]", b"  bad: 'x", b"\x00"]))
    elif kind == "duplicate_line":
        lines.insert(i, lines[i])
    else:
        lines[i] = b"\t" + lines[i]
    return kind, b"\n".join(lines)


def mutations(original: bytes, seed: int, n: int) -> Iterator[Mutation]:
    """``n`` seeded mutations of a file (half key-level, half text-level)."""
    rnd = random.Random(seed)
    tree = yaml.safe_load(original)
    for k in range(n):
        if k % 2 == 0 and isinstance(tree, dict) and tree:
            kind, new, path = mutate_tree(tree, rnd)
            yield Mutation(kind, yaml.safe_dump(new, sort_keys=False).encode(), path)
        else:
            kind, data = mutate_text(original, rnd)
            yield Mutation(kind, data, None)


@pytest.fixture(scope="module")
def config_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A private copy of config/ (mutated files are written there, then restored)."""
    dst = tmp_path_factory.mktemp("fuzzcfg") / "config"
    shutil.copytree(ROOT / "config", dst)
    return dst


def load_outcome(load: Callable[[Path], Any], target: Path) -> ConfigError | None:
    """None on a clean load, the ConfigError otherwise; anything else propagates."""
    try:
        load(target)
    except ConfigError as exc:
        return exc
    return None


def check_error(exc: ConfigError, m: Mutation, target: Path, tree_keys: set[str]) -> None:
    """The error names the file and, for a key-level mutation, a key."""
    msg = str(exc)
    assert exc.file, f"{m.kind}: error without a file: {msg}"
    assert exc.message, f"{m.kind}: error without a message"
    if m.path is None:
        return
    assert exc.key, f"{m.kind} at {m.path}: error names no key: {msg}"
    top = exc.key.split(".")[0].split("[")[0]
    assert top in tree_keys or top == "(top level)" or str(m.path[0]) in msg, (
        f"{m.kind} at {m.path}: error names an unrelated key: {msg}"
    )


@pytest.mark.parametrize("rel", shipped_files())
def test_mutated_file_loads_cleanly_or_names_file_and_key(config_copy: Path, rel: str) -> None:
    target = config_copy / rel
    original = target.read_bytes()
    load = loader_for(rel)
    assert load_outcome(load, target) is None, "the shipped file itself must load"
    tree = yaml.safe_load(original)
    top_keys = {str(k) for k in tree} | {"base"} if isinstance(tree, dict) else set()
    seed = sum(rel.encode())
    counts = {"ok": 0, "error": 0}
    try:
        for m in mutations(original, seed, EXAMPLES):
            target.write_bytes(m.data)
            try:
                exc = load_outcome(load, target)
            except Exception as bad:
                pytest.fail(f"{rel}: {m.kind} mutation at {m.path}: {type(bad).__name__}: {bad}")
            if exc is None:
                counts["ok"] += 1
            else:
                counts["error"] += 1
                check_error(exc, m, target, top_keys)
    finally:
        target.write_bytes(original)
    assert counts["error"] > 0, f"{rel}: no mutation was refused: the fuzzer is not biting"


FLOAT_KEYS = {
    "hil.yaml": ("hil", "mocap_noise_m"),
    "airframe/swooper.yaml": ("mass_kg",),
    "scenarios/table1_a.yaml": ("object_yaw_deg",),
    "objects/cup.yaml": ("mass_kg",),
}


@pytest.mark.parametrize("rel", sorted(FLOAT_KEYS))
def test_integer_beyond_float_range_is_a_config_error(config_copy: Path, rel: str) -> None:
    target = config_copy / rel
    original = target.read_bytes()
    tree = yaml.safe_load(original)
    path = FLOAT_KEYS[rel]
    parent_of(tree, path)[path[-1]] = 10**400
    try:
        target.write_text(yaml.safe_dump(tree, sort_keys=False))
        with pytest.raises(ConfigError, match=path[-1]):
            loader_for(rel)(target)
    finally:
        target.write_bytes(original)


@pytest.mark.parametrize("rel", ["hil.yaml", "scenarios/default.yaml", "objects/pouch.yaml"])
def test_non_utf8_file_is_a_config_error(config_copy: Path, rel: str) -> None:
    target = config_copy / rel
    original = target.read_bytes()
    try:
        target.write_bytes(original + b"\n# caf\xe9\n")
        with pytest.raises(ConfigError, match=Path(rel).name):
            loader_for(rel)(target)
    finally:
        target.write_bytes(original)


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "swooper_rt.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def first_refused(original: bytes, rel: str, config_copy: Path, seed: int) -> bytes:
    """The first seeded key-level mutation of ``rel`` that the loader refuses."""
    target = config_copy / rel
    rnd = random.Random(seed)
    tree = yaml.safe_load(original)
    try:
        for _ in range(200):
            _, new, _ = mutate_tree(tree, rnd)
            data = yaml.safe_dump(new, sort_keys=False).encode()
            target.write_bytes(data)
            if load_outcome(loader_for(rel), target) is not None:
                return data
    finally:
        target.write_bytes(original)
    raise AssertionError(f"no refused mutation of {rel} in 200 tries")


@pytest.mark.parametrize("seed", [1, 2])
def test_cli_check_refuses_mutated_config_with_exit_2(config_copy: Path, seed: int) -> None:
    original = (config_copy / "hil.yaml").read_bytes()
    bad = config_copy / f"bad_hil_{seed}.yaml"
    bad.write_bytes(first_refused(original, "hil.yaml", config_copy, seed))
    try:
        r = run_cli("check", "--config", str(bad), cwd=config_copy.parent)
    finally:
        bad.unlink()
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert "config error" in r.stderr and bad.name in r.stderr


def test_cli_hil_refuses_mutated_scenario_with_exit_2(config_copy: Path) -> None:
    rel = "scenarios/table1_c.yaml"
    original = (config_copy / rel).read_bytes()
    data = first_refused(original, rel, config_copy, 3)
    bad = config_copy / "scenarios" / "bad_scenario.yaml"
    bad.write_bytes(data)
    try:
        r = run_cli("--hil", "--scenario", str(bad), "--json", cwd=config_copy.parent)
    finally:
        bad.unlink()
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert "bad_scenario.yaml" in r.stderr
    assert r.stdout == ""


def test_cli_hil_refuses_truncated_scenario_with_exit_2(config_copy: Path) -> None:
    original = (config_copy / "scenarios" / "table1_b.yaml").read_bytes()
    bad = config_copy / "scenarios" / "truncated.yaml"
    bad.write_bytes(original[: len(original) // 2] + b"\nobject_position_m: [0.1, ")
    try:
        r = run_cli("--hil", "--scenario", str(bad), "--json", cwd=config_copy.parent)
    finally:
        bad.unlink()
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert "truncated.yaml" in r.stderr and "invalid YAML" in r.stderr
