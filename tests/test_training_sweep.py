"""``swooper-rt train --sweep``: the sweep file, restarts, failures, the Fig. 4 outputs, and
the same on Ray (a tiny sweep of 2 settings x 1 seed, as CI runs it; ``eval --ray`` equal to
the process pool)."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from swooper_rt.cli import main as cli_main
from swooper_rt.config import CONFIG_DIR, ConfigError
from swooper_rt.distributed import ray_available
from swooper_rt.training import fig4
from swooper_rt.training.config import load_training_config
from swooper_rt.training.sweep import (
    RunStatus,
    apply_overrides,
    load_sweep,
    plan_runs,
    run_config,
    run_sweep,
)

TINY = (
    "n_envs: 8\ncheckpoint_every_steps: 100000\n"
    "stage1: {total_steps: 512, n_steps: 64, batch_size: 256, n_epochs: 1}\n"
    "stage2: {total_steps: 512, n_steps: 64, batch_size: 256, n_epochs: 1}\n"
    "scratch: {total_steps: 512, n_steps: 64, batch_size: 256, n_epochs: 1}\n"
)
TWO_SETTINGS = (
    "seeds: [3]\n"
    "settings:\n"
    "  - {name: two_stage, stage: both, config: tiny.yaml}\n"
    "  - {name: scratch, stage: scratch, config: tiny.yaml, overrides: {reward.l7: 2.0}}\n"
)
needs_ray = pytest.mark.skipif(not ray_available(), reason="ray not installed (extra 'sweep')")


def sweep_file(folder: Path, text: str, tiny: str = TINY) -> Path:
    (folder / "tiny.yaml").write_text(tiny)
    path = folder / "sweep.yaml"
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- the sweep file


def test_shipped_fig4_sweep_is_the_papers_three_settings_over_five_seeds() -> None:
    sweep = load_sweep(CONFIG_DIR / "training" / "fig4.yaml")
    settings = {s.name: s for s in sweep.settings}
    assert list(settings) == ["swooper", "tfs", "no_phase"]
    assert [s.stage for s in sweep.settings] == ["both", "scratch", "both"]
    assert len(sweep.seeds) == 5 and sweep.twin.scenarios == "table1" and sweep.twin.trials == 10
    assert settings["swooper"].config.reward.phase_rewards
    assert not settings["no_phase"].config.reward.phase_rewards
    shipped = load_training_config(CONFIG_DIR / "training" / "swooper.yaml")
    # the ablation differs from the pipeline in that one key only
    assert settings["no_phase"].config == dataclasses.replace(
        shipped, reward=dataclasses.replace(shipped.reward, phase_rewards=False)
    )
    assert settings["swooper"].config == shipped
    # training from scratch widens the object's yaw range with its own curriculum
    assert settings["tfs"].config == dataclasses.replace(
        shipped, grasp=dataclasses.replace(shipped.grasp, yaw_curriculum=True)
    )


def test_overrides_dotted_or_nested_set_the_key_and_nothing_else() -> None:
    cfg = load_training_config()
    a = apply_overrides(cfg, {"reward.l7": 2.5, "stage2.total_steps": 1000}, "s.yaml", "o")
    b = apply_overrides(cfg, {"reward": {"l7": 2.5}, "stage2": {"total_steps": 1000}}, "s", "o")
    assert a == b
    assert a.reward.l7 == 2.5 and a.stage2.total_steps == 1000
    assert a.reward.l1 == cfg.reward.l1 and a.stage1 == cfg.stage1
    assert isinstance(apply_overrides(cfg, {"fly.target_min_m": [0, 0, 0]}, "s", "o")
                      .fly.target_min_m, tuple)  # fmt: skip
    run = run_config(a, 7, 4096)
    assert run.seed == 7
    assert {run.stage1.total_steps, run.stage2.total_steps, run.scratch.total_steps} == {4096}
    assert run.stage2.learning_rate == a.stage2.learning_rate
    assert run_config(a, 7, None).stage2.total_steps == 1000


GOOD = "seeds: [1]\nsettings:\n  - {name: a, stage: both, config: tiny.yaml}\n"


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        (GOOD + "budget: 5\n", "budget", "unknown key"),
        ("seeds: [1]\n", "settings", "missing"),
        (GOOD.replace("[1]", "[]"), "seeds", "non-empty"),
        (GOOD.replace("[1]", "[1, 1]"), "seeds[1]", "twice"),
        (GOOD.replace("[1]", "[x]"), "seeds[0]", "integer"),
        (GOOD.replace("[1]", "[-4]"), "seeds[0]", "expected a value in"),
        (GOOD + "steps: 0\n", "steps", "expected a value in"),
        (GOOD + "twin: {trials: many}\n", "twin.trials", "integer"),
        (GOOD + "twin: {scenarios: table9}\n", "", "no such scenario"),
        (GOOD.replace("stage: both", "stage: 2"), "settings[0].stage", "expected one of"),
        (GOOD.replace("name: a", "name: a/b"), "settings[0].name", "folder name"),
        (GOOD.replace("name: a, ", ""), "settings[0].name", "missing"),
        (GOOD + "  - {name: a, stage: scratch, config: tiny.yaml}\n", "settings[1].name", "twice"),
        (GOOD.replace("tiny.yaml", "nowhere.yaml"), "settings[0].config", "no such training"),
        (GOOD.replace("}", ", seed: 3}"), "settings[0].seed", "unknown key"),
        (GOOD.replace("}", ", overrides: {reward.l99: 1}}"),
         "settings[0].overrides.reward.l99", "unknown key 'l99'"),
        (GOOD.replace("}", ", overrides: {reward.phase_rewards: 'no'}}"),
         "settings[0].overrides.reward.phase_rewards", "true or false"),
        (GOOD.replace("}", ", overrides: {stage1: {learning_rate: 5}}}"),
         "settings[0].overrides.stage1.learning_rate", "expected a value in"),
        (GOOD.replace("}", ", overrides: {reward: 1}}"),
         "settings[0].overrides.reward", "section"),
        (GOOD.replace("}", ", overrides: {seed.x: 1}}"),
         "settings[0].overrides.seed.x", "not a section"),
        (GOOD.replace("}", ", overrides: [1]}"), "settings[0].overrides", "mapping"),
    ],
)  # fmt: skip
def test_sweep_file_errors_name_the_file_and_the_key(
    tmp_path: Path, text: str, key: str, words: str
) -> None:
    path = sweep_file(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    if key:
        assert (err.value.file, err.value.key) == ("sweep.yaml", key)
    assert words in err.value.message


def test_a_bad_sweep_exits_2_before_anything_trains(tmp_path: Path, capsys) -> None:
    path = sweep_file(tmp_path, GOOD.replace("}", ", overrides: {reward.l99: 1}}"))
    out = tmp_path / "out"
    assert cli_main(["train", "--sweep", str(path), "--out", str(out), "--serial"]) == 2
    assert "sweep.yaml: settings[0].overrides.reward.l99: unknown key" in capsys.readouterr().err
    assert not out.exists()
    assert cli_main(["train", "--sweep", str(path), "--seed", "4"]) == 2
    assert "--seed" in capsys.readouterr().err
    assert cli_main(["train", "--stage", "1"]) == 2  # no --out without a sweep
    (tmp_path / "file").write_text("")
    good = sweep_file(tmp_path, GOOD)
    assert cli_main(["train", "--sweep", str(good), "--out", str(tmp_path / "file")]) == 2
    assert "--out" in capsys.readouterr().err


def test_without_ray_a_sweep_or_eval_on_ray_is_a_clean_error(tmp_path: Path, monkeypatch, capsys):
    import swooper_rt.distributed as distributed

    monkeypatch.setattr(distributed, "ray_available", lambda: False)
    path = sweep_file(tmp_path, GOOD)
    assert cli_main(["train", "--sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "pip install 'swooper-rt[sweep]'" in capsys.readouterr().err
    argv = ["eval", "--scenarios", "table1_a", "--trials", "1", "--ray", "local", "--no-progress"]
    assert cli_main(argv) == 2
    assert "--ray: needs Ray" in capsys.readouterr().err


def test_a_cluster_address_that_does_not_answer_is_refused_quickly(capsys) -> None:
    import socket

    with socket.socket() as s:  # a loopback port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    from swooper_rt.distributed import check_reachable

    for address in (f"127.0.0.1:{port}", f"ray://127.0.0.1:{port}"):
        with pytest.raises(ConfigError) as err:
            check_reachable(address, "--address", timeout_s=2.0)
        assert err.value.file == "--address" and "no Ray at" in err.value.message
    check_reachable("auto", "--address")  # left to Ray


# --------------------------------------------------------------------------- restarts and failures


def test_a_finished_run_is_skipped_and_a_half_written_one_redone(tmp_path: Path) -> None:
    sweep = load_sweep(
        sweep_file(tmp_path, TWO_SETTINGS + "twin: {scenarios: table1_a, trials: 1}\n")
    )
    jobs = plan_runs(sweep, tmp_path / "out")
    first = run_sweep(jobs, serial=True, echo=lambda _: None)
    assert [r.status for r in first] == [RunStatus.TRAINED, RunStatus.TRAINED]
    assert [r.steps for r in first] == [1024, 512] and {r.twin_trials for r in first} == {1}
    a, b = (Path(j.folder) for j in jobs)
    stamps = {p: p.stat().st_mtime_ns for p in (a / "policy.npz", b / "policy.npz")}

    lines: list[str] = []
    again = run_sweep(jobs, serial=True, echo=lines.append)
    assert [r.status for r in again] == [RunStatus.SKIPPED, RunStatus.SKIPPED]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert len(lines) == 2 and all("finished before" in line for line in lines)
    assert "two_stage seed 3 (stage both)" in lines[0] and "1,024 steps" in lines[0]

    # stopped half-way: no summary, stale files -> cleared and trained anew
    (a / "summary.json").unlink()
    (a / "stale.txt").write_text("from the run that stopped")
    # only the twin flights missing -> flown, not trained
    (b / "twin.json").unlink()
    third = run_sweep(jobs, serial=True, echo=lambda _: None)
    assert [r.status for r in third] == [RunStatus.TRAINED, RunStatus.FLOWN]
    assert not (a / "stale.txt").exists() and (a / "summary.json").is_file()
    assert (b / "policy.npz").stat().st_mtime_ns == stamps[b / "policy.npz"]

    # another resolved config (here: the step budget) is another run
    longer = plan_runs(sweep, tmp_path / "out", steps=1024)
    assert [r.status for r in run_sweep(longer[1:], serial=True, echo=lambda _: None)] == [
        RunStatus.TRAINED
    ]
    summary = json.loads((b / "summary.json").read_text())
    assert summary["stage"] == "scratch" and summary["config"]["scratch"]["total_steps"] == 1024
    assert summary["config"]["reward"]["l7"] == 2.0 and summary["config"]["seed"] == 3


def test_a_run_is_done_only_with_a_whole_summary_of_its_own_config(tmp_path: Path) -> None:
    from swooper_rt.training.sweep import training_done
    from swooper_rt.training.train import config_dict

    sweep = load_sweep(sweep_file(tmp_path, TWO_SETTINGS + "twin: {trials: 0}\n"))
    job = plan_runs(sweep, tmp_path / "out")[0]
    folder = Path(job.folder)
    folder.mkdir(parents=True)
    (folder / "policy.npz").write_bytes(b"weights")
    whole = {"stage": "both", "steps": 1024, "config": config_dict(job.config)}
    (folder / "summary.json").write_text(json.dumps(whole)[:-40])  # cut short
    assert training_done(job) is None
    (folder / "summary.json").write_text(json.dumps(whole, default=str))
    assert training_done(job)["steps"] == 1024
    other_seed = dataclasses.replace(job, config=dataclasses.replace(job.config, seed=4))
    assert training_done(other_seed) is None
    assert training_done(dataclasses.replace(job, stage="scratch")) is None
    (folder / "policy.npz").unlink()
    assert training_done(job) is None


def test_a_run_recorded_before_a_config_key_existed_is_done_while_the_key_is_default(
    tmp_path: Path,
) -> None:
    from swooper_rt.training.sweep import training_done
    from swooper_rt.training.train import config_dict

    sweep = load_sweep(sweep_file(tmp_path, TWO_SETTINGS + "twin: {trials: 0}\n"))
    job = plan_runs(sweep, tmp_path / "out")[0]
    folder = Path(job.folder)
    folder.mkdir(parents=True)
    (folder / "policy.npz").write_bytes(b"weights")
    older = config_dict(job.config)
    del older["grasp"]["near_start_speed_mps"]  # as written by code without the key
    summary = {"stage": "both", "steps": 1024, "config": older}
    (folder / "summary.json").write_text(json.dumps(summary, default=str))
    assert training_done(job)["steps"] == 1024
    moving = dataclasses.replace(job.config.grasp, near_start_speed_mps=(0.5, 1.5))
    changed = dataclasses.replace(job, config=dataclasses.replace(job.config, grasp=moving))
    assert training_done(changed) is None, "the run did not have the key's new value"
    older["grasp"]["near_start_m"] = [0.0, 2.0]
    (folder / "summary.json").write_text(json.dumps(summary, default=str))
    assert training_done(job) is None, "a recorded key still has to match"


def test_a_failing_run_is_reported_and_the_others_finish(tmp_path: Path, monkeypatch, capsys):
    import swooper_rt.training.train as train_module

    real_train = train_module.train

    def train_or_fail(cfg, stage, out, *args, **kw):
        if stage == "scratch":
            raise RuntimeError("the scratch stage blew up")
        return real_train(cfg, stage, out, *args, **kw)

    monkeypatch.setattr(train_module, "train", train_or_fail)
    path = sweep_file(tmp_path, TWO_SETTINGS.replace("[3]", "[3, 4]") + "twin: {trials: 0}\n")
    out = tmp_path / "out"
    assert cli_main(["train", "--sweep", str(path), "--out", str(out), "--serial"]) == 1
    text = capsys.readouterr().out
    failed = [line for line in text.splitlines() if "FAILED" in line]
    assert len(failed) == 4  # two progress lines and two closing lines
    assert all("scratch seed" in line and "the scratch stage blew up" in line for line in failed)
    assert "RuntimeError" in (out / "scratch" / "seed3" / "error.txt").read_text()
    assert "2 of 4 runs finished" in text
    for seed in (3, 4):
        assert (out / "two_stage" / f"seed{seed}" / "policy.npz").is_file()
    with open(out / "fig4.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["setting"] for r in rows} == {"two_stage"} and {r["seed"] for r in rows} == {"3", "4"}


# --------------------------------------------------------------------------- Fig. 4 gathering


def write_run(folder: Path, rows: list[tuple[str, int, float, float]]) -> None:
    from swooper_rt.training.train import write_curve

    write_curve(
        folder / "curves.csv",
        [{"stage": s, "steps": n, "wall_s": 1.0, "episodes": 4, "mean_return": r,
          "success_rate": ok, "crash_rate": 0.0, "grasp_rate": 0.0,
          "mean_grasp_speed_mps": float("nan"), "yaw_range_deg": 0.0}
         for s, n, ok, r in rows],
    )  # fmt: skip


def test_fig4_rows_and_the_band_over_seeds(tmp_path: Path) -> None:
    runs = [fig4.RunFiles("a", 1, tmp_path / "a1"), fig4.RunFiles("a", 2, tmp_path / "a2"),
            fig4.RunFiles("b", 1, tmp_path / "b1")]  # fmt: skip
    write_run(runs[0].folder, [("1", 0, 0.0, -5.0), ("1", 10, 0.5, 0.0), ("1", 20, 1.0, 5.0),
                               ("2", 30, 0.0, 10.0), ("2", 40, 0.2, 20.0)])  # fmt: skip
    write_run(runs[1].folder, [("1", 5, 0.0, -4.0), ("1", 15, 0.5, 0.0), ("1", 25, 1.0, 4.0),
                               ("2", 30, 0.4, 30.0), ("2", 40, 0.6, 40.0)])  # fmt: skip
    write_run(runs[2].folder, [("scratch", 0, 0.1, 1.0), ("scratch", 50, 0.3, 2.0)])
    with open(runs[2].folder / "curves.csv", "a") as fh:
        fh.write("scratch,")  # a row cut short by a stopped run: left out
    rows = [row for run in runs for row in fig4.curve_rows(run)]
    assert len(rows) == 12 and set(rows[0]) == set(fig4.FIG4_COLUMNS)
    assert rows[3] == {"setting": "a", "seed": 1, "stage": "2", "env_steps": 30,
                       "success_rate": 0.0, "mean_return": 10.0}  # fmt: skip

    by = {(b.setting, b.stage): b for b in fig4.bands(rows, "success_rate", points=16)}
    assert set(by) == {("a", "1"), ("a", "2"), ("b", "scratch")}
    s1 = by[("a", "1")]
    assert s1.seeds == 2 and (s1.steps[0], s1.steps[-1]) == (5.0, 20.0)  # steps both cover
    at10 = np.array([np.interp(10.0, [0, 10, 20], [0, 0.5, 1]), np.interp(10.0, [5, 15], [0, 0.5])])
    mean10 = np.interp(10.0, s1.steps, s1.mean)
    assert mean10 == pytest.approx(at10.mean())
    assert np.interp(10.0, s1.steps, s1.std) == pytest.approx(np.std(at10, ddof=1))
    s2 = by[("a", "2")]
    np.testing.assert_allclose(s2.mean[[0, -1]], [0.2, 0.4])
    np.testing.assert_allclose(s2.std[[0, -1]], [np.std([0.0, 0.4], ddof=1)] * 2)
    assert by[("b", "scratch")].seeds == 1 and np.all(by[("b", "scratch")].std == 0.0)

    twin = [{"setting": "a", "seed": k, "successes": ok, "missions": 50, "success_rate": ok / 50,
             "mean_grasp_speed_mps": speed, "crashes": 0}
            for k, ok, speed in ((1, 50, 1.2), (2, 45, 1.4), (3, 25, None))]  # fmt: skip
    (summary,) = fig4.twin_summary(twin)
    assert summary["seeds"] == 3 and summary["seeds_at_least_90"] == 2
    assert summary["success_mean"] == pytest.approx(0.8)
    assert summary["success_std"] == pytest.approx(np.std([1.0, 0.9, 0.5], ddof=1))
    assert summary["mean_grasp_speed_mps"] == pytest.approx(1.3)
    assert "2 of 3" in fig4.summary_table([summary])

    paths = fig4.write_fig4(rows, twin, tmp_path / "results")
    assert [p.name for p in paths] == [
        "fig4.csv",
        "fig4.png",
        "fig4_twin.csv",
        "fig4_twin_summary.csv",
    ]
    with open(paths[0]) as fh:
        back = list(csv.DictReader(fh))
    assert len(back) == 12 and tuple(back[0]) == fig4.FIG4_COLUMNS
    assert paths[1].stat().st_size > 5000


# --------------------------------------------------------------------------- on Ray


@needs_ray
def test_tiny_sweep_on_local_ray(tmp_path: Path, capsys) -> None:
    """CI's sweep: 2 settings x 1 seed, a few thousand steps, Ray start-up included."""
    tiny = TINY.replace("total_steps: 512", "total_steps: 2048")
    path = sweep_file(tmp_path, TWO_SETTINGS + "twin: {scenarios: table1_a, trials: 1}\n", tiny)
    out, results = tmp_path / "out", tmp_path / "results"
    argv = ["train", "--sweep", str(path), "--out", str(out), "--results", str(results)]
    assert cli_main(argv) == 0
    text = capsys.readouterr().out
    assert "a local Ray" in text and "2 of 2 runs finished" in text
    lines = [line for line in text.splitlines() if line.startswith("[")]
    assert len(lines) == 2 and all(" trained, " in line for line in lines)
    assert any("two_stage seed 3 (stage both)" in line and "4,096 steps" in line for line in lines)
    for name in ("two_stage", "scratch"):
        assert (out / name / "seed3" / "policy.npz").is_file()
    with open(results / "fig4.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["setting"], r["stage"]) for r in rows} == {
        ("two_stage", "1"),
        ("two_stage", "2"),
        ("scratch", "scratch"),
    }
    assert (results / "fig4.png").is_file()


@needs_ray
def test_eval_on_ray_equals_the_process_pool() -> None:
    from swooper_rt.evaluation.runner import plan_trials, run_trials
    from swooper_rt.evaluation.sets import load_scenario_set

    scenarios = load_scenario_set("table1")[:2]
    plan = plan_trials(scenarios, ["a", "b"], 2, 11, ["policy", "classical"])

    def flown(records):
        return [{k: v for k, v in r.items() if k not in ("wall_time_s", "timing")} for r in records]

    pool = run_trials(plan, workers=2, progress=False)  # before Ray: the default (fork) pool
    on_ray = run_trials(plan, workers=2, progress=False, ray_address="local")
    assert len(pool) == 8 and flown(on_ray) == flown(pool)
    assert len({r["seed"] for r in pool}) == 4  # 4 twins, each flown by both controllers


@needs_ray
def test_ray_outcomes_report_a_raising_and_a_dying_task() -> None:
    import os

    from swooper_rt.distributed import ray_session, run_unordered
    from swooper_rt.evaluation.runner import plan_trials, run_trials
    from swooper_rt.evaluation.sets import load_scenario_set

    def work(x: int) -> int:
        if x == 1:
            raise ValueError("bad item 1")
        if x == 2:
            os._exit(3)  # the worker process dies
        return 10 * x

    with ray_session(None, 2):
        outcomes = {o.index: o for o in run_unordered(work, [0, 1, 2, 3], max_parallel=2)}
        # the process pool beside a connected Ray (spawned, not forked from Ray's threads)
        plan = plan_trials(load_scenario_set("table1_a"), ["a"], 1, 0, ["classical"])
        (record,) = run_trials(plan, workers=2, progress=False)
    assert (outcomes[0].value, outcomes[3].value) == (0, 30)
    assert not outcomes[0].error and not outcomes[3].error
    assert "ValueError: bad item 1" in outcomes[1].error
    assert outcomes[2].error and outcomes[2].value is None
    assert record["scenario"] == "table1_a" and record["final_phase"]
