"""The drone's systemd unit: `systemd-analyze verify` clean, exposure score in the OK band,
and the settings the runtime relies on (notify + watchdog, no auto re-arm, RT, sandbox)."""

from __future__ import annotations

import re
import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

import pytest

from swooper_rt.config import ControlConfig
from swooper_rt.watchdog import watchdog_timeout_s

UNIT = Path(__file__).resolve().parent.parent / "systemd" / "swooper-rt.service"
INSTALLED_BINARY = "/opt/swooper-rt/venv/bin/swooper-rt"
EXPOSURE_LIMIT = 4.0
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed")


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """section -> key -> values in order (systemd keys may repeat)."""
    out: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    section = ""
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out[section][key.strip()].append(value.strip())
    return out


def unit_copy_with_existing_binary(tmp_path: Path) -> Path:
    """The unit with its ExecStart binary replaced by one that exists on this machine."""
    true = shutil.which("true")
    assert true is not None
    path = tmp_path / UNIT.name
    path.write_text(UNIT.read_text().replace(INSTALLED_BINARY, true))
    return path


def seconds(value: str) -> float:
    m = re.fullmatch(r"(\d+(?:\.\d+)?)(ms|s|min)?", value)
    assert m, value
    scale = {"ms": 1e-3, "s": 1.0, "min": 60.0, None: 1.0}[m.group(2)]
    return float(m.group(1)) * scale


@pytest.fixture(scope="module")
def unit() -> dict[str, dict[str, list[str]]]:
    return parse_unit(UNIT.read_text())


@needs_analyze
def test_systemd_analyze_verify_is_clean(tmp_path):
    copy = unit_copy_with_existing_binary(tmp_path)
    result = subprocess.run(
        [ANALYZE, "verify", str(copy)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert UNIT.name not in result.stderr, result.stderr


@needs_analyze
def test_security_exposure_is_in_the_ok_band(tmp_path):
    copy = unit_copy_with_existing_binary(tmp_path)
    result = subprocess.run(
        [ANALYZE, "security", "--offline=true", "--no-pager", str(copy)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    if "--offline" in result.stderr and "unrecognized" in result.stderr:
        pytest.skip("systemd-analyze too old for --offline")
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+) (\w+)", result.stdout)
    assert m, result.stdout + result.stderr
    assert float(m.group(1)) <= EXPOSURE_LIMIT and m.group(2) == "OK"


def test_notify_and_watchdog_fed_by_the_loop(unit):
    service = unit["Service"]
    assert service["Type"] == ["notify"] and service["NotifyAccess"] == ["main"]
    timeout = seconds(service["WatchdogSec"][0])
    env = {"WATCHDOG_USEC": str(round(timeout * 1e6))}
    assert watchdog_timeout_s(env) == pytest.approx(timeout)
    tick_s = 1.0 / ControlConfig().rate_hz
    assert timeout / 4.0 >= 3 * tick_s  # Watchdog.kick sends once per timeout/4: several ticks


def test_restart_policy_cannot_loop_forever(unit):
    service, section = unit["Service"], unit["Unit"]
    assert service["Restart"] == ["on-failure"]
    assert int(section["StartLimitBurst"][0]) <= 5
    assert service["ExecStartPre"][0].endswith(
        "check --deployment --config /etc/swooper-rt/drone.yaml"
    )


def test_dedicated_user_realtime_and_sandbox(unit):
    s = unit["Service"]
    assert s["User"] == ["swooper"] and set(s["SupplementaryGroups"][0].split()) == {
        "dialout",
        "gpio",
    }
    assert s["CPUSchedulingPolicy"] == ["fifo"] and 1 <= int(s["CPUSchedulingPriority"][0]) <= 99
    assert s["CPUAffinity"]
    assert s["CapabilityBoundingSet"] == ["CAP_SYS_NICE"]
    assert s["RestrictAddressFamilies"] == ["AF_UNIX AF_INET AF_INET6"]
    assert s["DevicePolicy"] == ["closed"] and "/dev/serial0 rw" in s["DeviceAllow"]
    # drone.yaml's realtime section: the latency device and an unlimited memory lock
    assert "/dev/cpu_dma_latency rw" in s["DeviceAllow"] and s["LimitMEMLOCK"] == ["infinity"]
    for key in ("ProtectSystem", "ProtectHome", "PrivateTmp", "NoNewPrivileges"):
        assert s[key] and s[key][0] in ("strict", "yes"), key


def test_udev_rule_gives_the_latency_device_to_the_daemon_group(unit):
    rule = (UNIT.parent / "60-swooper-rt.rules").read_text()
    lines = [x for x in rule.splitlines() if x.strip() and not x.startswith("#")]
    assert lines == ['KERNEL=="cpu_dma_latency", GROUP="swooper", MODE="0660"']
    assert unit["Service"]["Group"] == ["swooper"]


def test_stop_timeout_leaves_room_for_the_landing_and_the_shutdown() -> None:
    """SIGTERM in flight lands first; systemd must not SIGKILL the daemon meanwhile."""
    from swooper_rt.app import SHUTDOWN_STEP_S
    from swooper_rt.config import load_config

    cfg = load_config(UNIT.parent.parent / "config" / "drone.yaml")
    stop_s = float(parse_unit(UNIT.read_text())["Service"]["TimeoutStopSec"][-1])
    shutdown_s = 4 * SHUTDOWN_STEP_S  # tasks, mocap, FC, ground link
    assert stop_s >= cfg.safety.stop_land_timeout_s + shutdown_s + 2.0
