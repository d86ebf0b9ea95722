"""Soak tool (``swooper_rt/soak.py``, ``tools/soak.py``): its measurements and report logic
against synthetic missions, and a one-mission realtime smoke run (no timing assertion)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from swooper_rt.config import load_config
from swooper_rt.hil.scenario import load_scenarios
from swooper_rt.soak import (
    RssSample,
    SoakReport,
    TickTimingSink,
    _vmrss_mb,
    report_text,
    rss_slope_mb_per_h,
    run_soak,
)

ROOT = Path(__file__).resolve().parent.parent
PERIOD = 1 / 30


def tick(period: float, compute: float = 1e-3) -> Any:
    return SimpleNamespace(period_s=period, compute_s=compute)


def test_sink_counts_periods_more_than_5_ms_late_as_deadline_misses() -> None:
    sink = TickTimingSink(PERIOD)
    for p in [math.nan, PERIOD, PERIOD + 0.0049, PERIOD + 0.0051, PERIOD - 0.004, PERIOD + 0.02]:
        sink(tick(p))
    s = sink.summary()
    assert s["ticks"] == 6
    assert s["deadline_misses"] == 2
    assert s["max_late_ms"] == pytest.approx(20.0)
    assert s["max_period_error_ms"] == pytest.approx(20.0)


def test_sink_reports_compute_p99_and_max() -> None:
    sink = TickTimingSink(PERIOD)
    for k in range(100):
        sink(tick(PERIOD, compute=1e-4 * (k + 1)))
    s = sink.summary()
    assert s["compute_us_max"] == pytest.approx(1e4)
    assert 9800 < s["compute_us_p99"] < 1e4
    assert s["deadline_misses"] == 0


def test_rss_slope_is_fitted_in_mb_per_hour_after_the_warm_up() -> None:
    samples = [RssSample(0.0, 40.0, -1, "start"), RssSample(10.0, 90.0, 0, "end")]  # warm-up
    for k in range(1, 30):
        samples.append(RssSample(5.0 + 60.0 * k, 120.0 + k, k, "during"))  # twin loaded
        samples.append(RssSample(10.0 + 60.0 * k, 90.0 + 2.0 * k / 60.0, k, "end"))
    assert rss_slope_mb_per_h(samples, after_s=10.0) == pytest.approx(2.0, rel=1e-6)
    assert rss_slope_mb_per_h(samples, after_s=10.0, when="during") == pytest.approx(60.0)
    report = SoakReport(60, 0.0, rss=samples, warmup_end_s=10.0)
    assert report.totals()["rss_slope_mb_per_h"] == pytest.approx(60.0)
    assert report.totals()["rss_end_slope_mb_per_h"] == pytest.approx(2.0, rel=1e-6)
    assert report.totals()["rss_ok"] is False
    assert rss_slope_mb_per_h(samples[:5], after_s=10.0) is None


def test_vmrss_is_read_from_proc_status_text() -> None:
    text = "Name:\tpython\nVmPeak:\t  9999 kB\nVmRSS:\t   51200 kB\nThreads: 3\n"
    assert _vmrss_mb(text) == pytest.approx(51200 * 1024 / 1e6)
    assert math.isnan(_vmrss_mb("Name: x\n"))


@dataclass
class FakeMission:
    """Stands in for run_mission: drives the sink with given periods, or raises."""

    periods: list[float]
    fail_on: set[int] = field(default_factory=set)
    calls: list[dict] = field(default_factory=list)

    def __call__(self, cfg, scenario, seed, controller, policy_file, realtime, sinks) -> Any:
        self.calls.append({"seed": seed, "scenario": scenario.name, "realtime": realtime})
        if seed in self.fail_on:
            raise RuntimeError("twin exploded")
        for p in self.periods:
            for s in sinks:
                s(tick(p))
        return SimpleNamespace(
            success=True, reason="ok", mission_time_s=len(self.periods) * PERIOD, timing={}
        )


@pytest.fixture(scope="module")
def cfg_and_scenarios():
    return load_config(ROOT / "config" / "hil.yaml"), load_scenarios(
        ROOT / "config" / "scenarios" / "table1.yaml"
    )


def test_soak_cycles_scenarios_and_seeds_and_writes_the_report_after_each_mission(
    cfg_and_scenarios, tmp_path: Path
) -> None:
    cfg, scenarios = cfg_and_scenarios
    out = tmp_path / "soak.json"
    fake = FakeMission([math.nan] + [PERIOD] * 20 + [PERIOD + 0.01])
    seen_on_disk: list[int] = []

    def on_mission(rec) -> None:
        seen_on_disk.append(len(json.loads(out.read_text())["missions"]))

    report = run_soak(
        cfg, scenarios, minutes=10, seed0=7, max_missions=7, out=out, on_mission=on_mission,
        mission_fn=fake,
    )  # fmt: skip
    assert seen_on_disk == [1, 2, 3, 4, 5, 6, 7], "partial report readable after every mission"
    assert [c["seed"] for c in fake.calls] == list(range(7, 14))
    assert [c["scenario"] for c in fake.calls][:6] == [s.name for s in scenarios] + [
        scenarios[0].name
    ]
    assert all(c["realtime"] for c in fake.calls)
    data = json.loads(out.read_text())
    assert data["complete"] is True
    t = data["totals"]
    assert t["missions"] == 7 and t["deadline_misses"] == 7
    assert t["deadline_ok"] is False and t["verdict"] == "FAIL"
    assert report.warmup_end_s is not None
    assert "deadline misses (> 5 ms late): 7" in report_text(report)


def test_a_mission_that_raises_is_recorded_and_the_soak_goes_on(
    cfg_and_scenarios, tmp_path: Path
) -> None:
    cfg, scenarios = cfg_and_scenarios
    fake = FakeMission([PERIOD] * 5, fail_on={1})
    report = run_soak(cfg, scenarios, minutes=10, max_missions=3, mission_fn=fake)
    assert [m.error is not None for m in report.missions] == [False, True, False]
    assert "RuntimeError: twin exploded" in (report.missions[1].error or "")
    assert report.totals()["errors"] == 1 and report.totals()["verdict"] == "FAIL"
    assert "ERROR RuntimeError: twin exploded" in report_text(report)


def test_zero_minutes_flies_nothing(cfg_and_scenarios) -> None:
    cfg, scenarios = cfg_and_scenarios
    fake = FakeMission([PERIOD])
    report = run_soak(cfg, scenarios, minutes=0, mission_fn=fake)
    assert fake.calls == [] and report.missions == [] and report.complete


REPORT_KEYS = {"minutes_requested", "elapsed_s", "complete", "missions", "rss", "totals", "machine"}
MISSION_KEYS = {
    "scenario", "seed", "success", "ticks", "deadline_misses", "max_period_error_ms",
    "compute_us_p99", "rss_mb_end", "error",
}  # fmt: skip
TOTAL_KEYS = {"deadline_misses", "max_late_ms", "rss_slope_mb_per_h", "verdict", "errors"}


def test_tool_flies_one_realtime_mission_and_reports(tmp_path: Path) -> None:
    out = tmp_path / "soak.json"
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "soak.py"), "--minutes", "5", "--max-missions", "1",
         "--json", "--out", str(out)],
        cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
        text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode in (0, 1), r.stderr
    printed = json.loads(r.stdout)
    assert printed == json.loads(out.read_text())
    assert set(printed) >= REPORT_KEYS
    assert len(printed["missions"]) == 1
    m = printed["missions"][0]
    assert set(m) >= MISSION_KEYS
    assert m["error"] is None and m["ticks"] > 100 and m["scenario"] == "table1_a"
    assert set(printed["totals"]) >= TOTAL_KEYS
    assert len(printed["rss"]) >= 2 and all(s["rss_mb"] > 10 for s in printed["rss"])
    assert "verdict:" in r.stderr


def test_tool_refuses_an_unknown_scenario_set_with_exit_2(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "soak.py"), "--minutes", "1", "--scenarios",
         "no_such_set"],
        cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2
    assert "no_such_set" in r.stderr and "Traceback" not in r.stderr


def test_tool_re_reads_a_partial_report_written_by_an_older_soak(tmp_path: Path) -> None:
    old = {
        "minutes_requested": 60, "started_unix": 0.0, "elapsed_s": 200.0, "complete": False,
        "warmup_end_s": 15.0, "machine": {"cpus": 2},
        "missions": [
            {"index": k, "scenario": "table1_a", "seed": k, "success": True, "reason": "ok",
             "wall_s": 15.0, "mission_s": 14.0, "ticks": 420, "deadline_misses": k,
             "max_period_error_ms": 6.0, "max_late_ms": 6.0, "period_jitter_ms_p99": 2.0,
             "compute_us_p99": 900.0, "compute_us_max": 2000.0, "loop_missed_deadlines": 0,
             "step_errors": 0, "rss_mb_end": 66.0 + k, "error": None}
            for k in range(6)
        ],
        "rss": [{"t_s": 0.0, "rss_mb": 40.0, "mission": -1}]
        + [
            s
            for k in range(6)
            for s in (
                {"t_s": 15.0 * k + 10.0, "rss_mb": 90.0, "mission": k},
                {"t_s": 15.0 * k + 15.0, "rss_mb": 66.0 + k, "mission": k},
            )
        ],
    }  # fmt: skip
    f = tmp_path / "old.json"
    f.write_text(json.dumps(old))
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "soak.py"), "--report", str(f), "--json"],
        env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 1, r.stderr
    t = json.loads(r.stdout)["totals"]
    assert t["missions"] == 6 and t["deadline_misses"] == 15
    assert t["rss_mb_end_first"] == 66.0 and t["rss_mb_end_last"] == 71.0
    assert t["rss_end_slope_mb_per_h"] == pytest.approx(1.0 / 15.0 * 3600.0)
    assert t["rss_slope_mb_per_h"] == pytest.approx(0.0, abs=1e-9)
