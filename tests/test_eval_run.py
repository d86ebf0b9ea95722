"""``swooper-rt eval``: counting, the JSON object, tables, CSV and plots."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from swooper_rt.evaluation.report import grasp_speed_bins, rate_curve, write_outputs
from swooper_rt.evaluation.runner import aggregate, plan_trials, summarize, wilson_interval
from swooper_rt.evaluation.sets import load_scenario_set


def record(label: str, ok: bool, speed: float | None, controller: str = "classical", **kw):
    base = {
        "label": label, "scenario": label, "controller": controller, "group": "", "index": 0,
        "seed": 1, "swoop_speed_mps": None, "object": "foam_block", "object_yaw_deg": 0.0,
        "success": ok, "grasped": speed is not None, "crashed": False,
        "uncontrolled_crash": False, "end_state": "finished" if ok else "landed",
        "final_phase": "DISARMED", "grasp_speed_mps": speed, "grasp_position_error_m": 0.02,
        "carried_to_terminal": ok, "landed": True, "max_safety_level": "NOMINAL",
        "reason": "ok", "mission_time_s": 10.0, "wall_time_s": 0.5,
        "perturbations": {"mass_factor": 1.0},
    }  # fmt: skip
    return {**base, **kw}


def test_aggregate_counts_and_means() -> None:
    recs = [
        record("a", True, 1.2),
        record("a", True, 1.4),
        record("a", False, 2.0),
        record("b", False, None, crashed=True, uncontrolled_crash=True),
    ]
    a = aggregate(recs)
    assert (a["trials"], a["successes"], a["grasps"], a["crashes"]) == (4, 2, 3, 1)
    assert a["success_rate"] == 0.5
    assert a["mean_grasp_speed_mps"] == pytest.approx(1.3)  # successful trials only
    assert a["mean_grasp_speed_all_mps"] == pytest.approx(1.5333333)
    s = summarize(recs)
    rows = {r["scenario"]: r for r in s["per_scenario"]}
    assert rows["a"]["trials"] == 3 and rows["a"]["successes"] == 2
    assert rows["b"]["mean_grasp_speed_mps"] is None and rows["b"]["crashes"] == 1


def test_wilson_interval_contains_the_rate() -> None:
    lo, hi = wilson_interval(19, 20)
    assert lo < 0.95 < hi and hi <= 1.0
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0


def test_compare_trials_share_seed_and_perturbations() -> None:
    scenarios = load_scenario_set("table1")[:2]
    plan = plan_trials(scenarios, ["a", "b"], 3, 5, ["policy", "classical"], policy_file="p.npz")
    assert len(plan) == 2 * 3 * 2
    pairs = list(zip(plan[::2], plan[1::2], strict=True))
    for p, c in pairs:
        assert (p.controller, c.controller) == ("policy", "classical")
        assert p.seed == c.seed and p.scenario == c.scenario
        assert p.policy_file == "p.npz" and c.policy_file is None
    assert len({p.seed for p, _ in pairs}) == 6


def test_curves_and_bins() -> None:
    recs = [
        record("y", i % 2 == 0, 1.0 + 0.05 * i, object_yaw_deg=15.0 * (i % 3)) for i in range(9)
    ]
    curve = rate_curve(recs, "object_yaw_deg")["classical"]
    assert [x for x, _, _ in curve] == [0.0, 15.0, 30.0]
    assert sum(n for _, _, n in curve) == 9
    assert sum(k for _, k, _ in curve) == 5
    bins = grasp_speed_bins(recs)["classical"]
    assert sum(n for _, _, n in bins) == 9
    assert all(abs(x - round(x, 2)) < 1e-9 for x, _, _ in bins)


def test_write_outputs_tables_csv_and_plots(tmp_path: Path) -> None:
    recs = [
        record("y", i % 3 != 0, 0.9 + 0.1 * i, object_yaw_deg=-30.0 + 15.0 * (i % 5))
        for i in range(10)
    ]
    summary = summarize(recs)
    files = write_outputs(recs, summary, tmp_path, "test")
    names = {f.name for f in files}
    assert {"results.csv", "summary.json", "report.md", "success_vs_yaw.png"} <= names
    assert "success_vs_grasp_speed.png" in names
    for f in files:
        if f.suffix == ".png":
            assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert len(rows) == 10 and rows[0]["mass_factor"] == "1.0"
    md = (tmp_path / "report.md").read_text()
    assert "| y | classical |" in md and "6/10" in md
    assert json.loads((tmp_path / "summary.json").read_text())["successes"] == 6


@pytest.mark.hil
def test_eval_cli_json_on_a_tiny_run(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """2 scenarios x 2 trials, classical, lockstep, two workers: one JSON object, counts add up."""
    pytest.importorskip("pybullet")
    from swooper_rt.cli import main

    shipped = Path(__file__).resolve().parent.parent / "config" / "scenarios"
    two = tmp_path / "two.yaml"
    two.write_text(f"scenarios: [{shipped / 'table1_a.yaml'}, {shipped / 'table1_d.yaml'}]\n")
    argv = ["eval", "--scenarios", str(two), "--trials", "2", "--seed", "3", "--json"]
    argv += ["--controller", "classical", "--no-progress", "--workers", "2"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    d = json.loads(out[0])
    for key in ("trials", "successes", "success_rate", "mean_grasp_speed_mps", "crashes"):
        assert key in d
    assert d["trials"] == 4
    assert [r["scenario"] for r in d["per_scenario"]] == ["table1_a", "table1_d"]
    assert all(r["trials"] == 2 for r in d["per_scenario"])
    assert sum(r["successes"] for r in d["per_scenario"]) == d["successes"]
    assert d["success_rate"] == pytest.approx(d["successes"] / 4)
    rows = list(csv.DictReader((tmp_path / "out" / "results.csv").open()))
    assert len(rows) == 4
    assert sum(r["success"] == "True" for r in rows) == d["successes"]
    assert len({r["mass_factor"] for r in rows}) == 4  # randomised per trial


def test_speed_curve_tool_pools_runs_by_label(tmp_path: Path, capsys) -> None:
    """tools/speed_curve.py: results.csv files written by the eval read back, each run's
    chosen controller under its own label, binned by measured speed; bad sources exit 2."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    import speed_curve

    from swooper_rt.evaluation.report import read_speed_records, speed_points, write_csv

    slow = [record("a", True, 0.74, "policy"), record("a", False, None, "policy"),
            record("a", True, 1.31, "classical")]  # fmt: skip
    fast = [record("a", True, 1.72, "policy"), record("a", False, 1.77, "policy")]
    write_csv(slow, tmp_path / "slow.csv")
    write_csv(fast, tmp_path / "fast.csv")
    back = read_speed_records(tmp_path / "slow.csv", "v4", "policy")
    assert back == [
        {"controller": "v4", "success": True, "grasp_speed_mps": 0.74, "group": ""},
        {"controller": "v4", "success": False, "grasp_speed_mps": None, "group": ""},
    ]
    png = tmp_path / "curve.png"
    out = ["--out", str(png)]
    assert (
        speed_curve.main(
            [f"v4={tmp_path / 'slow.csv'}:policy", f"fast={tmp_path / 'fast.csv'}", *out]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "| v4 | 0.75 | 1/1" in table and "| fast | 1.75 | 1/2" in table
    assert "1.35" not in table  # the classical row of the first run was not asked for
    assert png.stat().st_size > 1000
    # --per-run: one point per run at the mean speed of its grasps, all its trials counted
    assert speed_curve.main([f"v4={tmp_path / 'slow.csv'}:policy", "--per-run", *out]) == 0
    assert "| v4 | 0.74 | 1/2" in capsys.readouterr().out
    swept = [
        record("a", True, 0.6, group="0.6"),
        record("a", True, 0.7, group="0.6"),
        record("a", False, 1.9, group="1.8"),
        record("a", False, None, group="1.8"),
    ]
    assert speed_points(swept) == {"classical": [(pytest.approx(0.65), 2, 2), (1.9, 0, 2)]}
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    for bad in (
        ["nolabel.csv", *out],
        [f"x={tmp_path / 'none.csv'}", *out],
        [f"x={tmp_path / 'other.csv'}", *out],  # not an eval results file
    ):
        with pytest.raises(SystemExit) as exc:
            speed_curve.main(bad)
        assert exc.value.code == 2
