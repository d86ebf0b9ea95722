"""The mypyc-compiled tick: the import guard, and the same flight from both builds."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import swooper_rt
from swooper_rt import compiled_status

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def tree(tmp_path: Path, monkeypatch) -> tuple[Path, Path]:
    """A package root with one module ``pkg.mod``, a manifest that matches it, and an
    importable stand-in for the shared library (``fakegroup__mypyc``)."""
    source = "x = 1\n"
    (tmp_path / "fakegroup__mypyc.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "mod.py").write_text(source)
    manifest = tmp_path / "_compiled.json"
    sha = hashlib.sha256(source.encode()).hexdigest()
    manifest.write_text(json.dumps({"group": "fakegroup", "modules": {"pkg.mod": sha}}))
    return manifest, tmp_path


def test_matching_sources_and_an_importable_library_use_the_compiled_modules(tree) -> None:
    manifest, root = tree
    ok, why, names = compiled_status(manifest, root, env={})
    assert ok and names == ["pkg.mod"] and "compiled" in why


def test_an_edited_source_falls_back_to_pure_python_and_names_it(tree) -> None:
    manifest, root = tree
    (root / "pkg" / "mod.py").write_text("x = 2\n")
    ok, why, names = compiled_status(manifest, root, env={})
    assert not ok and "pkg.mod changed" in why and names == ["pkg.mod"]


def test_a_fallback_also_bypasses_extensions_the_manifest_does_not_name(tree) -> None:
    manifest, root = tree
    (root / "pkg" / "mod.py").write_text("x = 2\n")
    (root / "swooper_rt").mkdir()
    (root / "swooper_rt" / "old.py").write_text("")
    (root / "swooper_rt" / "old.cpython-311-x86_64-linux-gnu.so").write_bytes(b"")
    ok, _, names = compiled_status(manifest, root, env={})
    assert not ok and names == ["pkg.mod", "swooper_rt.old"]


def test_a_deleted_source_falls_back(tree) -> None:
    manifest, root = tree
    (root / "pkg" / "mod.py").unlink()
    assert not compiled_status(manifest, root, env={})[0]


def test_the_environment_switch_and_a_missing_library_fall_back(tree) -> None:
    manifest, root = tree
    ok, why, _ = compiled_status(manifest, root, env={"SWOOPER_RT_PURE": "1"})
    assert not ok and "SWOOPER_RT_PURE" in why
    assert compiled_status(manifest, root, env={"SWOOPER_RT_PURE": "0"})[0]
    data = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**data, "group": "no_such_swooper_group"}))
    ok, why, _ = compiled_status(manifest, root, env={})
    assert not ok and "C build failed" in why


def test_no_or_a_broken_manifest_is_pure_python(tmp_path) -> None:
    ok, why, names = compiled_status(tmp_path / "missing.json", tmp_path, env={})
    assert not ok and names == [] and "not compiled" in why
    # extensions left from an earlier compiled build: named, so that their .py files load
    pkg = tmp_path / "swooper_rt" / "control"
    pkg.mkdir(parents=True)
    (pkg / "core.py").write_text("")
    (pkg / "core.cpython-311-x86_64-linux-gnu.so").write_bytes(b"")
    (pkg / "orphan.cpython-311-x86_64-linux-gnu.so").write_bytes(b"")
    ok, _, names = compiled_status(tmp_path / "missing.json", tmp_path, env={})
    assert not ok and names == ["swooper_rt.control.core"]
    bad = tmp_path / "_compiled.json"
    bad.write_text("{not json")
    ok, why, names = compiled_status(bad, tmp_path, env={})
    assert not ok and "unreadable" in why
    assert names == ["swooper_rt.control.core"]  # the leftover extension is bypassed too


@pytest.mark.skipif(
    os.environ.get("SWOOPER_RT_REQUIRE_COMPILED", "") in ("", "0"),
    reason="SWOOPER_RT_REQUIRE_COMPILED not set (CI sets it)",
)
def test_a_build_that_must_be_compiled_is() -> None:
    assert swooper_rt.COMPILED, swooper_rt.COMPILED_WHY


def _module_files(env: dict[str, str]) -> dict[str, str]:
    code = (
        "import json, swooper_rt, swooper_rt.control.core as c, swooper_rt.estimation.kalman as k;"
        "print(json.dumps({'compiled': swooper_rt.COMPILED, 'core': c.__file__,"
        " 'kalman': k.__file__}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not swooper_rt.COMPILED, reason=swooper_rt.COMPILED_WHY)
def test_the_switch_loads_the_python_sources_past_the_extensions() -> None:
    compiled = _module_files(dict(os.environ))
    pure = _module_files({**os.environ, "SWOOPER_RT_PURE": "1"})
    assert compiled["compiled"] and not compiled["core"].endswith(".py")
    assert not pure["compiled"] and pure["core"].endswith("core.py")
    assert pure["kalman"].endswith("kalman.py")


MISSION = """
import hashlib, json, swooper_rt
from swooper_rt.config import default_config_path, load_config
from swooper_rt.hil.runner import run_mission
from swooper_rt.hil.scenario import find_scenario, load_scenario
h = hashlib.sha256()
def setup(rt, twin):
    rt.loop.sinks.append(lambda r: h.update(repr((r.channels, r.phase.value, r.gripper,
        r.estimate.position.tolist(), r.estimate.velocity.tolist(), r.events)).encode()))
cfg = load_config(default_config_path(True))
res = run_mission(cfg, load_scenario(find_scenario("table1_a")), 3, "classical", setup=setup)
print(json.dumps({"compiled": swooper_rt.COMPILED, "ticks": h.hexdigest(),
                  "success": res.success, "grasp_speed": res.grasp_speed_mps}))
"""


@pytest.mark.hil
@pytest.mark.skipif(not swooper_rt.COMPILED, reason=swooper_rt.COMPILED_WHY)
def test_compiled_and_pure_python_fly_the_same_mission_to_the_last_bit() -> None:
    """Every tick's channels, phase, gripper, estimate and events of one lockstep twin
    mission: the compiled modules compute exactly what their Python source does."""
    pytest.importorskip("pybullet")

    runs = {}
    for pure in ("0", "1"):
        env = {**os.environ, "SWOOPER_RT_PURE": pure}
        out = subprocess.run(
            [sys.executable, "-c", MISSION], env=env, capture_output=True, text=True,
            check=True, cwd=ROOT, timeout=300,
        )  # fmt: skip
        runs[pure] = json.loads(out.stdout.strip().splitlines()[-1])
    assert runs["0"]["compiled"] and not runs["1"]["compiled"]
    assert runs["0"]["success"]
    assert runs["0"]["ticks"] == runs["1"]["ticks"]
    assert runs["0"]["grasp_speed"] == runs["1"]["grasp_speed"]
