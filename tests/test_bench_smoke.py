"""tools/bench.py --quick --json: one JSON object with every key docs/performance.md reports."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

KEYS = (
    "policy_us_median", "policy_bundled_us_median", "sb3_predict_us_median", "torch_us_median",
    "tick_us_p99",
    "tick_to_wire_us_p99", "period_jitter_ms_p99", "cpu_percent", "rss_mb", "hil_rtf",
    "tick_policy_us_p99", "tick_stages_us",
    "tick_us_per_tick_median_p99", "machine_floor_us_p99", "tick_paced_us_p99",
    "machine_gaps_per_s_over_20us", "machine_gaps_per_s_over_50us", "machine_lost_percent",
    "machine_tick_hit_percent", "daemon_jitter_ms_p99", "daemon_compute_us_p99",
    "wire_daemon_cpu_percent", "wire_compute_us_p99",
)  # fmt: skip


@pytest.mark.hil
@pytest.mark.slow
def test_bench_quick_json_keys() -> None:
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run(
        [sys.executable, str(root / "tools" / "bench.py"), "--quick", "--json"],
        capture_output=True, text=True, timeout=300, cwd=root, check=True,
    )  # fmt: skip
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1
    d = json.loads(lines[0])
    for k in KEYS:
        assert k in d, k
    for k in ("policy_us_median", "tick_us_p99", "tick_to_wire_us_p99", "rss_mb", "hil_rtf"):
        assert isinstance(d[k], float) and math.isfinite(d[k]) and d[k] > 0, k
    assert d["tick_to_wire_bench"]["bytes_on_wire"] > 0
    assert 0.0 <= d["machine_lost_percent"] < 100.0
    assert d["machine_gaps_per_s_over_20us"] >= d["machine_gaps_per_s_over_50us"] >= 0.0
    stages = d["tick_stages_us"]
    assert len(stages) == 12 and all(math.isfinite(v) for v in stages.values())
    assert stages["estimator: samples in (gates, Kalman)"] > 0
    timed = sum(v for k, v in stages.items() if k != "whole step (timed stages)")
    assert timed == pytest.approx(stages["whole step (timed stages)"], rel=1e-9)
    assert d["msp_bench"]["parsed_frames"] > 0
    if d["sb3_predict_us_median"] is not None:
        assert d["policy_bench"]["max_abs_diff_vs_sb3"] < 1e-5  # same weights, same answer
