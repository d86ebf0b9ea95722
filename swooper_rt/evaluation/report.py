"""Tables (Markdown, CSV) and plots (PNG, matplotlib Agg) of evaluation records.

Records are the flat dicts of :func:`~swooper_rt.evaluation.runner.run_trial`;
summaries those of :func:`~swooper_rt.evaluation.runner.summarize`.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from swooper_rt.evaluation.runner import aggregate, group_by, wilson_interval

CSV_COLUMNS = (
    "label", "scenario", "controller", "index", "seed", "group", "swoop_speed_mps", "object",
    "object_yaw_deg", "success", "grasped", "crashed", "uncontrolled_crash", "end_state",
    "final_phase", "grasp_speed_mps", "grasp_position_error_m", "carried_to_terminal", "landed",
    "max_safety_level", "reason", "mission_time_s", "wall_time_s", "fault", "expected",
    "fault_started", "as_expected", "mass_factor", "thrust_gain_factor", "command_latency_s",
    "mocap_noise_m", "mocap_latency_s",
)  # fmt: skip


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_fmt(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def rate_cell(successes: int, trials: int) -> str:
    """``k/n (p%, 95% CI lo-hi%)``."""
    lo, hi = wilson_interval(successes, trials)
    p = 100.0 * successes / trials if trials else 0.0
    return f"{successes}/{trials} ({p:.0f}%, CI {100 * lo:.0f}-{100 * hi:.0f}%)"


def scenario_table(summary: dict[str, Any]) -> str:
    """Per scenario (and controller, sweep value) success, grasp speed and crashes."""
    rows = []
    for r in summary["per_scenario"]:
        rows.append(
            [
                r["scenario"],
                r["controller"],
                r.get("group", ""),
                rate_cell(r["successes"], r["trials"]),
                r["grasps"],
                r["mean_grasp_speed_mps"],
                r["mean_grasp_speed_all_mps"],
                None if r["mean_grasp_error_m"] is None else 100 * r["mean_grasp_error_m"],
                r["crashes"],
            ]
        )
    total = aggregate_row(summary)
    rows.append(total)
    header = (
        "scenario", "controller", "sweep", "success", "grasps", "grasp speed ok (m/s)",
        "grasp speed all (m/s)", "grasp error (cm)", "crashes",
    )  # fmt: skip
    return markdown_table(header, rows)


def aggregate_row(summary: dict[str, Any]) -> list[Any]:
    err = summary["mean_grasp_error_m"]
    return [
        "**all**", "", "", rate_cell(summary["successes"], summary["trials"]), summary["grasps"],
        summary["mean_grasp_speed_mps"], summary["mean_grasp_speed_all_mps"],
        None if err is None else 100 * err, summary["crashes"],
    ]  # fmt: skip


def fault_table(records: Sequence[dict[str, Any]]) -> str:
    """Per fault: expected end states, what happened, and uncontrolled crashes; "as expected"
    counts the trials the fault happened in (``injected``)."""
    rows = []
    for (fault, controller), rs in group_by(records, "fault", "controller").items():
        a = aggregate(rs)
        states = ", ".join(f"{k} {v}" for k, v in sorted(a["end_states"].items()))
        rows.append(
            [
                fault,
                controller,
                "/".join(rs[0]["expected"]) + (" (rides out)" if rs[0].get("rides_out") else ""),
                len(rs),
                a["injected"],
                f"{a['as_expected']}/{a['injected']}",
                states,
                a["uncontrolled_crashes"],
            ]
        )
    header = (
        "fault", "controller", "expected", "trials", "injected", "as expected", "end states",
        "uncontrolled crashes",
    )  # fmt: skip
    return markdown_table(header, rows)


def write_csv(records: Sequence[dict[str, Any]], path: Path) -> None:
    """One row per trial (perturbations flattened)."""
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in records:
            row = {**r, **r.get("perturbations", {})}
            if isinstance(row.get("expected"), list):
                row["expected"] = "/".join(row["expected"])
            w.writerow(row)


def read_speed_records(
    path: Path, label: str, controller: str | None = None
) -> list[dict[str, Any]]:
    """The trials of a ``results.csv`` as records for :func:`grasp_speed_bins`: ``success``
    (bool), ``grasp_speed_mps`` (float, None without a grasp), ``group`` (the swept swoop
    speed, "" if none) and ``controller`` set to ``label``; only the rows of ``controller``
    when given."""
    out: list[dict[str, Any]] = []
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            if controller is not None and row["controller"] != controller:
                continue
            speed = row.get("grasp_speed_mps") or ""
            out.append(
                {
                    "controller": label,
                    "success": row["success"] == "True",
                    "grasp_speed_mps": float(speed) if speed else None,
                    "group": row.get("group") or "",
                }
            )
    return out


# --------------------------------------------------------------------------- plots


def rate_curve(
    records: Sequence[dict[str, Any]], key: str
) -> dict[str, list[tuple[float, int, int]]]:
    """Per controller, sorted (x, successes, trials) of records grouped by numeric ``key``."""
    out: dict[str, list[tuple[float, int, int]]] = {}
    for (controller, x), rs in group_by(records, "controller", key).items():
        if x is None:
            continue
        out.setdefault(controller, []).append(
            (float(x), sum(1 for r in rs if r["success"]), len(rs))
        )
    return {c: sorted(v) for c, v in out.items()}


def grasp_speed_bins(
    records: Sequence[dict[str, Any]], width: float = 0.1
) -> dict[str, list[tuple[float, int, int]]]:
    """Per controller, (bin centre m/s, successes, trials) of trials binned by measured grasp
    speed (trials without a grasp have no speed and are not binned)."""
    out: dict[str, dict[float, list[int]]] = {}
    for r in records:
        v = r.get("grasp_speed_mps")
        if v is None:
            continue
        centre = round((math.floor(v / width) + 0.5) * width, 3)
        cell = out.setdefault(r["controller"], {}).setdefault(centre, [0, 0])
        cell[0] += int(bool(r["success"]))
        cell[1] += 1
    return {c: sorted((x, k, n) for x, (k, n) in d.items()) for c, d in out.items()}


def speed_points(records: Sequence[dict[str, Any]]) -> dict[str, list[tuple[float, int, int]]]:
    """Per controller, one (mean grasp speed m/s, successes, trials) per ``group`` (a swept
    swoop speed, or the whole run): the success of *all* its trials, grasped or not, at the
    speed its grasps had. Groups without a grasp are left out."""
    out: dict[str, list[tuple[float, int, int]]] = {}
    for (controller, _), rs in group_by(records, "controller", "group").items():
        speeds = [r["grasp_speed_mps"] for r in rs if r.get("grasp_speed_mps") is not None]
        if speeds:
            point = (sum(speeds) / len(speeds), sum(1 for r in rs if r["success"]), len(rs))
            out.setdefault(controller, []).append(point)
    return {c: sorted(v) for c, v in out.items()}


def plot_rate(
    curves: dict[str, list[tuple[float, int, int]]],
    path: Path,
    xlabel: str,
    title: str,
) -> None:
    """Success rate (with 95% Wilson band) against x, one line per controller, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=120)
    for controller, pts in curves.items():
        xs = [p[0] for p in pts]
        ys = [100.0 * p[1] / p[2] for p in pts]
        ci = [wilson_interval(p[1], p[2]) for p in pts]
        ax.plot(xs, ys, "o-", label=f"{controller}")
        ax.fill_between(xs, [100 * c[0] for c in ci], [100 * c[1] for c in ci], alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_outputs(
    records: Sequence[dict[str, Any]], summary: dict[str, Any], out: Path, title: str
) -> list[Path]:
    """Write ``results.csv``, ``summary.json``, ``report.md`` and the plots that the records
    support (yaw curve if several yaws, speed curves if swoop speeds were swept or grasp
    speeds spread). Returns the files written."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "results.csv", out / "summary.json", out / "report.md"]
    write_csv(records, files[0])
    files[1].write_text(json.dumps(summary, indent=1) + "\n")
    parts = [f"# {title}", "", scenario_table(summary), ""]
    if any("fault" in r for r in records):
        parts += ["## Faults", "", fault_table(records), ""]
    yaws = {r["object_yaw_deg"] for r in records}
    if len(yaws) > 2:
        p = out / "success_vs_yaw.png"
        plot_rate(rate_curve(records, "object_yaw_deg"), p, "relative object yaw (deg)", title)
        files.append(p)
        parts += ["![success vs yaw](success_vs_yaw.png)", ""]
    if len({r["swoop_speed_mps"] for r in records}) > 2:
        p = out / "success_vs_swoop_speed.png"
        plot_rate(rate_curve(records, "swoop_speed_mps"), p, "commanded swoop speed (m/s)", title)
        files.append(p)
        parts += ["![success vs swoop speed](success_vs_swoop_speed.png)", ""]
    bins = grasp_speed_bins(records)
    if any(len(v) > 2 for v in bins.values()):
        p = out / "success_vs_grasp_speed.png"
        plot_rate(bins, p, "measured grasp speed (m/s, 0.1 m/s bins)", title)
        files.append(p)
        parts += ["![success vs grasp speed](success_vs_grasp_speed.png)", ""]
    files[2].write_text("\n".join(parts))
    return files
