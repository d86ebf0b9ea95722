"""Success rate against measured grasp speed, pooled over several ``swooper-rt eval`` runs.

A policy flies its own speed, so one run gives one narrow band of grasp speeds; the
curve of a family of policies (or of the classical pilot's ``--swoop-speeds`` sweep)
comes from several runs::

    python tools/speed_curve.py v5=RUN1/results.csv:policy v5-fast=RUN2/results.csv:policy \\
        classical=RUN3/results.csv:classical --out success_vs_grasp_speed.png

Each argument is ``LABEL=PATH[:CONTROLLER]`` (without a controller every row counts).
By default the trials are binned by measured grasp speed (success among the trials that
grasped at that speed); ``--per-run`` gives one point per run (per swept swoop speed of
the classical pilot) instead: the success of all its trials at the mean speed of its
grasps. Prints a Markdown table and writes the PNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from swooper_rt.evaluation.report import (
    grasp_speed_bins,
    markdown_table,
    plot_rate,
    rate_cell,
    read_speed_records,
    speed_points,
)


def parse_source(text: str) -> tuple[str, Path, str | None]:
    """``LABEL=PATH[:CONTROLLER]`` -> (label, path, controller or None)."""
    label, sep, rest = text.partition("=")
    if not sep or not label or not rest:
        raise ValueError(f"{text!r}: expected LABEL=PATH[:CONTROLLER]")
    path, _, controller = rest.partition(":")
    return label, Path(path), controller or None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="speed_curve.py", description=__doc__.splitlines()[0])
    ap.add_argument("sources", nargs="+", help="LABEL=PATH[:CONTROLLER] (results.csv of a run)")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--bin", type=float, default=0.1, help="speed bin width (m/s)")
    ap.add_argument("--title", default="success vs measured grasp speed")
    ap.add_argument("--per-run", action="store_true", help="one point per run (and swoop speed)")
    a = ap.parse_args(argv)
    records = []
    for text in a.sources:
        try:
            label, path, controller = parse_source(text)
        except ValueError as exc:
            ap.error(str(exc))
        if not path.is_file():
            ap.error(f"{path}: no such file")
        try:
            records += read_speed_records(path, label, controller)
        except (KeyError, ValueError) as exc:
            ap.error(f"{path}: not a results.csv of swooper-rt eval ({exc!r})")
    if a.per_run:
        curves = speed_points(records)
        header = ("source", "mean grasp speed (m/s)", "success (all trials)")
        xlabel = "mean measured grasp speed (m/s)"
    else:
        curves = grasp_speed_bins(records, a.bin)
        header = ("source", "grasp speed bin (m/s)", "success (trials that grasped)")
        xlabel = f"measured grasp speed (m/s, {a.bin:g} m/s bins)"
    rows = [
        [label, f"{x:.2f}", rate_cell(k, n)] for label, pts in curves.items() for x, k, n in pts
    ]
    print(markdown_table(header, rows))
    plot_rate(curves, Path(a.out), xlabel, a.title)
    return 0


if __name__ == "__main__":
    sys.exit(main())
