"""Soak test: realtime HIL missions back to back for a given duration (docs/soak.md).

Each mission is one :func:`~swooper_rt.hil.runner.run_mission` on the wall clock,
cycling through a scenario set with a new seed each time. A sink on the control
loop measures every tick period (seconds between tick starts on the runtime
clock) and compute time; the process RSS is sampled during and after each
mission. Targets: no tick period more than ``miss_threshold_s`` (5 ms) above the
nominal 1/rate, and RSS growth below ``rss_target_mb_per_h`` (5 MB/hour) fitted
to the RSS sampled during missions (every 300 ticks, twin loaded: the same state
every time), from the end of the first mission on (the warm-up: imports, pybullet,
caches). The RSS after each mission (twin closed, garbage collected) is recorded and
fitted too, but it is bimodal: glibc returns the twin's ~25 MB to the system after
some missions and keeps it after others, so its fit measures allocator steps, not a
leak; mixing both kinds of sample would fit the sampling pattern. Each mission also
records the 1-minute load average, the process CPU time and its involuntary context
switches, so that a late tick can be told apart from a starved process.

The report is rewritten (atomically) after every mission, so a run that is
stopped early leaves a readable partial report.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt.config import Config
from swooper_rt.control.core import TickResult
from swooper_rt.hil.scenario import Scenario

MISS_THRESHOLD_S = 0.005
RSS_TARGET_MB_PER_H = 5.0
RSS_SAMPLE_EVERY_TICKS = 300


def rss_mb() -> float:
    """Resident set size of this process (MB, 1e6 bytes): psutil, else /proc/self/status."""
    try:
        import psutil

        return psutil.Process().memory_info().rss / 1e6
    except ImportError:
        return _vmrss_mb(Path("/proc/self/status").read_text())


def _vmrss_mb(status_text: str) -> float:
    """VmRSS of a /proc/<pid>/status text (MB); NaN if absent."""
    for line in status_text.splitlines():
        if line.startswith("VmRSS:"):
            return float(line.split()[1]) * 1024 / 1e6
    return math.nan


@dataclass
class RssSample:
    t_s: float
    """Seconds since the soak started (wall)."""
    rss_mb: float
    mission: int
    """Index of the mission running (or just finished) when sampled."""
    when: str = "during"
    """``start`` (before the first mission), ``during`` a mission, or at its ``end``."""


@dataclass
class TickTimingSink:
    """Loop sink: collects tick periods and compute times of one mission; samples RSS."""

    period_s: float
    miss_threshold_s: float = MISS_THRESHOLD_S
    on_rss: Callable[[], None] | None = None
    periods: list[float] = field(default_factory=list)
    compute: list[float] = field(default_factory=list)
    ticks: int = 0

    def __call__(self, r: TickResult) -> None:
        self.ticks += 1
        if math.isfinite(r.period_s):
            self.periods.append(r.period_s)
        if math.isfinite(r.compute_s):
            self.compute.append(r.compute_s)
        if self.on_rss is not None and self.ticks % RSS_SAMPLE_EVERY_TICKS == 0:
            self.on_rss()

    def summary(self) -> dict[str, Any]:
        """Deadline misses (period > nominal + threshold), period error and compute figures."""
        p = np.asarray(self.periods)
        c = np.asarray(self.compute)
        err = p - self.period_s
        return {
            "ticks": self.ticks,
            "deadline_misses": int(np.count_nonzero(err > self.miss_threshold_s)),
            "max_period_error_ms": float(np.max(np.abs(err)) * 1e3) if p.size else None,
            "max_late_ms": float(max(0.0, float(np.max(err))) * 1e3) if p.size else None,
            "period_jitter_ms_p99": float(np.percentile(np.abs(err), 99) * 1e3) if p.size else None,
            "compute_us_p99": float(np.percentile(c, 99) * 1e6) if c.size else None,
            "compute_us_max": float(np.max(c) * 1e6) if c.size else None,
        }


@dataclass
class MissionRecord:
    index: int
    scenario: str
    seed: int
    success: bool
    reason: str
    wall_s: float
    mission_s: float
    ticks: int
    deadline_misses: int
    max_period_error_ms: float | None
    max_late_ms: float | None
    period_jitter_ms_p99: float | None
    compute_us_p99: float | None
    compute_us_max: float | None
    loop_missed_deadlines: int
    step_errors: int
    rss_mb_end: float
    error: str | None = None
    rss_mb_peak: float | None = None
    """Largest RSS sampled during the mission (twin loaded)."""
    loadavg_1m: float | None = None
    """System 1-minute load average at the end of the mission."""
    cpu_s: float | None = None
    """CPU time (user + system) this process used during the mission."""
    ctx_involuntary: int | None = None
    """Involuntary context switches of this process during the mission (psutil)."""


def rss_slope_mb_per_h(
    samples: Sequence[RssSample], after_s: float, when: str = "end"
) -> float | None:
    """Least-squares slope of RSS over wall time (MB/h) of the ``when`` samples taken at or
    after ``after_s``. None when fewer than 3 samples or less than 60 s of them remain.
    """
    pts = [
        (s.t_s, s.rss_mb)
        for s in samples
        if s.t_s >= after_s and s.when == when and math.isfinite(s.rss_mb)
    ]
    if len(pts) < 3:
        return None
    t = np.array([p[0] for p in pts])
    m = np.array([p[1] for p in pts])
    if float(t[-1] - t[0]) < 60.0:
        return None
    slope_per_s = float(np.polyfit(t, m, 1)[0])
    return slope_per_s * 3600.0


@dataclass
class SoakReport:
    minutes_requested: float
    started_unix: float
    elapsed_s: float = 0.0
    complete: bool = False
    missions: list[MissionRecord] = field(default_factory=list)
    rss: list[RssSample] = field(default_factory=list)
    warmup_end_s: float | None = None
    miss_threshold_ms: float = MISS_THRESHOLD_S * 1e3
    rss_target_mb_per_h: float = RSS_TARGET_MB_PER_H
    machine: dict[str, Any] = field(default_factory=dict)

    def totals(self) -> dict[str, Any]:
        """Figures over all missions and the verdict against the targets."""
        ms = self.missions
        errs = [m.max_late_ms for m in ms if m.max_late_ms is not None]
        perr = [m.max_period_error_ms for m in ms if m.max_period_error_ms is not None]
        cp99 = [m.compute_us_p99 for m in ms if m.compute_us_p99 is not None]
        after = self.warmup_end_s
        slope = rss_slope_mb_per_h(self.rss, after, "during") if after is not None else None
        slope_end = rss_slope_mb_per_h(self.rss, after, "end") if after is not None else None
        ends = [s.rss_mb for s in self.rss if s.when == "end"]
        misses = sum(m.deadline_misses for m in ms)
        errors = sum(1 for m in ms if m.error is not None)
        step_errors = sum(m.step_errors for m in ms)
        rss_vals = [s.rss_mb for s in self.rss]
        deadline_ok = misses == 0
        rss_ok = slope is not None and slope < self.rss_target_mb_per_h
        return {
            "missions": len(ms),
            "successes": sum(1 for m in ms if m.success),
            "ticks": sum(m.ticks for m in ms),
            "deadline_misses": misses,
            "max_late_ms": max(errs) if errs else None,
            "max_period_error_ms": max(perr) if perr else None,
            "compute_us_p99_max": max(cp99) if cp99 else None,
            "errors": errors,
            "step_errors": step_errors,
            "rss_mb_first": rss_vals[0] if rss_vals else None,
            "rss_mb_last": rss_vals[-1] if rss_vals else None,
            "rss_mb_max": max(rss_vals) if rss_vals else None,
            "rss_slope_mb_per_h": slope,
            "rss_end_slope_mb_per_h": slope_end,
            "rss_mb_end_first": ends[0] if ends else None,
            "rss_mb_end_last": ends[-1] if ends else None,
            "loadavg_1m_max": max(
                (m.loadavg_1m for m in ms if m.loadavg_1m is not None), default=None
            ),
            "deadline_ok": deadline_ok,
            "rss_ok": rss_ok,
            "errors_ok": errors == 0 and step_errors == 0,
            "verdict": "PASS"
            if deadline_ok and rss_ok and errors == 0 and step_errors == 0
            else "FAIL",
        }

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["totals"] = self.totals()
        return _finite(d)


def _finite(x: Any) -> Any:
    """The same structure with non-finite floats as None (strict JSON)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_report(report: SoakReport, path: Path) -> None:
    """Write the report JSON atomically (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(report.to_json(), indent=1))
    os.replace(tmp, path)


def machine_info() -> dict[str, Any]:
    """Where the soak ran: CPU count, platform, load average at start."""
    import platform

    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
    }
    with contextlib.suppress(OSError):
        info["loadavg_start"] = list(os.getloadavg())
    return info


MissionFn = Callable[..., Any]


def run_soak(
    cfg: Config,
    scenarios: Sequence[Scenario],
    minutes: float,
    *,
    seed0: int = 0,
    controller: str | None = None,
    policy_file: str | None = None,
    max_missions: int | None = None,
    out: Path | None = None,
    on_mission: Callable[[MissionRecord], None] | None = None,
    mission_fn: MissionFn | None = None,
) -> SoakReport:
    """Fly realtime HIL missions back to back until ``minutes`` have passed.

    A mission is started only while time remains (the last one may run past the
    end). ``max_missions`` caps the count (CI). ``mission_fn`` replaces
    :func:`~swooper_rt.hil.runner.run_mission` (same signature). An exception from a
    mission is recorded in its record and the soak goes on.
    """
    if not scenarios:
        raise ValueError("soak needs at least one scenario")
    if mission_fn is None:
        from swooper_rt.hil.runner import run_mission

        mission_fn = run_mission
    period = 1.0 / cfg.control.rate_hz
    wall0 = time.monotonic()
    report = SoakReport(minutes_requested=minutes, started_unix=time.time(), machine=machine_info())
    index = 0

    def sample(mission: int, when: str = "during") -> None:
        report.rss.append(RssSample(round(time.monotonic() - wall0, 3), rss_mb(), mission, when))

    sample(-1, "start")
    while time.monotonic() - wall0 < minutes * 60.0:
        if max_missions is not None and index >= max_missions:
            break
        scenario = scenarios[index % len(scenarios)]
        seed = seed0 + index
        rec = _fly_one(
            mission_fn, cfg, scenario, seed, controller, policy_file, period, index, sample
        )
        gc.collect()
        sample(index, "end")
        rec.rss_mb_end = report.rss[-1].rss_mb
        during = [s.rss_mb for s in report.rss if s.mission == index and s.when == "during"]
        rec.rss_mb_peak = max(during, default=None)
        report.missions.append(rec)
        if index == 0:
            report.warmup_end_s = report.rss[-1].t_s
        report.elapsed_s = round(time.monotonic() - wall0, 3)
        if out is not None:
            write_report(report, out)
        if on_mission is not None:
            on_mission(rec)
        index += 1
    report.elapsed_s = round(time.monotonic() - wall0, 3)
    report.complete = True
    if out is not None:
        write_report(report, out)
    return report


def _fly_one(
    mission_fn: MissionFn,
    cfg: Config,
    scenario: Scenario,
    seed: int,
    controller: str | None,
    policy_file: str | None,
    period: float,
    index: int,
    sample: Callable[[int], None],
) -> MissionRecord:
    sink = TickTimingSink(period, on_rss=lambda: sample(index))
    t0 = time.monotonic()
    cpu0, ctx0 = time.process_time(), _involuntary_switches()
    error: str | None = None
    result = None
    try:
        result = mission_fn(
            cfg, scenario, seed, controller, policy_file, realtime=True, sinks=[sink]
        )
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=8)}"
    s = sink.summary()
    timing = getattr(result, "timing", {}) or {}
    return MissionRecord(
        index=index,
        scenario=scenario.name,
        seed=seed,
        success=bool(getattr(result, "success", False)),
        reason=str(getattr(result, "reason", "exception" if error else "")),
        wall_s=round(time.monotonic() - t0, 3),
        mission_s=float(getattr(result, "mission_time_s", 0.0)),
        ticks=s["ticks"],
        deadline_misses=s["deadline_misses"],
        max_period_error_ms=s["max_period_error_ms"],
        max_late_ms=s["max_late_ms"],
        period_jitter_ms_p99=s["period_jitter_ms_p99"],
        compute_us_p99=s["compute_us_p99"],
        compute_us_max=s["compute_us_max"],
        loop_missed_deadlines=int(timing.get("missed_deadlines", 0)),
        step_errors=int(timing.get("step_errors", 0)),
        rss_mb_end=math.nan,
        error=error,
        loadavg_1m=_loadavg_1m(),
        cpu_s=round(time.process_time() - cpu0, 3),
        ctx_involuntary=_delta(ctx0, _involuntary_switches()),
    )


def _loadavg_1m() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def _involuntary_switches() -> int | None:
    try:
        import psutil

        return int(psutil.Process().num_ctx_switches().involuntary)
    except (ImportError, AttributeError):
        return None


def _delta(a: int | None, b: int | None) -> int | None:
    return b - a if a is not None and b is not None else None


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def mission_row(m: MissionRecord) -> str:
    """One line of the soak table."""
    return (
        f"{m.index:4d} {m.scenario:<10} {m.seed:5d} {'ok' if m.success else 'FAIL':<4} "
        f"{m.wall_s:7.1f} {m.ticks:6d} {m.deadline_misses:5d} "
        f"{_fmt(m.max_late_ms, '7.2f')} {_fmt(m.period_jitter_ms_p99, '7.2f')} "
        f"{_fmt(m.compute_us_p99, '8.0f')} {_fmt(m.rss_mb_end, '8.1f')} "
        f"{_fmt(m.rss_mb_peak, '7.1f')} {_fmt(m.loadavg_1m, '5.2f')} {_fmt(m.cpu_s, '6.2f')}"
        + (f"  ERROR {m.error.splitlines()[0]}" if m.error else "")
    )


TABLE_HEADER = (
    "   # scenario    seed res   wall_s  ticks  miss late_ms jit_p99 cmp_p99us  rss_end"
    "    peak  load  cpu_s"
)


def report_text(report: SoakReport) -> str:
    """The table of missions and the verdict."""
    t = report.totals()
    lines = [TABLE_HEADER, *(mission_row(m) for m in report.missions)]
    lines += [
        "",
        f"soak {report.elapsed_s / 60:.1f} min, {t['missions']} missions "
        f"({t['successes']} successful), {t['ticks']} ticks",
        f"deadline misses (> {report.miss_threshold_ms:.0f} ms late): {t['deadline_misses']}"
        f"  max late {_fmt(t['max_late_ms'], '.2f')} ms"
        f"  max |period error| {_fmt(t['max_period_error_ms'], '.2f')} ms"
        f"  -> {'ok' if t['deadline_ok'] else 'MISSED'}",
        f"RSS after missions {_fmt(t['rss_mb_end_first'], '.1f')} -> "
        f"{_fmt(t['rss_mb_end_last'], '.1f')} MB (max during {_fmt(t['rss_mb_max'], '.1f')}),"
        f" growth after warm-up {_fmt(t['rss_slope_mb_per_h'], '.2f')} MB/h during missions"
        f" (after missions {_fmt(t['rss_end_slope_mb_per_h'], '.2f')}, allocator steps;"
        f" target < {report.rss_target_mb_per_h:g})"
        f"  -> {'ok' if t['rss_ok'] else 'MISSED or too short to fit'}",
        f"load average (1 min) up to {_fmt(t['loadavg_1m_max'], '.2f')}"
        f" on {report.machine.get('cpus', '?')} CPUs",
        f"errors: {t['errors']} missions raised, {t['step_errors']} step errors",
        f"verdict: {t['verdict']}",
    ]
    return "\n".join(lines)


def report_from_json(d: dict[str, Any]) -> SoakReport:
    """A report read back from its JSON (also a partial one, or one written before the
    ``when`` field existed: then the last sample of each mission is its end sample)."""
    fields = set(MissionRecord.__dataclass_fields__)
    missions = [MissionRecord(**{k: v for k, v in m.items() if k in fields}) for m in d["missions"]]
    for m in missions:
        m.rss_mb_end = math.nan if m.rss_mb_end is None else m.rss_mb_end
    raw = d.get("rss", [])
    last_of = {s["mission"]: i for i, s in enumerate(raw)}
    rss = []
    for i, s in enumerate(raw):
        when = s.get("when") or (
            "start" if s["mission"] < 0 else "end" if last_of[s["mission"]] == i else "during"
        )
        mb = math.nan if s["rss_mb"] is None else s["rss_mb"]
        rss.append(RssSample(s["t_s"], mb, s["mission"], when))
    return SoakReport(
        minutes_requested=d["minutes_requested"],
        started_unix=d["started_unix"],
        elapsed_s=d.get("elapsed_s", 0.0),
        complete=d.get("complete", False),
        missions=missions,
        rss=rss,
        warmup_end_s=d.get("warmup_end_s"),
        machine=d.get("machine", {}),
    )
