"""Hostile files are refused fast with one clear line; a damaged flight log says what it lost.

Classes: files that are not regular files (FIFO, device, directory), files that are too
large, zip members that inflate to more than they may (a deflate bomb) or whose .npy
header claims more than the member holds (10^11 elements), YAML that is too large, too
deep, too long or repeats a key, and flight logs with missing or damaged chunks.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swooper_rt.config import ConfigError, load_config
from swooper_rt.control.policy import PolicyError, bundled_policy_path, load_policy
from swooper_rt.files import FileRefused, load_npz, read_bytes
from swooper_rt.yamlfile import MAX_DEPTH, YamlRefused, load_yaml

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "swooper_rt.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    p = tmp_path / "pipe.npz"
    os.mkfifo(p)
    return p


# ----------------------------------------------------------------------------- files


@pytest.mark.parametrize("kind", ["fifo", "device", "directory", "missing", "large"])
def test_read_bytes_refuses_what_is_not_a_small_regular_file(tmp_path: Path, kind: str) -> None:
    path = {
        "fifo": tmp_path / "f",
        "device": Path("/dev/zero"),
        "directory": tmp_path,
        "missing": tmp_path / "none",
        "large": tmp_path / "big",
    }[kind]
    if kind == "fifo":
        os.mkfifo(path)
    if kind == "large":
        path.write_bytes(b"x" * 2000)
    t0 = time.monotonic()
    with pytest.raises(FileRefused) as err:
        read_bytes(path, 1000, "thing")
    assert time.monotonic() - t0 < 1.0  # nothing blocks
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def _npz_bytes(members: dict[str, bytes], compress: bool = True) -> bytes:
    buf = io.BytesIO()
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", mode) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr)
    return buf.getvalue()


def test_a_deflate_bomb_is_refused_from_its_header(tmp_path: Path) -> None:
    header = _npy(np.zeros(0))
    bomb = tmp_path / "bomb.npz"
    # 64 MB of zeros behind a valid header deflate to ~64 kB (a 2 MB bomb: 2 GB)
    raw = io.BytesIO()
    with zipfile.ZipFile(raw, "w", zipfile.ZIP_DEFLATED) as zf, zf.open("w0.npy", "w") as m:
        m.write(header)
        block = bytes(16 * 1024 * 1024)
        for _ in range(4):
            m.write(block)
    bomb.write_bytes(raw.getvalue())
    assert bomb.stat().st_size < 200_000
    t0 = time.monotonic()
    with pytest.raises(PolicyError) as err:
        load_policy(bomb)
    assert "inflates to" in str(err.value) and time.monotonic() - t0 < 1.0


def test_an_npy_header_claiming_1e11_elements_is_refused(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": (10**11,)}
    )
    header = buf.getvalue()
    p = tmp_path / "huge.npz"
    p.write_bytes(_npz_bytes({"w0.npy": header + bytes(32)}))
    with pytest.raises(PolicyError) as err:
        load_policy(p)
    assert "claims 100000000000 elements" in str(err.value)


def test_the_policy_loader_refuses_a_fifo_without_blocking(fifo: Path) -> None:
    t0 = time.monotonic()
    with pytest.raises(PolicyError) as err:
        load_policy(fifo)
    assert "FIFO" in str(err.value) and time.monotonic() - t0 < 1.0


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=4096))
def test_random_bytes_as_an_npz_are_refused_not_raised(data: bytes) -> None:
    import tempfile

    with tempfile.NamedTemporaryFile(suffix=".npz") as fh:
        fh.write(data)
        fh.flush()
        with pytest.raises(FileRefused):
            load_npz(fh.name, 1 << 20, 1 << 20, 1 << 22)


def test_a_real_npz_reads_as_numpy_reads_it(tmp_path: Path) -> None:
    p = tmp_path / "a.npz"
    arrays = {"a": np.arange(12.0).reshape(3, 4), "b": np.asfortranarray(np.ones((2, 3))),
              "s": np.array("text"), "i": np.arange(5, dtype=np.int16)}  # fmt: skip
    np.savez_compressed(p, **arrays)
    got = load_npz(p, 1 << 20, 1 << 20, 1 << 22)
    for k, v in arrays.items():
        np.testing.assert_array_equal(got[k], v)
        assert got[k].dtype == v.dtype
    assert load_policy(bundled_policy_path()).sha256


# ----------------------------------------------------------------------------- YAML


def test_yaml_nested_100k_deep_is_refused_fast() -> None:
    t0 = time.monotonic()
    with pytest.raises(YamlRefused) as err:
        load_yaml("a: " + "[" * 100_000 + "]" * 100_000)
    assert "nested deeper" in str(err.value) and time.monotonic() - t0 < 5.0


def test_a_5_mb_yaml_list_is_refused_fast(tmp_path: Path) -> None:
    p = tmp_path / "big.yaml"
    p.write_text("safety:\n  geofence:\n    min: [" + "1, " * 1_700_000 + "1]\n")
    t0 = time.monotonic()
    with pytest.raises(ConfigError) as err:
        load_config(p)
    assert "larger than" in err.value.message and time.monotonic() - t0 < 1.0


def test_many_values_under_the_size_cap_are_refused() -> None:
    with pytest.raises(YamlRefused, match="more than"):
        load_yaml("x: [" + "1," * 60_000 + "1]")


def test_a_repeated_section_is_an_error_naming_the_key_and_file(tmp_path: Path) -> None:
    p = tmp_path / "two.yaml"
    p.write_text("safety:\n  max_tilt_deg: 50\nmission:\n  d_dist_m: 0.1\nsafety:\n  x: 1\n")
    with pytest.raises(ConfigError) as err:
        load_config(p)
    assert err.value.file == "two.yaml" and "repeated key 'safety'" in err.value.message
    assert "line 5" in err.value.message


def test_scientific_notation_is_a_number(tmp_path: Path) -> None:
    p = tmp_path / "sci.yaml"
    p.write_text("drivers:\n  fc:\n    baudrate: 1e6\nsafety:\n  max_speed_mps: 4e0\n")
    cfg = load_config(p)
    assert cfg.drivers.fc.baudrate == 1_000_000 and cfg.safety.max_speed_mps == 4.0
    assert load_yaml("v: 1.5e-3\nw: '1e9'\n") == {"v": 0.0015, "w": "1e9"}


@settings(max_examples=100, deadline=None)
@given(depth=st.integers(1, 2 * MAX_DEPTH))
def test_nesting_up_to_the_cap_loads_and_beyond_is_refused(depth: int) -> None:
    text = "[" * depth + "]" * depth
    if depth <= MAX_DEPTH:
        assert load_yaml(text) is not None
    else:
        with pytest.raises(YamlRefused):
            load_yaml(text)


@pytest.mark.parametrize("target", ["fifo", "/dev/zero", "dir"])
def test_check_refuses_a_config_that_is_not_a_file(tmp_path: Path, target: str) -> None:
    path = {"fifo": tmp_path / "c.yaml", "/dev/zero": Path("/dev/zero"), "dir": tmp_path}[target]
    if target == "fifo":
        os.mkfifo(path)
    p = run("check", "--config", str(path), timeout=30)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr


# ----------------------------------------------------------------------------- flight logs


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lockstep mission's flight log in many small chunks (max_rows 20)."""
    pytest.importorskip("pybullet")
    from swooper_rt.hil.runner import run_mission
    from swooper_rt.hil.scenario import find_scenario, load_scenario
    from swooper_rt.telemetry.recorder import FlightRecorder, build_meta

    cfg = load_config(ROOT / "config" / "hil.yaml")
    log = tmp_path_factory.mktemp("flight") / "log"
    rec = FlightRecorder(
        log, build_meta(cfg, "policy", str(bundled_policy_path()), 0.5), 100000, 0.5, 20
    )
    run_mission(cfg, load_scenario(find_scenario("default")), sinks=[rec])
    rec.close()
    assert len(list(log.glob("chunk-*.npz"))) > 20
    return log


def _copy(flown: Path, tmp_path: Path) -> Path:
    out = tmp_path / "log"
    shutil.copytree(flown, out)
    return out


def _replay(log: Path) -> tuple[int, str]:
    p = run("replay", str(log), timeout=120)
    assert "Traceback" not in p.stderr, p.stderr
    return p.returncode, p.stdout + p.stderr


def test_an_intact_log_replays_ok(flown: Path) -> None:
    code, out = _replay(flown)
    assert code == 0 and ": OK" in out, out


@pytest.mark.parametrize("which", ["first", "last", "middle"])
def test_a_deleted_chunk_is_listed_with_its_ticks_and_exits_1(
    flown: Path, tmp_path: Path, which: str
) -> None:
    log = _copy(flown, tmp_path)
    chunks = sorted(log.glob("chunk-*.npz"))
    victim = {"first": chunks[0], "last": chunks[-1], "middle": chunks[len(chunks) // 2]}[which]
    with np.load(victim, allow_pickle=False) as z:
        ticks = z["tick"]
    victim.unlink()
    code, out = _replay(log)
    assert code == 1 and "DATA LOST" in out and f"missing chunk {victim.name}" in out, out
    assert f"{len(ticks)} ticks lost: ticks {ticks[0]}-{ticks[-1]}" in out, out


def test_every_chunk_corrupt_is_not_ok(flown: Path, tmp_path: Path) -> None:
    log = _copy(flown, tmp_path)
    chunks = sorted(log.glob("chunk-*.npz"))
    for c in chunks:
        c.write_bytes(b"\x00" * 100)
    code, out = _replay(log)
    assert code == 1 and out.count("damaged chunk") == len(chunks), out
    assert "0 ticks" in out


def test_one_bad_first_chunk_does_not_discard_the_good_ones(flown: Path, tmp_path: Path) -> None:
    log = _copy(flown, tmp_path)
    chunks = sorted(log.glob("chunk-*.npz"))
    with np.load(chunks[0], allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    arrays["observation"] = arrays["observation"][:, :5]  # rows of the wrong width
    np.savez(chunks[0], **arrays)
    from swooper_rt.telemetry.recorder import read_log

    whole = read_log(flown)
    damaged = read_log(log)
    assert len(damaged) == len(whole) - 20
    assert damaged.bad_chunks and damaged.bad_chunks[0].startswith(chunks[0].name)
    code, out = _replay(log)
    assert code == 1 and "ticks lost" in out and "ticks 0-19" in out, out


def test_meta_json_as_a_fifo_is_refused(flown: Path, tmp_path: Path) -> None:
    log = _copy(flown, tmp_path)
    (log / "meta.json").unlink()
    os.mkfifo(log / "meta.json")
    code, out = _replay(log)
    assert code == 2 and "FIFO" in out


def test_a_recorded_policy_path_that_is_a_fifo_is_refused(
    flown: Path, tmp_path: Path, fifo: Path
) -> None:
    log = _copy(flown, tmp_path)
    meta = json.loads((log / "meta.json").read_text())
    meta["policy"]["path"] = str(fifo)
    (log / "meta.json").write_text(json.dumps(meta))
    code, out = _replay(log)
    assert code == 2 and "FIFO" in out
