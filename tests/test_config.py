"""Config loading: shipped files load; every error names file, key path and expectation."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from swooper_rt.config import Config, ConfigError, load_config


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", ["drone.yaml", "hil.yaml"])
def test_shipped_configs_load(config_dir: Path, name: str) -> None:
    cfg = load_config(config_dir / name)
    assert isinstance(cfg, Config)
    assert cfg.control.rate_hz == 30.0
    assert cfg.source.endswith(name)


def test_hil_overrides_base(config_dir: Path) -> None:
    drone = load_config(config_dir / "drone.yaml")
    hil = load_config(config_dir / "hil.yaml")
    assert drone.drivers.fc.kind == "msp" and hil.drivers.fc.kind == "plant"
    # inherited untouched from the base
    assert hil.mission.d_dist_m == drone.mission.d_dist_m
    assert hil.safety.geofence.max == drone.safety.geofence.max


def test_wrong_type_names_file_and_key(tmp_path: Path) -> None:
    p = write(tmp_path, "hil.yaml", "safety:\n  geofence:\n    max: [1, 2, high]\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert str(exc.value) == "hil.yaml: safety.geofence.max[2]: expected a number, got 'high'"


def test_unknown_key_is_an_error(tmp_path: Path) -> None:
    p = write(tmp_path, "x.yaml", "mission:\n  hover_hieght_m: 1.0\n")
    with pytest.raises(ConfigError, match=r"x.yaml: mission.hover_hieght_m: unknown key"):
        load_config(p)


def test_invalid_yaml(tmp_path: Path) -> None:
    p = write(tmp_path, "x.yaml", "control: [1, 2\n")
    with pytest.raises(ConfigError, match=r"x.yaml: invalid YAML at line"):
        load_config(p)


def test_range_and_enum(tmp_path: Path) -> None:
    p = write(tmp_path, "x.yaml", "control:\n  rate_hz: 0\n")
    with pytest.raises(ConfigError, match=r"control.rate_hz: expected a value in \[1.0, 500.0\]"):
        load_config(p)
    p = write(tmp_path, "y.yaml", "drivers:\n  fc:\n    kind: usb\n")
    with pytest.raises(
        ConfigError, match=r"drivers.fc.kind: unknown kind 'usb' \(kinds: msp, plant\)"
    ):
        load_config(p)


def test_the_throttle_estimator_needs_a_memory(tmp_path: Path) -> None:
    """rho = exp(-dt / forgetting_time_s): a zero time constant is refused, not divided by."""
    p = write(tmp_path, "x.yaml", "ote:\n  forgetting_time_s: 0\n")
    with pytest.raises(ConfigError, match=r"ote.forgetting_time_s: expected a value in \[0.01,"):
        load_config(p)


def test_bool_is_not_a_number(tmp_path: Path) -> None:
    p = write(tmp_path, "x.yaml", "mission:\n  d_dist_m: true\n")
    with pytest.raises(ConfigError, match="expected a number, got true"):
        load_config(p)


def test_error_in_base_names_the_base(tmp_path: Path) -> None:
    write(tmp_path, "base.yaml", "ote:\n  hover_throttle: lots\n")
    p = write(tmp_path, "top.yaml", "base: base.yaml\ncontrol:\n  rate_hz: 30\n")
    with pytest.raises(ConfigError, match=r"^base.yaml: ote.hover_throttle"):
        load_config(p)


def test_cross_checks(tmp_path: Path) -> None:
    p = write(tmp_path, "x.yaml", "safety:\n  geofence:\n    min: [0, 0, 0]\n    max: [1, 1, 0]\n")
    with pytest.raises(ConfigError, match=r"safety.geofence.min\[2\]: must be below"):
        load_config(p)
    p = write(tmp_path, "y.yaml", "drivers:\n  fc:\n    channel_map: AETX\n")
    with pytest.raises(ConfigError, match="permutation"):
        load_config(p)


def test_missing_file_and_circular_base(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.yaml: file not found"):
        load_config(tmp_path / "nope.yaml")
    write(tmp_path, "a.yaml", "base: b.yaml\n")
    write(tmp_path, "b.yaml", "base: a.yaml\n")
    with pytest.raises(ConfigError, match="circular"):
        load_config(tmp_path / "a.yaml")


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "swooper_rt.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parent.parent,
    )


def test_check_passes_on_shipped_hil_config(config_dir: Path) -> None:
    r = run_cli("check", "--config", str(config_dir / "hil.yaml"))
    assert r.returncode == 0, r.stderr
    assert "config ok" in r.stdout


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("safety:\n  max_tilt_deg: steep\n", "bad.yaml: safety.max_tilt_deg: expected a number"),
        ("safty:\n  max_tilt_deg: 30\n", "bad.yaml: safty: unknown key"),
        ("safety: [\n", "bad.yaml: invalid YAML"),
    ],
)
def test_check_fails_with_exit_2(tmp_path: Path, text: str, expected: str) -> None:
    p = write(tmp_path, "bad.yaml", text)
    r = run_cli("check", "--config", str(p))
    assert r.returncode == 2
    assert expected in r.stderr
    assert "Traceback" not in r.stderr


def test_check_deployment_validates_ground_keys(tmp_path: Path, config_dir: Path) -> None:
    """--deployment refuses a non-loopback ground bind whose key files are missing."""
    p = write(
        tmp_path,
        "d.yaml",
        f"base: {config_dir / 'hil.yaml'}\n"
        "ground:\n  enabled: true\n  command_bind: tcp://0.0.0.0:5570\n"
        "  server_secret_key: missing.key_secret\n  authorized_keys: [missing.key]\n",
    )
    plain = run_cli("check", "--config", str(p))
    assert plain.returncode == 0, plain.stderr
    assert "keys not checked" in plain.stdout
    deploy = run_cli("check", "--deployment", "--config", str(p))
    assert deploy.returncode == 2
    assert "d.yaml: ground." in deploy.stderr


def test_check_passes_on_shipped_drone_config_and_bundled_policy(config_dir: Path) -> None:
    r = run_cli("check", "--config", str(config_dir / "drone.yaml"))
    assert r.returncode == 0, r.stderr
    from swooper_rt.control.policy import bundled_policy_path, load_policy

    pol = load_policy(bundled_policy_path())  # the shipped policy loads and self-tests
    assert pol.manifest["provenance"]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("deadband_us: 33", r"rates.deadband_us: expected a value in \[0, 32\]"),
        ("yaw_deadband_us: 101", r"rates.yaw_deadband_us: expected a value in \[0, 100\]"),
        ("min_check_us: 749", r"rates.min_check_us: expected a value in \[750, 2250\]"),
        ("min_check_us: 2251", r"rates.min_check_us: expected a value in \[750, 2250\]"),
        ("min_check_us: 885", r"rates.min_check_us: 885: .* never sees throttle low"),
        ("min_check_us: 750", r"rates.min_check_us: 750: .* never sees throttle low"),
        ("min_check_us: 2000", r"rates.min_check_us: 2000: .* never leaves 0"),
    ],
)
def test_betaflight_ranges_and_unflyable_min_check(
    tmp_path: Path, text: str, expected: str
) -> None:
    p = write(tmp_path, "x.yaml", f"rates:\n  {text}\n")
    with pytest.raises(ConfigError, match=expected):
        load_config(p)


@pytest.mark.parametrize(
    "text",
    [
        "deadband_us: 32",
        "yaw_deadband_us: 100",
        "min_check_us: 886",
        "min_check_us: 999",
        "min_check_us: 1999",
    ],
)
def test_what_passes_the_config_builds_the_rc_encoder(tmp_path: Path, text: str) -> None:
    from swooper_rt.betaflight.rc import RcEncoder

    cfg = load_config(write(tmp_path, "x.yaml", f"rates:\n  {text}\n"))
    frame = RcEncoder(cfg.rates, cfg.drivers.fc).encode(0.0, [0.0, 0.0, 0.0], armed=False)
    assert len(frame) == cfg.drivers.fc.n_channels


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("rates_type: QUICK\n  rc_rate: [0, 7, 7]", r"rates.rc_rate\[0\]: roll .* -1998 deg/s"),
        ("rates_type: KISS\n  rc_rate: [7, 0, 7]", r"rates.rc_rate\[1\]: pitch .* 0 deg/s"),
        ("super_rate: [201, 67, 67]", r"rates.super_rate\[0\]: 201 .* ACTUAL limit 200"),
        ("rates_type: KISS\n  super_rate: [67, 100, 67]", r"rates.super_rate\[1\]: .* 99"),
    ],
)
def test_rate_profiles_the_fc_would_not_fly_are_refused(
    tmp_path: Path, text: str, expected: str
) -> None:
    with pytest.raises(ConfigError, match=expected):
        load_config(write(tmp_path, "x.yaml", f"rates:\n  {text}\n"))


def test_actual_rates_with_rc_rate_zero_are_flown(tmp_path: Path) -> None:
    """ACTUAL keeps its stick movement term at rc_rate 0 (0 deg/s at centre)."""
    cfg = load_config(write(tmp_path, "x.yaml", "rates:\n  rc_rate: [0, 0, 0]\n"))
    assert cfg.rates.rc_rate == (0, 0, 0)
