"""Bad command lines give a clean error (exit 2, no traceback) in bounded time, never a hang.

Each case is a real subprocess of ``swooper-rt`` or ``swooper-ctl``, as an operator
would type it; every wait in it is bounded by the subprocess timeout here.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

from swooper_rt.betaflight import msp

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def run(prog: str, *args: str, env: dict | None = None, timeout: float = 60):
    module = {"rt": "swooper_rt.cli", "ctl": "swooper_rt.ground.ctl"}[prog]
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env=env or ENV,
        stdin=subprocess.DEVNULL,
    )
    return p, time.monotonic() - t0


def clean_error(p: subprocess.CompletedProcess, *words: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr, p.stderr
    # one line (pybullet prints its build banner on import; that line is not ours)
    lines = [
        line
        for line in p.stderr.splitlines()
        if line.strip() and not line.startswith("pybullet build time")
    ]
    assert len(lines) == 1, p.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture
def a_file(tmp_path: Path) -> Path:
    p = tmp_path / "a_file"
    p.write_text("x")
    return p


# ----------------------------------------------------------------------------- swooper-rt


def test_negative_seed(tmp_path: Path) -> None:
    p, _ = run("rt", "--hil", "--seed", "-1")
    clean_error(p, "--seed")


@pytest.mark.parametrize("where", ["file", "uncreatable", "existing log"])
def test_log_onto_a_bad_place(tmp_path: Path, a_file: Path, where: str) -> None:
    pytest.importorskip("pybullet")
    if where == "existing log":
        log = tmp_path / "log"
        log.mkdir()
        (log / "meta.json").write_text("{}")
    else:
        log = a_file if where == "file" else a_file / "sub" / "log"
    p, dt = run("rt", "--hil", "--log", str(log))
    clean_error(p, "--log")
    assert dt < 30  # refused before the mission, not after it


def test_rerun_save_onto_a_directory(tmp_path: Path) -> None:
    pytest.importorskip("pybullet")
    p, _ = run("rt", "--hil", "--rerun-save", str(tmp_path))
    clean_error(p, "--rerun-save", "directory")


def test_a_scenario_set_that_includes_itself(tmp_path: Path) -> None:
    pytest.importorskip("pybullet")
    (tmp_path / "a.yaml").write_text("scenarios: [b.yaml]\n")
    (tmp_path / "b.yaml").write_text("scenarios: [a.yaml]\n")
    p, _ = run("rt", "--hil", "--scenario", str(tmp_path / "a.yaml"))
    clean_error(p, "includes itself", "a.yaml -> b.yaml -> a.yaml")


def test_eval_out_onto_a_file_fails_before_any_trial(a_file: Path) -> None:
    pytest.importorskip("pybullet")
    p, dt = run("rt", "eval", "--scenarios", "table1", "--trials", "20", "--out", str(a_file))
    clean_error(p, "--out", "not a directory")
    assert dt < 30  # 100 trials would take minutes


def test_hil_without_pybullet_says_what_to_install(tmp_path: Path) -> None:
    (tmp_path / "pybullet.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'pybullet'\", name='pybullet')\n"
    )
    env = {**ENV, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"}
    p, _ = run("rt", "--hil", env=env)
    clean_error(p, "pybullet", "swooper-rt[hil]")


class ShortPayloadFc:
    """A pty 'FC' answering every MSP request with an empty payload."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self._stop = False
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        import select

        parser = msp.MspParser()
        while not self._stop:
            if not select.select([self.master], [], [], 0.05)[0]:
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            for f in parser.feed(data):
                os.write(self.master, msp.encode(f.cmd, b"", version=f.version, direction=">"))

    def close(self) -> None:
        self._stop = True
        self._thread.join(2)
        os.close(self.master)
        os.close(self.slave)


def test_fc_info_against_an_fc_answering_short_payloads() -> None:
    fc = ShortPayloadFc()
    try:
        p, _ = run("rt", "fc", "info", "--port", fc.path, "--timeout", "5")
    finally:
        fc.close()
    clean_error(p, "malformed")


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--port", "loop://"], "loop://"),
        (["--port", "/dev/null", "--baudrate", "99999999999"], "--baudrate"),
        (["--port", "socket://127.0.0.1:1", "--timeout", "nan"], "--timeout"),
    ],
)
def test_fc_info_bad_ports_and_options(args: list[str], words: str) -> None:
    p, _ = run("rt", "fc", "info", *args)
    clean_error(p, words)


# ----------------------------------------------------------------------------- swooper-ctl


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--endpoint", "nonsense", "status"], "nonsense"),
        (["--timeout", "-1", "status"], "--timeout"),
        (["--timeout", "1e9", "status"], "--timeout"),
        (["--key", "/dev/zero", "--server-key", "/dev/zero", "status"], "/dev/zero"),
    ],
)
def test_ctl_bad_options_fail_fast(args: list[str], words: str) -> None:
    p, dt = run("ctl", *args, timeout=20)
    clean_error(p, words)
    assert dt < 10


def test_ctl_keys_into_an_unwritable_place(a_file: Path) -> None:
    p, _ = run("ctl", "keys", str(a_file / "keys"))
    clean_error(p, "cannot write keys")


def test_ctl_output_into_a_closed_pipe(tmp_path: Path) -> None:
    """``swooper-ctl keys DIR | head -1``: the reader leaves early; no traceback."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "swooper_rt.ground.ctl", "keys", str(tmp_path / "k")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
        env=ENV,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before anything is read
    err = proc.stderr.read().decode()
    assert proc.wait(20) == 0 and "Traceback" not in err and "BrokenPipe" not in err, err


def test_neighbours_eval_workers_and_replay_outputs(tmp_path: Path) -> None:
    pytest.importorskip("pybullet")
    p, _ = run("rt", "eval", "--scenarios", "table1_a", "--trials", "1", "--workers", "0")
    clean_error(p, "--workers")
    p, _ = run("rt", "replay", str(tmp_path), "--rerun-save", str(tmp_path))
    clean_error(p, "--rerun-save", "directory")
    p, _ = run("rt", "eval", "--seed", "-5")
    clean_error(p, "--seed")


def test_the_daemons_telemetry_paths_are_config_errors(tmp_path: Path, a_file: Path) -> None:
    """``telemetry.log_dir`` under a file and ``telemetry.rerun_file`` onto a directory stop
    the daemon before it starts, naming the key (not a traceback from the recorder)."""
    import dataclasses

    from swooper_rt.app import daemon_sinks
    from swooper_rt.config import ConfigError, load_config

    cfg = load_config(ROOT / "config" / "drone.yaml")
    bad_log = dataclasses.replace(
        cfg, telemetry=dataclasses.replace(cfg.telemetry, log_dir=str(a_file / "logs"))
    )
    with pytest.raises(ConfigError) as err:
        daemon_sinks(bad_log, None)
    assert err.value.key == "telemetry.log_dir" and err.value.file == "drone.yaml"
    bad_rrd = dataclasses.replace(
        cfg, telemetry=dataclasses.replace(cfg.telemetry, rerun="save", rerun_file=str(tmp_path))
    )
    with pytest.raises(ConfigError) as err:
        daemon_sinks(bad_rrd, None)
    assert err.value.key == "telemetry.rerun_file" and "directory" in err.value.message


def test_eval_of_an_unflyable_scenario_fails_before_any_trial(tmp_path: Path) -> None:
    pytest.importorskip("pybullet")
    (tmp_path / "far.yaml").write_text("object_position_m: [20, 0, -0.15]\n")
    p, dt = run("rt", "eval", "--scenarios", str(tmp_path / "far.yaml"), "--trials", "20")
    clean_error(p, "far.yaml: object_position_m:", "geofence")
    assert dt < 30
