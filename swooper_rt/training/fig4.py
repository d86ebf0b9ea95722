"""The Fig. 4 outputs of a sweep: learning curves over seeds, and each seed's policy in the twin.

From the runs of a sweep (``OUT/<setting>/seed<k>/``):

- ``fig4.csv``: ``setting, seed, stage, env_steps, success_rate, mean_return``, one row per
  learning-curve point (each run's ``curves.csv``: one point per PPO rollout);
- ``fig4.png``: success rate and mean episode return against environment steps, per setting
  the mean over seeds with a band of one standard deviation, on a common step grid (each
  seed's curve interpolated linearly onto it, per stage, inside the steps every seed covers);
- ``fig4_twin.csv``: ``setting, seed, successes, missions, success_rate,
  mean_grasp_speed_mps, crashes`` of each seed's final policy in the lockstep twin;
- ``fig4_twin_summary.csv``: per setting the number of seeds, the mean and standard
  deviation of their success rates, how many seeds reach 90 %, the mean grasp speed.

Standard deviations are over seeds with Bessel's correction (n - 1; 0 for one seed).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt.files import read_text

FIG4_COLUMNS = ("setting", "seed", "stage", "env_steps", "success_rate", "mean_return")
TWIN_COLUMNS = (
    "setting", "seed", "successes", "missions", "success_rate", "mean_grasp_speed_mps", "crashes",
)  # fmt: skip
TWIN_SUMMARY_COLUMNS = (
    "setting", "seeds", "success_mean", "success_std", "seeds_at_least_90",
    "mean_grasp_speed_mps",
)  # fmt: skip
GOOD_SEED = 0.9
"""A seed counts as good at this twin success rate (issue 15: >= 4 of 5 at >= 90 %)."""
GRID_POINTS = 200
MAX_CURVE_BYTES = 64 * 1024 * 1024
"""A run's curves.csv (one row of ~150 bytes per rollout: 20 M steps are ~200 kB)."""


@dataclass(frozen=True)
class RunFiles:
    """Where one run of a sweep left its files."""

    setting: str
    seed: int
    folder: Path


@dataclass(frozen=True)
class Band:
    """Mean and standard deviation over seeds of one metric, one setting, one stage."""

    setting: str
    stage: str
    metric: str
    steps: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    seeds: int


def _float(text: Any) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def curve_rows(run: RunFiles) -> list[dict[str, Any]]:
    """The Fig. 4 rows of one run (its ``curves.csv``; none if it has none)."""
    path = run.folder / "curves.csv"
    if not path.is_file():
        return []
    text = read_text(path, MAX_CURVE_BYTES, "learning curve")
    rows = []
    for r in csv.DictReader(io.StringIO(text, newline="")):
        steps = _float(r.get("steps"))
        if not math.isfinite(steps):
            continue  # a row cut short (a run stopped while writing)
        rows.append(
            {
                "setting": run.setting,
                "seed": run.seed,
                "stage": r.get("stage", ""),
                "env_steps": int(steps),
                "success_rate": _float(r.get("success_rate")),
                "mean_return": _float(r.get("mean_return")),
            }
        )
    return rows


def write_csv(path: Path, columns: Sequence[str], rows: Iterable[dict[str, Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


def seed_std(values: Sequence[float] | np.ndarray, axis: int = 0) -> Any:
    """Standard deviation over seeds (n - 1); 0 for a single seed."""
    a = np.asarray(values, dtype=float)
    if a.shape[axis] < 2:
        return np.zeros_like(np.take(a, 0, axis=axis))
    return np.std(a, axis=axis, ddof=1)


def common_grid(curves: Sequence[tuple[np.ndarray, np.ndarray]], points: int) -> np.ndarray:
    """``points`` steps evenly over the range every curve covers (empty if none)."""
    lo = max(float(x[0]) for x, _ in curves)
    hi = min(float(x[-1]) for x, _ in curves)
    if hi < lo:
        return np.zeros(0)
    if hi == lo:
        return np.array([lo])
    return np.linspace(lo, hi, points)


def band(
    curves: Sequence[tuple[np.ndarray, np.ndarray]], points: int = GRID_POINTS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grid, mean, std) of curves ``(steps ascending, values)`` interpolated onto their
    common grid."""
    grid = common_grid(curves, points)
    if grid.size == 0:
        return grid, grid, grid
    ys = np.array([np.interp(grid, x, y) for x, y in curves])
    return grid, ys.mean(axis=0), seed_std(ys)


def bands(rows: Sequence[dict[str, Any]], metric: str, points: int = GRID_POINTS) -> list[Band]:
    """One :class:`Band` per (setting, stage) of the Fig. 4 rows, in first-seen order."""
    groups: dict[tuple[str, str], dict[int, list[tuple[float, float]]]] = {}
    for r in rows:
        value = float(r[metric])
        if math.isfinite(value):
            groups.setdefault((r["setting"], r["stage"]), {}).setdefault(r["seed"], []).append(
                (float(r["env_steps"]), value)
            )
    out = []
    for (setting, stage), by_seed in groups.items():
        curves = []
        for points_of_seed in by_seed.values():
            pts = sorted(points_of_seed)
            curves.append((np.array([p[0] for p in pts]), np.array([p[1] for p in pts])))
        grid, mean, std = band(curves, points)
        if grid.size:
            out.append(Band(setting, stage, metric, grid, mean, std, len(curves)))
    return out


def plot_fig4(rows: Sequence[dict[str, Any]], path: Path, title: str = "") -> Path | None:
    """Success rate and mean return vs environment steps, mean +- std over seeds per
    setting (stage 1, set-point flight, dashed). None if there is nothing to draw."""
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = list(dict.fromkeys(r["setting"] for r in rows))
    colour = {s: f"C{i % 10}" for i, s in enumerate(settings)}
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for ax, metric, label in zip(
        axes, ("success_rate", "mean_return"), ("success rate", "mean episode return"),
        strict=True,
    ):  # fmt: skip
        labelled: set[str] = set()
        for b in bands(rows, metric):
            x = b.steps / 1e6
            seeds = f"{b.seeds} seed" + ("s" if b.seeds != 1 else "")
            name = None if b.setting in labelled else f"{b.setting} ({seeds})"
            labelled.add(b.setting)
            style = "--" if b.stage == "1" else "-"
            ax.plot(x, b.mean, style, color=colour[b.setting], label=name)
            ax.fill_between(x, b.mean - b.std, b.mean + b.std, color=colour[b.setting], alpha=0.2)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].set_xlabel("environment steps [M]")
    axes[0].set_title(title or "mean +- std over seeds (dashed: stage 1, set-point flight success)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def twin_row(run: RunFiles, summary: dict[str, Any]) -> dict[str, Any]:
    """A ``fig4_twin.csv`` row from a run's twin summary (``evaluation.runner.summarize``)."""
    return {
        "setting": run.setting,
        "seed": run.seed,
        "successes": int(summary["successes"]),
        "missions": int(summary["trials"]),
        "success_rate": float(summary["success_rate"]),
        "mean_grasp_speed_mps": summary.get("mean_grasp_speed_mps"),
        "crashes": int(summary["crashes"]),
    }


def twin_summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per setting: seeds, mean and std of the success rate, seeds >= 90 %, grasp speed
    (mean over seeds that have one)."""
    out = []
    for setting in dict.fromkeys(r["setting"] for r in rows):
        sel = [r for r in rows if r["setting"] == setting]
        rates = np.array([r["success_rate"] for r in sel], dtype=float)
        speeds = [
            float(r["mean_grasp_speed_mps"])
            for r in sel
            if r["mean_grasp_speed_mps"] is not None and math.isfinite(r["mean_grasp_speed_mps"])
        ]
        out.append(
            {
                "setting": setting,
                "seeds": len(sel),
                "success_mean": float(rates.mean()),
                "success_std": float(seed_std(rates)),
                "seeds_at_least_90": int(np.sum(rates >= GOOD_SEED - 1e-12)),
                "mean_grasp_speed_mps": float(np.mean(speeds)) if speeds else None,
            }
        )
    return out


def summary_table(summary: Sequence[dict[str, Any]]) -> str:
    """The twin summary as a Markdown table."""
    from swooper_rt.evaluation.report import markdown_table

    rows = [
        [
            s["setting"], s["seeds"], f"{100 * s['success_mean']:.1f} %",
            f"{100 * s['success_std']:.1f} %", f"{s['seeds_at_least_90']} of {s['seeds']}",
            s["mean_grasp_speed_mps"],
        ]
        for s in summary
    ]  # fmt: skip
    header = ("setting", "seeds", "twin success (mean)", "std", "seeds >= 90 %", "grasp speed")
    return markdown_table(header, rows)


def write_fig4(
    rows: Sequence[dict[str, Any]], twin: Sequence[dict[str, Any]], folder: Path
) -> list[Path]:
    """Write the Fig. 4 files into ``folder``; returns their paths."""
    paths = [write_csv(folder / "fig4.csv", FIG4_COLUMNS, rows)]
    png = plot_fig4(rows, folder / "fig4.png")
    if png is not None:
        paths.append(png)
    if twin:
        paths.append(write_csv(folder / "fig4_twin.csv", TWIN_COLUMNS, twin))
        paths.append(
            write_csv(folder / "fig4_twin_summary.csv", TWIN_SUMMARY_COLUMNS, twin_summary(twin))
        )
    return paths
