"""Many lockstep HIL missions: trials, the process pool that flies them, and their aggregate.

A :class:`Trial` is everything one mission needs, picklable, so a worker
process (``concurrent.futures.ProcessPoolExecutor``) loads the config itself
and calls :func:`~swooper_rt.hil.runner.run_mission`. Seeds derive from
``(seed, scenario index, trial index)`` only, so the same trial flown by two
controllers (``--compare``) meets the same twin and the same perturbations.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

import numpy as np

from swooper_rt.config import Config, default_config_path, find_config, load_config
from swooper_rt.evaluation.faults import FaultInjector, FaultSpec, end_state
from swooper_rt.evaluation.randomize import (
    NOMINAL_RANGES,
    Randomization,
    randomized_scenario,
    trial_seeds,
)
from swooper_rt.hil.scenario import Scenario
from swooper_rt.stopping import STOP_SIGNALS


@dataclass(frozen=True)
class Trial:
    """One mission of an evaluation."""

    scenario: Scenario
    label: str
    """Row of the tables this trial counts in (scenario name, fault label, ...)."""
    index: int
    seed: int
    """Twin seed."""
    controller: str
    policy_file: str | None = None
    config_path: str | None = None
    swoop_speed_mps: float | None = None
    """Classical pilot's swoop speed (None: its default)."""
    fault: FaultSpec | None = None
    group: str = ""
    """Free tag for the report (e.g. the sweep value)."""


def plan_trials(
    scenarios: Sequence[Scenario],
    labels: Sequence[str],
    trials: int,
    seed: int,
    controllers: Sequence[str],
    *,
    randomize: bool = True,
    randomization: Randomization = NOMINAL_RANGES,
    policy_file: str | None = None,
    config_path: str | None = None,
    swoop_speeds: Sequence[float | None] = (None,),
    fault: FaultSpec | None = None,
) -> list[Trial]:
    """The trials of a run: scenarios x swoop speeds x trials x controllers.

    The randomised scenario and twin seed of trial ``i`` of scenario ``j`` depend only on
    ``(seed, j, i)``, not on the controller or the swoop speed.
    """
    out: list[Trial] = []
    for j, (sc, label) in enumerate(zip(scenarios, labels, strict=True)):
        for i in range(trials):
            twin_seed, gen = trial_seeds(seed, j, i)
            flown = randomized_scenario(sc, gen, randomization) if randomize else sc
            for speed in swoop_speeds:
                for c in controllers:
                    out.append(
                        Trial(
                            flown,
                            label,
                            i,
                            twin_seed,
                            c,
                            policy_file if c == "policy" else None,
                            config_path,
                            speed,
                            fault,
                            "" if speed is None else f"{speed:g}",
                        )
                    )
    return out


_CONFIGS: dict[str, Config] = {}


def _config(path: str | None) -> Config:
    key = path or ""
    if key not in _CONFIGS:
        _CONFIGS[key] = load_config(find_config(path) if path else default_config_path(True))
    return _CONFIGS[key]


def _swoop_speed_setter(speed: float) -> Callable[[Any, Any], None]:
    def setup(rt: Any, twin: Any) -> None:
        if rt.core.pilot is not None and hasattr(rt.core.pilot, "speed"):
            rt.core.pilot.speed = speed

    return setup


def _summarise_perturbations(sc: Scenario) -> dict[str, Any]:
    p = sc.spec.perturbations
    return {
        "mass_factor": round(p.mass_factor, 4),
        "thrust_gain_factor": round(p.thrust_gain_factor, 4),
        "command_latency_s": None if p.command_latency_s is None else round(p.command_latency_s, 4),
        "mocap_noise_m": None if p.mocap_noise_m is None else round(p.mocap_noise_m, 5),
        "mocap_latency_s": None if p.mocap_latency_s is None else round(p.mocap_latency_s, 4),
    }


def run_trial(trial: Trial) -> dict[str, Any]:
    """Fly one trial (in whatever process) and return its flat result record."""
    from swooper_rt.hil.runner import run_mission

    cfg = _config(trial.config_path)
    hooks: list[Callable[[Any, Any], None]] = []
    if trial.swoop_speed_mps is not None:
        hooks.append(_swoop_speed_setter(trial.swoop_speed_mps))
    injector = FaultInjector(trial.fault) if trial.fault is not None else None
    if injector is not None:
        hooks.append(injector)

    def setup(rt: Any, twin: Any) -> None:
        for h in hooks:
            h(rt, twin)

    result = run_mission(
        cfg, trial.scenario, trial.seed, trial.controller, trial.policy_file, setup=setup
    ).to_json()
    killed = trial.fault is not None and trial.fault.kind == "kill"
    state = end_state(result, killed)
    rec: dict[str, Any] = {
        "label": trial.label,
        "scenario": trial.scenario.name,
        "index": trial.index,
        "group": trial.group,
        "controller": trial.controller,
        "swoop_speed_mps": trial.swoop_speed_mps,
        "object": trial.scenario.obj.name,
        "object_yaw_deg": trial.scenario.spec.object_yaw_deg,
        "perturbations": _summarise_perturbations(trial.scenario),
        "end_state": state,
        "uncontrolled_crash": state == "crashed",
        **{k: v for k, v in result.items() if k not in ("events", "scenario", "controller")},
        "controller_name": result["controller"],
    }
    if trial.fault is not None and injector is not None:
        expected = trial.fault.expected_for(trial.controller)
        rec["fault"] = trial.fault.label
        rec["fault_kind"] = trial.fault.kind
        rec["fault_started"] = injector.started
        rec["expected"] = expected
        rec["rides_out"] = trial.fault.rides_out
        # a trial whose fault never happened (its phase never came) is not judged: None
        rec["as_expected"] = (
            trial.fault.as_expected(trial.controller, state, str(result["max_safety_level"]))
            if injector.started
            else None
        )
        rec["fault_log"] = injector.log
    if not result["success"] or trial.fault is not None:
        rec["events"] = result["events"]
    return rec


class EvaluationStopped(Exception):
    """SIGTERM or SIGINT stopped an evaluation; ``done`` of ``total`` trials had finished."""

    def __init__(self, signal_name: str, done: int, total: int) -> None:
        super().__init__(f"stopped by {signal_name} after {done} of {total} missions")
        self.signal_name = signal_name
        self.done = done
        self.total = total


@contextlib.contextmanager
def _signals_stop(done: Callable[[], int], total: int) -> Iterator[None]:
    """SIGTERM and SIGINT raise :class:`EvaluationStopped` in this (main) thread while
    inside, then the previous handlers are back. (A mission flown in this process takes
    the signals over while it flies, as the runtime does: it lands, and its record says
    ``stopped_by``.)"""

    def stop(signum: int, frame: Any) -> None:
        raise EvaluationStopped(signal.Signals(signum).name, done(), total)

    try:
        previous = {s: signal.signal(s, stop) for s in STOP_SIGNALS}
    except ValueError:  # not the main thread: leave the signals alone
        yield
        return
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run_trials(
    trials: Sequence[Trial],
    workers: int = 2,
    progress: bool = True,
    desc: str = "eval",
    ray_address: str | None = None,
) -> list[dict[str, Any]]:
    """Fly all trials (in a pool of ``workers`` processes; 1 = in this process; or, with
    ``ray_address``, as Ray tasks: ``"local"`` a Ray of ``workers`` CPUs here, else an
    existing cluster), results in trial order. A progress bar goes to stderr. SIGTERM or
    SIGINT stops it: :class:`EvaluationStopped` (no further trial starts; workers' trials
    are cancelled)."""
    bar = _progress(len(trials), desc) if progress else None
    results: list[dict[str, Any] | None] = [None] * len(trials)

    def done() -> int:
        return sum(r is not None for r in results)

    try:
        if ray_address is not None:
            from swooper_rt import distributed

            with distributed.ray_session(ray_address, workers, "--ray"):
                for o in distributed.run_unordered(run_trial, trials):
                    if o.error:
                        raise RuntimeError(f"trial {o.index} failed on Ray: {o.error}")
                    results[o.index] = o.value
                    if bar is not None:
                        bar.update(1)
        elif workers <= 1:
            for i, t in enumerate(trials):
                with _signals_stop(done, len(trials)):  # per trial: a mission resets them
                    rec = run_trial(t)
                results[i] = rec
                if bar is not None:
                    bar.update(1)
                if rec.get("stopped_by"):  # the signal came while the mission flew
                    raise EvaluationStopped(rec["stopped_by"], done(), len(trials))
        else:
            pool = ProcessPoolExecutor(
                max_workers=workers, mp_context=_pool_context(), initializer=_worker_signals
            )
            try:
                with _signals_stop(done, len(trials)):
                    futures = {pool.submit(run_trial, t): i for i, t in enumerate(trials)}
                    for f in as_completed(futures):
                        results[futures[f]] = f.result()
                        if bar is not None:
                            bar.update(1)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        if bar is not None:
            bar.close()
    return [r for r in results if r is not None]


def _worker_signals() -> None:
    """A pool worker leaves SIGINT (a Ctrl-C reaches the whole process group) to the
    evaluation's process, which stops and cancels what has not started."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _pool_context() -> Any:
    """The pool's start method: the platform's, but ``spawn`` while this process is
    connected to Ray (a child forked from Ray's gRPC threads crashes when it exits)."""
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        import multiprocessing

        return multiprocessing.get_context("spawn")
    return None


def _progress(total: int, desc: str) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, file=sys.stderr, unit="mission", leave=False)


# --------------------------------------------------------------------------- aggregation


def _mean(values: Iterable[float | None]) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))


def aggregate(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts and means of a set of trial records (one controller or all)."""
    n = len(records)
    k = sum(1 for r in records if r["success"])
    lo, hi = wilson_interval(k, n)
    out: dict[str, Any] = {
        "trials": n,
        "successes": k,
        "success_rate": k / n if n else 0.0,
        "success_ci95": [round(lo, 4), round(hi, 4)],
        "grasps": sum(1 for r in records if r["grasped"]),
        "mean_grasp_speed_mps": _mean(r["grasp_speed_mps"] for r in records if r["success"]),
        "mean_grasp_speed_all_mps": _mean(r["grasp_speed_mps"] for r in records),
        "mean_grasp_error_m": _mean(r["grasp_position_error_m"] for r in records),
        "crashes": sum(1 for r in records if r["crashed"]),
        "uncontrolled_crashes": sum(1 for r in records if r["uncontrolled_crash"]),
        "mean_mission_time_s": _mean(r["mission_time_s"] for r in records),
    }
    if any("fault" in r for r in records):
        out["injected"] = sum(1 for r in records if r.get("fault_started"))
        out["as_expected"] = sum(1 for r in records if r.get("as_expected"))
        states: dict[str, int] = {}
        for r in records:
            states[r["end_state"]] = states.get(r["end_state"], 0) + 1
        out["end_states"] = states
    return out


def group_by(records: Sequence[dict[str, Any]], *keys: str) -> dict[tuple, list[dict[str, Any]]]:
    """Records grouped by the values of ``keys``, groups in first-seen order."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    return groups


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The ``--json`` object: totals, ``per_scenario`` rows and, with several controllers,
    ``per_controller``."""
    out = aggregate(records)
    rows = []
    for (label, controller, group), rs in group_by(records, "label", "controller", "group").items():
        a = aggregate(rs)
        row = {"scenario": label, "controller": controller, **a}
        if group:
            row["group"] = group
        rows.append(row)
    out["per_scenario"] = rows
    controllers = sorted({r["controller"] for r in records})
    if len(controllers) > 1:
        out["per_controller"] = {
            c: aggregate([r for r in records if r["controller"] == c]) for c in controllers
        }
    return out
