"""`swooper-rt --hil --ground`: a realtime HIL daemon flown with `swooper-ctl`."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("pybullet")
pytestmark = pytest.mark.hil

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ctl(endpoint: str, *args: str) -> dict:
    r = subprocess.run(
        [sys.executable, "-m", "swooper_rt.ground.ctl", "--endpoint", endpoint, "--json",
         "--timeout", "5", *args],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    assert r.returncode in (0, 1), r.stderr
    return json.loads(r.stdout)


def test_operator_flies_the_hil_twin_with_swooper_ctl(tmp_path: Path, config_dir: Path) -> None:
    cmd_ep = f"tcp://127.0.0.1:{free_port()}"
    status_ep = f"tcp://127.0.0.1:{free_port()}"
    cfg = tmp_path / "hil_ground.yaml"
    cfg.write_text(
        f"base: {config_dir / 'hil.yaml'}\n"
        f"ground:\n  command_bind: {cmd_ep}\n  status_bind: {status_ep}\n"
        "hil:\n  max_mission_s: 90\n"  # room for the ctl processes on a loaded host
    )
    daemon = subprocess.Popen(
        [sys.executable, "-m", "swooper_rt.cli", "--config", str(cfg), "--hil", "--ground",
         "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        reply = None
        while time.monotonic() < deadline:
            try:
                reply = ctl(cmd_ep, "status")
                break
            except (json.JSONDecodeError, AssertionError):
                time.sleep(0.5)
        assert reply is not None, "daemon never answered"
        assert not ctl(cmd_ep, "takeoff")["accepted"]  # not armed yet
        t0 = time.monotonic()
        while not (r := ctl(cmd_ep, "arm"))["accepted"] and time.monotonic() - t0 < 10:
            time.sleep(0.3)  # arming waits for fresh mocap and IMU
        assert r["accepted"], r
        time.sleep(0.8)
        assert ctl(cmd_ep, "takeoff")["accepted"]
        t0 = time.monotonic()
        while ctl(cmd_ep, "status").get("phase") != "HOVER" and time.monotonic() - t0 < 15:
            time.sleep(0.3)
        time.sleep(2.0)  # settle in the hand-over envelope
        assert ctl(cmd_ep, "grasp")["accepted"]
        out, err = daemon.communicate(timeout=60)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.communicate()
    result = json.loads(out)
    assert result["grasped"], (result["reason"], err[-2000:])
    assert result["final_phase"] == "DISARMED"
    assert daemon.returncode in (0, 1)
