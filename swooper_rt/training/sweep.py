"""``swooper-rt train --sweep FILE``: a grid of training settings x seeds (the paper's Fig. 4).

A sweep file (YAML, ``config/training/fig4.yaml``) lists::

    seeds: [1, 2, 3, 4, 5]          # every setting is trained once per seed
    steps: null                     # optional: every stage's budget (null: each config's)
    twin: {scenarios: table1, trials: 10, seed: 0}   # each final policy flown in the twin
    settings:
      - name: swooper               # folder OUT/swooper/seed<k>/
        stage: both                 # 1 | both | scratch (``swooper-rt train --stage``)
        config: swooper.yaml        # training config, beside the sweep file or shipped
        overrides: {reward.phase_rewards: false}   # optional, dotted TrainingConfig keys

Everything is validated before anything trains (errors name the file and the key, exit 2).
Each run is one :func:`~swooper_rt.training.train.train` call into ``OUT/<setting>/seed<k>/``,
then (``twin.trials`` > 0) its policy flies ``twin.scenarios`` x ``twin.trials`` lockstep
missions through the evaluation code (``twin.json``). Runs go to Ray tasks
(:mod:`swooper_rt.distributed`) or, with ``--serial``, one after another in this process.

A run whose ``summary.json`` exists and records the run's resolved config (file, overrides,
seed, steps) and stage is not trained again; one without it (stopped half-way) is cleared
and trained anew; a ``twin.json`` for another policy or other twin settings is flown again.
A failing run is reported (its traceback in ``error.txt``) and the others go on.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
import re
import shutil
import time
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_type_hints

from swooper_rt.config import CONFIG_DIR, ConfigError, convert, read_yaml, rng
from swooper_rt.files import FileRefused, read_bytes, read_text
from swooper_rt.training.config import PpoConfig, TrainingConfig, load_training_config

SweepStage = Literal["1", "both", "scratch"]
TOP_KEYS = ("seeds", "settings", "steps", "twin")
SETTING_KEYS = ("config", "name", "overrides", "stage")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
SUMMARY = "summary.json"
TWIN = "twin.json"
ERROR = "error.txt"


@dataclass(frozen=True)
class TwinSpec:
    """How each final policy is flown in the twin (``swooper-rt eval`` terms)."""

    scenarios: str = "table1"
    trials: int = rng(10, 0, 10000)
    """Trials per scenario (0: no twin flights)."""
    seed: int = rng(0, 0, 2**31 - 1)


@dataclass(frozen=True)
class Setting:
    """One row of the grid: a stage and a training config with its overrides applied."""

    name: str
    stage: SweepStage
    config: TrainingConfig


@dataclass(frozen=True)
class Sweep:
    source: str
    settings: tuple[Setting, ...]
    seeds: tuple[int, ...]
    steps: int | None
    twin: TwinSpec


class RunStatus(enum.Enum):
    SKIPPED = "finished before"
    TRAINED = "trained"
    FLOWN = "flown in the twin"
    """Training was finished before; only the twin flights ran."""
    FAILED = "FAILED"


@dataclass(frozen=True)
class RunJob:
    """Everything one run needs, picklable (a Ray task's argument)."""

    setting: str
    seed: int
    stage: SweepStage
    config: TrainingConfig
    folder: str
    twin: TwinSpec
    command: str


@dataclass(frozen=True)
class RunResult:
    setting: str
    seed: int
    stage: str
    folder: str
    status: RunStatus
    steps: int = 0
    train_success: float | None = None
    """Success rate of the last learning-curve row (training environment)."""
    twin_successes: int | None = None
    twin_trials: int | None = None
    elapsed_s: float = 0.0
    error: str = ""


# --------------------------------------------------------------------------- the sweep file


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file: every setting's config is loaded and its overrides
    checked against :class:`TrainingConfig`. ConfigError names the file and the key."""
    p = Path(path)
    file = p.name
    raw = read_yaml(p, file)
    unknown = sorted(set(raw) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(file, unknown[0], f"unknown key (known keys: {', '.join(TOP_KEYS)})")
    for key in ("settings", "seeds"):
        if key not in raw:
            raise ConfigError(file, key, "missing")
    seeds = _seeds(raw["seeds"], file)
    steps = None if raw.get("steps") is None else _steps(raw["steps"], file, "steps")
    twin = convert(raw.get("twin") or {}, TwinSpec, file, "twin")
    if twin.trials:
        from swooper_rt.evaluation.sets import load_scenario_set

        load_scenario_set(twin.scenarios)
    items = raw["settings"]
    if not isinstance(items, list) or not items:
        raise ConfigError(file, "settings", "expected a non-empty list of settings")
    settings = tuple(_setting(item, p, f"settings[{i}]") for i, item in enumerate(items))
    names = [s.name for s in settings]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ConfigError(file, f"settings[{i}].name", f"{n!r} is used twice")
    return Sweep(str(p.resolve()), settings, seeds, steps, twin)


def _seeds(value: Any, file: str) -> tuple[int, ...]:
    if not isinstance(value, list) or not value:
        raise ConfigError(file, "seeds", "expected a non-empty list of integers")
    hints = get_type_hints(TrainingConfig)
    meta = dict(next(f for f in dataclasses.fields(TrainingConfig) if f.name == "seed").metadata)
    seeds = tuple(convert(v, hints["seed"], file, f"seeds[{i}]", meta) for i, v in enumerate(value))
    for i, s in enumerate(seeds):
        if s in seeds[:i]:
            raise ConfigError(file, f"seeds[{i}]", f"seed {s} is listed twice")
    return seeds


def _steps(value: Any, file: str, key: str) -> int:
    meta = dict(next(f for f in dataclasses.fields(PpoConfig) if f.name == "total_steps").metadata)
    return int(convert(value, int, file, key, meta))


def _setting(item: Any, sweep_path: Path, key: str) -> Setting:
    file = sweep_path.name
    if not isinstance(item, dict):
        raise ConfigError(file, key, "expected a mapping (name, stage, config, overrides)")
    unknown = sorted(set(item) - set(SETTING_KEYS))
    if unknown:
        known = ", ".join(SETTING_KEYS)
        raise ConfigError(file, f"{key}.{unknown[0]}", f"unknown key (known keys: {known})")
    for k in ("name", "stage", "config"):
        if k not in item:
            raise ConfigError(file, f"{key}.{k}", "missing")
    name = convert(item["name"], str, file, f"{key}.name")
    if not _NAME.fullmatch(name):
        raise ConfigError(
            file, f"{key}.name", f"{name!r}: letters, digits, '_', '.', '-' (a folder name)"
        )
    stage = convert(item["stage"], SweepStage, file, f"{key}.stage")
    cfg = load_training_config(_config_path(item["config"], sweep_path, f"{key}.config"))
    overrides = item.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise ConfigError(file, f"{key}.overrides", "expected a mapping of dotted keys")
    cfg = apply_overrides(cfg, overrides, file, f"{key}.overrides")
    return Setting(name, stage, cfg)


def _config_path(value: Any, sweep_path: Path, key: str) -> Path:
    name = convert(value, str, sweep_path.name, key)
    p = Path(name)
    candidates = [p] if p.is_absolute() else [sweep_path.parent / p, CONFIG_DIR / "training" / p]
    for c in candidates:
        if c.is_file():
            return c
    where = " or ".join(str(c) for c in candidates)
    raise ConfigError(sweep_path.name, key, f"no such training config ({where})")


def flatten(overrides: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """``(dotted key, value)`` pairs of an overrides mapping: ``{a.b: 1}`` and
    ``{a: {b: 1}}`` both give ``("a.b", 1)``."""
    for k, v in overrides.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            yield from flatten(v, key)
        else:
            yield key, v


def apply_overrides(
    cfg: TrainingConfig, overrides: Mapping[str, Any], file: str, key: str
) -> TrainingConfig:
    """``cfg`` with each dotted key set to its value, each checked like the config's own
    keys (type, range); an unknown key is an error naming ``file`` and ``key.<dotted>``."""
    for dotted, value in flatten(overrides):
        cfg = _set(cfg, dotted.split("."), value, file, f"{key}.{dotted}")
    return cfg


def _set(obj: Any, parts: list[str], value: Any, file: str, key: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(obj) if not f.metadata.get("internal")}
    head = parts[0]
    if head not in fields:
        raise ConfigError(file, key, f"unknown key {head!r} (known keys: {', '.join(fields)})")
    if len(parts) == 1:
        hint = get_type_hints(type(obj))[head]
        if dataclasses.is_dataclass(hint):
            raise ConfigError(file, key, "is a section: override its keys (section.key)")
        new = convert(value, hint, file, key, dict(fields[head].metadata))
    else:
        child = getattr(obj, head)
        if not dataclasses.is_dataclass(child):
            raise ConfigError(file, key, f"{head!r} is a value, not a section")
        new = _set(child, parts[1:], value, file, key)
    return dataclasses.replace(obj, **{head: new})


def run_config(cfg: TrainingConfig, seed: int, steps: int | None) -> TrainingConfig:
    """A run's resolved config: ``cfg`` with its seed and (``steps`` not None) every
    stage's step budget set."""
    cfg = dataclasses.replace(cfg, seed=seed)
    if steps is None:
        return cfg
    budget = {"total_steps": steps}
    return dataclasses.replace(
        cfg,
        stage1=dataclasses.replace(cfg.stage1, **budget),
        stage2=dataclasses.replace(cfg.stage2, **budget),
        scratch=dataclasses.replace(cfg.scratch, **budget),
    )


def plan_runs(sweep: Sweep, out: Path, steps: int | None = None, command: str = "") -> list[RunJob]:
    """Settings x seeds, setting-major; ``steps`` (not None) replaces the file's."""
    budget = steps if steps is not None else sweep.steps
    jobs = []
    for s in sweep.settings:
        for seed in sweep.seeds:
            jobs.append(
                RunJob(
                    s.name, seed, s.stage, run_config(s.config, seed, budget),
                    str((out / s.name / f"seed{seed}").resolve()), sweep.twin,
                    f"{command} # setting {s.name}, seed {seed}",
                )
            )  # fmt: skip
    return jobs


# --------------------------------------------------------------------------- one run


def _normalised(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


MAX_RECORD_BYTES = 4 * 1024 * 1024
"""A run's summary.json or twin.json (a few kB); larger is not a record of ours."""


def _read_json(path: Path) -> dict[str, Any] | None:
    """A run's JSON record, or None when it is missing, not a regular file, too large or
    not a JSON object (the run is then not taken as done)."""
    try:
        data = json.loads(read_text(path, MAX_RECORD_BYTES, "run record"))
    except ValueError:  # FileRefused and JSONDecodeError alike
        return None
    return data if isinstance(data, dict) else None


def with_defaults(recorded: Any, defaults: Any) -> Any:
    """``recorded`` (a run's config as its summary holds it) with every key it lacks taken
    from ``defaults``: a key added to the training config after the run was made has its
    default, which is the behaviour the run had (new keys default to the old behaviour)."""
    if not isinstance(recorded, dict) or not isinstance(defaults, dict):
        return recorded
    merged = {k: with_defaults(v, defaults.get(k)) for k, v in recorded.items()}
    for k, v in defaults.items():
        merged.setdefault(k, v)
    return merged


def training_done(job: RunJob) -> dict[str, Any] | None:
    """The run's training summary if it finished with this job's config and stage."""
    from swooper_rt.training.train import config_dict

    folder = Path(job.folder)
    summary = _read_json(folder / SUMMARY)
    if summary is None or not (folder / "policy.npz").is_file():
        return None
    if summary.get("stage") != job.stage:
        return None
    defaults = _normalised(config_dict(TrainingConfig()))
    if with_defaults(summary.get("config"), defaults) != _normalised(config_dict(job.config)):
        return None
    return summary


def file_sha256(path: Path) -> str | None:
    """The sha256 of a policy file's bytes (None if it is refused: not a regular file, too
    large)."""
    from swooper_rt.control.policy import MAX_POLICY_BYTES

    try:
        return hashlib.sha256(read_bytes(path, MAX_POLICY_BYTES, "policy")).hexdigest()
    except FileRefused:
        return None


def twin_done(job: RunJob) -> dict[str, Any] | None:
    """The run's twin result if it was flown with this policy file and these settings."""
    folder = Path(job.folder)
    data = _read_json(folder / TWIN)
    policy = folder / "policy.npz"
    if data is None or not policy.is_file():
        return None
    if data.get("twin") != dataclasses.asdict(job.twin):
        return None
    sha = file_sha256(policy)
    if sha is None or data.get("policy_sha256") != sha:
        return None
    return data


def is_finished(job: RunJob) -> bool:
    return training_done(job) is not None and (job.twin.trials == 0 or twin_done(job) is not None)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON so that a reader finds the old file, the new one or none: never half."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str))
    os.replace(tmp, path)


def fly_twin(job: RunJob) -> dict[str, Any]:
    """Fly the run's policy in the twin (in this process) and write ``twin.json``."""
    from swooper_rt.app import choose_pilot
    from swooper_rt.config import default_config_path, load_config
    from swooper_rt.evaluation.runner import plan_trials, run_trials, summarize
    from swooper_rt.evaluation.sets import load_scenario_set, unique_names

    folder = Path(job.folder)
    policy = folder / "policy.npz"
    choice = choose_pilot(load_config(default_config_path(True)), "policy", str(policy))
    if choice.error or choice.pilot is None:
        raise ValueError(f"the twin refuses {policy}: {choice.error}")
    scenarios = load_scenario_set(job.twin.scenarios)
    plan = plan_trials(
        scenarios, unique_names(scenarios), job.twin.trials, job.twin.seed, ["policy"],
        policy_file=str(policy),
    )  # fmt: skip
    records = run_trials(plan, workers=1, progress=False)
    summary = summarize(records)
    data = {
        "twin": dataclasses.asdict(job.twin),
        "policy_sha256": file_sha256(policy),
        "summary": summary,
    }
    write_json_atomic(folder / TWIN, data)
    return data


def run_job(job: RunJob) -> RunResult:
    """Train (unless finished before) and fly one run; never raises: a failure is a
    :class:`RunResult` with ``error`` and the traceback in the run's ``error.txt``."""
    t0 = time.monotonic()
    folder = Path(job.folder)
    status = RunStatus.SKIPPED
    try:
        if training_done(job) is None:
            from swooper_rt.training.train import train

            if folder.exists():
                shutil.rmtree(folder)
            train(job.config, job.stage, folder, False, None, job.command)
            status = RunStatus.TRAINED
        if job.twin.trials and twin_done(job) is None:
            fly_twin(job)
            if status is RunStatus.SKIPPED:
                status = RunStatus.FLOWN
        (folder / ERROR).unlink(missing_ok=True)
        return finished_result(job, status, time.monotonic() - t0)
    except Exception as exc:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / ERROR).write_text(traceback.format_exc())
        return failed_result(job, f"{type(exc).__name__}: {exc}", time.monotonic() - t0)


def finished_result(job: RunJob, status: RunStatus, elapsed_s: float = 0.0) -> RunResult:
    """The result of a run whose files are complete, read back from them."""
    summary = training_done(job) or {}
    last = (summary.get("last") or [{}])[-1]
    success = last.get("success_rate")
    twin = (twin_done(job) or {}).get("summary") if job.twin.trials else None
    return RunResult(
        job.setting, job.seed, job.stage, job.folder, status,
        steps=int(summary.get("steps", 0)),
        train_success=None if success in (None, "") else float(success),
        twin_successes=None if twin is None else int(twin["successes"]),
        twin_trials=None if twin is None else int(twin["trials"]),
        elapsed_s=elapsed_s,
    )  # fmt: skip


def failed_result(job: RunJob, error: str, elapsed_s: float = 0.0) -> RunResult:
    return RunResult(
        job.setting, job.seed, job.stage, job.folder, RunStatus.FAILED, elapsed_s=elapsed_s,
        error=error,
    )  # fmt: skip


def progress_line(k: int, n: int, r: RunResult) -> str:
    """One line per run: setting, seed, stage, steps, success, elapsed."""
    head = f"[{k}/{n}] {r.setting} seed {r.seed} (stage {r.stage}):"
    if r.status is RunStatus.FAILED:
        return f"{head} FAILED after {r.elapsed_s:.1f} s: {r.error} ({r.folder}/{ERROR})"
    success = "-" if r.train_success is None else f"{r.train_success:.2f}"
    twin = "" if r.twin_trials is None else f", twin {r.twin_successes}/{r.twin_trials}"
    return (
        f"{head} {r.status.value}, {r.steps:,} steps, training success {success}{twin},"
        f" {r.elapsed_s:.1f} s"
    )


# --------------------------------------------------------------------------- the grid


def run_sweep(
    jobs: list[RunJob],
    address: str | None = None,
    max_parallel: int | None = None,
    serial: bool = False,
    echo: Any = print,
) -> list[RunResult]:
    """Run every job not finished before: on Ray (local instance or ``address``) or, with
    ``serial``, one after another here. ``echo`` gets a line per run as it ends; results
    come back in job order."""
    from swooper_rt import distributed

    results: dict[int, RunResult] = {}
    todo = []
    for i, job in enumerate(jobs):
        if is_finished(job):
            results[i] = finished_result(job, RunStatus.SKIPPED)
            echo(progress_line(len(results), len(jobs), results[i]))
        else:
            todo.append(i)
    if not todo:
        return [results[i] for i in range(len(jobs))]
    if serial:
        for i in todo:
            results[i] = run_job(jobs[i])
            echo(progress_line(len(results), len(jobs), results[i]))
        return [results[i] for i in range(len(jobs))]
    local = distributed.is_local(address)
    at_once = max_parallel
    if local and at_once is None:
        at_once = os.cpu_count() or 1
    with distributed.ray_session(address, at_once if local else None):
        items = [jobs[i] for i in todo]
        for o in distributed.run_unordered(run_job, items, at_once):
            i = todo[o.index]
            results[i] = o.value if not o.error else failed_result(jobs[i], o.error)
            echo(progress_line(len(results), len(jobs), results[i]))
    return [results[i] for i in range(len(jobs))]


# --------------------------------------------------------------------------- Fig. 4 and the CLI


def gather(
    jobs: list[RunJob], out: Path, results_dir: Path | None = None
) -> tuple[list[Path], list[dict[str, Any]]]:
    """The Fig. 4 files of the finished runs, in ``out`` (and copied to ``results_dir``);
    returns their paths and the twin summary per setting."""
    from swooper_rt.training import fig4

    rows: list[dict[str, Any]] = []
    twin: list[dict[str, Any]] = []
    for job in jobs:
        if training_done(job) is None:
            continue
        run = fig4.RunFiles(job.setting, job.seed, Path(job.folder))
        try:
            rows += fig4.curve_rows(run)
        except FileRefused as exc:
            print(f"sweep: {exc}: its curve is left out of fig4")
        flown = twin_done(job) if job.twin.trials else None
        if flown is not None:
            twin.append(fig4.twin_row(run, flown["summary"]))
    paths = fig4.write_fig4(rows, twin, out)
    if results_dir is not None:
        results_dir.mkdir(parents=True, exist_ok=True)
        paths += [Path(shutil.copy(p, results_dir / p.name)) for p in list(paths)]
    return paths, fig4.twin_summary(twin)


def default_out(sweep_file: str | Path) -> Path:
    """``runs/<sweep file's stem>`` in the working directory."""
    return Path("runs") / Path(sweep_file).stem


def sweep_main(
    sweep_file: str,
    out: str | None,
    address: str | None,
    max_parallel: int | None,
    steps: int | None,
    results: str | None,
    serial: bool,
    command: str,
) -> int:
    """``swooper-rt train --sweep``: 0 every run finished, 1 a run failed; ConfigError
    (exit 2) before anything trains."""
    from swooper_rt.training import fig4

    if max_parallel is not None and max_parallel < 1:
        raise ConfigError("--max-parallel", "", "expected a positive number of runs")
    if steps is not None:
        _steps(steps, "--steps", "")
    if serial and address is not None:
        raise ConfigError("--serial", "", "runs here, one after another: drop --address")
    from swooper_rt import distributed

    if not serial and not distributed.ray_available():
        raise ConfigError("--sweep", "", "needs Ray: pip install 'swooper-rt[sweep]' (or --serial)")
    if not distributed.is_local(address):
        distributed.check_reachable(str(address), "--address")
    from swooper_rt.evaluation.cli import check_out_dir

    sweep = load_sweep(sweep_file)
    folder = check_out_dir(str(Path(out) if out else default_out(sweep_file)))
    if results:
        check_out_dir(results)
    jobs = plan_runs(sweep, folder, steps, command)
    done = sum(1 for j in jobs if is_finished(j))
    where = (
        "here, one after another" if serial
        else f"Ray at {address}" if not distributed.is_local(address)
        else f"a local Ray, {max_parallel or os.cpu_count() or 1} at once"
    )  # fmt: skip
    print(
        f"sweep {Path(sweep_file).name}: {len(sweep.settings)} settings x {len(sweep.seeds)}"
        f" seeds = {len(jobs)} runs into {folder}/ ({done} finished before), {where}",
        flush=True,
    )
    t0 = time.monotonic()
    results_list = run_sweep(
        jobs, address, max_parallel, serial, lambda line: print(line, flush=True)
    )
    failed = [r for r in results_list if r.status is RunStatus.FAILED]
    paths, summary = gather(jobs, folder, Path(results) if results else None)
    print(f"sweep: {len(jobs) - len(failed)} of {len(jobs)} runs finished in "
          f"{time.monotonic() - t0:.1f} s; wrote {', '.join(str(p) for p in paths)}")  # fmt: skip
    if summary:
        print(fig4.summary_table(summary))
    for r in failed:
        print(f"sweep: FAILED {r.setting} seed {r.seed}: {r.error}")
    return 1 if failed else 0
