#!/usr/bin/env python3
"""Benchmarks of the runtime, against baselines in the same run (docs/performance.md).

python tools/bench.py [--quick] [--json] [--realtime-s 12]

- policy inference: the runtime's NumPy MLP vs Stable-Baselines3 ``predict`` of the same
  weights vs the same network in torch (median, p99, us per call, single observation);
- tick compute: ``FlightCore.step`` replaying the inputs recorded from a lockstep HIL mission
  (classical pilot, and the same with a random-weight policy), p50/p99/max;
- tick-to-wire: tick start -> ``FlightCore.step`` -> SET_RAW_RC frame encoded -> written to a
  pty through pyserial (the link's wait for its next RC slot is not included), p50/p99;
- realtime HIL (wall clock counted from 0, see ``bench_realtime``, 30 Hz): p99
  |period - 33.3 ms|, CPU (whole process: daemon and the pybullet twin; and the control
  tick's own share) and RSS;
- lockstep HIL real-time factor;
- MSP codec: SET_RAW_RC encode and RAW_IMU reply parse, swooper_rt.betaflight.msp vs YAMSPy.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from swooper_rt.config import default_config_path, load_config  # noqa: E402
from swooper_rt.control.contract import ACT_DIM, OBS_DIM, ActionScaling  # noqa: E402


def percentiles_us(samples_s: list[float]) -> dict[str, float]:
    """Median, p99 and max of durations given in seconds, in microseconds."""
    a = np.asarray(samples_s) * 1e6
    return {
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def time_calls(fn: Callable[[], Any], n: int, warmup: int = 200) -> dict[str, float]:
    """Per-call wall time of ``fn`` over ``n`` calls (us)."""
    for _ in range(warmup):
        fn()
    clock = time.perf_counter
    out = []
    for _ in range(n):
        t0 = clock()
        fn()
        out.append(clock() - t0)
    return percentiles_us(out)


# --------------------------------------------------------------------------- policy


class _Spaces:
    """A gymnasium environment shell with the runtime's observation and action spaces."""

    def __new__(cls) -> Any:
        import gymnasium as gym

        class Shell(gym.Env):
            observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
            action_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)

            def reset(self, *, seed: int | None = None, options: dict | None = None):
                super().reset(seed=seed)
                return np.zeros(OBS_DIM, np.float32), {}

            def step(self, action: np.ndarray):
                return np.zeros(OBS_DIM, np.float32), 0.0, True, False, {}

        return Shell()


def bench_policy(n: int) -> dict[str, Any]:
    """NumPy MLP vs SB3 predict vs torch on the same weights (SB3 PPO, 2x64 tanh); and the
    bundled policy, whose observation normalisation adds three array operations."""
    from swooper_rt.control.policy import bundled_policy_path, load_policy, save_policy

    out: dict[str, Any] = {}
    obs = np.random.default_rng(0).normal(size=OBS_DIM)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.npz"
        model = None
        try:
            import torch
            import torch.nn as nn
            from stable_baselines3 import PPO

            from swooper_rt.training.export import export_model

            torch.set_num_threads(1)
            kwargs = {"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": nn.Tanh}
            model = PPO("MlpPolicy", _Spaces(), policy_kwargs=kwargs, device="cpu", seed=0)
            export_model(model, path, ActionScaling(), provenance={"tool": "tools/bench.py"})
        except ImportError:
            rng = np.random.default_rng(0)
            dims = [OBS_DIM, 64, 64, ACT_DIM]
            ws = [rng.normal(0, 0.3, (dims[i + 1], dims[i])) for i in range(3)]
            bs = [rng.normal(0, 0.1, dims[i + 1]) for i in range(3)]
            save_policy(path, ws, bs, ActionScaling(), {"tool": "tools/bench.py (random)"})
        policy = load_policy(path)
    out["policy"] = time_calls(lambda: policy(obs), n)
    bundled = load_policy(bundled_policy_path())  # the one that flies: with VecNormalize
    out["bundled"] = time_calls(lambda: bundled(obs), n)
    if model is not None:
        import torch

        obs32 = obs.astype(np.float32)
        out["sb3_predict"] = time_calls(lambda: model.predict(obs32, deterministic=True), n // 4)
        pol = model.policy
        x = torch.as_tensor(obs32).unsqueeze(0)

        def torch_forward() -> Any:
            with torch.no_grad():
                return pol.action_net(pol.mlp_extractor.forward_actor(x))

        out["torch"] = time_calls(torch_forward, n // 2)
        ref = model.predict(obs32, deterministic=True)[0]
        out["max_abs_diff_vs_sb3"] = float(np.max(np.abs(np.clip(policy(obs), -1, 1) - ref)))
    return out


# --------------------------------------------------------------------------- ticks


def record_mission_inputs(cfg: Any) -> tuple[list[tuple], Any]:
    """Inputs of every ``FlightCore.step`` of one lockstep mission (table1_a, classical)."""
    from swooper_rt.hil.runner import run_mission
    from swooper_rt.hil.scenario import find_scenario, load_scenario

    calls: list[tuple] = []

    class Recording:
        """The loop's core, recording each step's inputs."""

        def __init__(self, core: Any) -> None:
            self._core = core

        def step(self, t, mocap, imu, status, width, overrun=False):  # type: ignore[no-untyped-def]
            calls.append((t, list(mocap), list(imu), status, width, overrun))
            return self._core.step(t, mocap, imu, status, width, overrun)

        def __getattr__(self, name: str) -> Any:
            return getattr(self._core, name)

    def setup(rt: Any, twin: Any) -> None:
        rt.loop.core = Recording(rt.core)

    result = run_mission(cfg, load_scenario(find_scenario("table1_a")), 0, "classical", setup=setup)
    return calls, result


def fresh_core(cfg: Any, controller: str, policy_file: str | None = None) -> Any:
    from swooper_rt.app import choose_pilot, with_controller
    from swooper_rt.control.core import FlightCore

    cfg = with_controller(cfg, controller)
    choice = choose_pilot(cfg, controller, policy_file)
    return FlightCore(cfg, choice.pilot, choice.scaling, choice.policy_ok, auto=True)


def replay_ticks(core: Any, calls: list[tuple]) -> list[float]:
    clock = time.perf_counter
    out = []
    for t, mocap, imu, status, width, overrun in calls:
        t0 = clock()
        core.step(t, mocap, imu, status, width, overrun)
        out.append(clock() - t0)
    return out


def random_policy_file(folder: Path) -> str:
    from swooper_rt.control.policy import save_policy

    rng = np.random.default_rng(1)
    dims = [OBS_DIM, 64, 64, ACT_DIM]
    ws = [rng.normal(0, 0.3, (dims[i + 1], dims[i])) for i in range(3)]
    bs = [rng.normal(0, 0.1, dims[i + 1]) for i in range(3)]
    p = folder / "random.npz"
    save_policy(p, ws, bs, ActionScaling(), {"tool": "tools/bench.py (random weights)"})
    return str(p)


def bench_ticks(cfg: Any, calls: list[tuple], repeats: int) -> dict[str, Any]:
    """Tick compute over ``repeats`` replays (classical pilot, and a random-weight policy):
    percentiles of every tick of every replay, and the p99 over ticks of each tick's
    median across the replays (what the tick costs, without this machine's interrupt and
    steal hits, which land on a different tick in each replay)."""
    out: dict[str, Any] = {"ticks_per_mission": len(calls)}
    runs = [replay_ticks(fresh_core(cfg, "classical"), calls) for _ in range(repeats)]
    out["classical"] = percentiles_us([x for run in runs for x in run])
    per_tick = np.median(np.asarray(runs), axis=0)
    out["classical"]["per_tick_median_p99"] = float(np.percentile(per_tick, 99)) * 1e6
    with tempfile.TemporaryDirectory() as tmp:
        pf = random_policy_file(Path(tmp))
        samples = []
        for _ in range(repeats):
            samples += replay_ticks(fresh_core(cfg, "policy", pf), calls)
    out["policy"] = percentiles_us(samples)
    return out


def bench_machine_floor(target_us: float, n: int) -> dict[str, float]:
    """The same percentiles for a fixed piece of work as long as the tick's median (a
    float loop, sized here): how much of a p99 this machine's interrupts and steal add to
    any ``target_us`` of compute."""

    def work(k: int) -> float:
        s = 0.0
        for i in range(k):
            s += i * 0.5
        return s

    clock = time.perf_counter
    k = 1000
    for _ in range(3):  # size the loop to the target
        t0 = clock()
        work(k)
        k = max(1, int(k * target_us * 1e-6 / max(clock() - t0, 1e-9)))
    out = []
    for _ in range(n):
        t0 = clock()
        work(k)
        out.append(clock() - t0)
    return percentiles_us(out)


def bench_machine_interruptions(seconds: float, tick_us: float) -> dict[str, float]:
    """How often this machine takes the CPU away from a running thread: spin on the clock
    for ``seconds`` and count the gaps between consecutive reads (a read takes well under
    1 us, so a longer gap is an interrupt, the hypervisor or another task). ``hit_percent``:
    the share of ``tick_us``-long windows a gap of more than 20 us lands in (rate x length),
    i.e. of ticks that cost at least 20 us more than their compute; once it passes 1 %, no
    tick p99 here is below its median + 20 us."""
    clock = time.perf_counter_ns
    bounds_us = (10, 20, 50, 100)
    counts = dict.fromkeys(bounds_us, 0)
    lost_ns = 0
    end = clock() + int(seconds * 1e9)
    last = clock()
    while last < end:
        now = clock()
        gap = now - last
        last = now
        if gap > 3000:
            lost_ns += gap
            for b in bounds_us:
                if gap > b * 1000:
                    counts[b] += 1
    out = {f"gaps_per_s_over_{b}us": counts[b] / seconds for b in bounds_us}
    out["lost_percent"] = 100.0 * lost_ns / (seconds * 1e9)
    out["hit_percent"] = 100.0 * out["gaps_per_s_over_20us"] * tick_us * 1e-6
    return out


TICK_STAGES: tuple[tuple[str, str, str], ...] = (
    ("estimator: samples in (gates, Kalman)", "estimator", "ingest"),
    ("estimator: state out", "estimator", "estimate"),
    ("estimator: object out", "estimator", "object_estimate"),
    ("inertial tracker", "inertial", "track"),
    ("arming check", "core", "arm_check"),
    ("safety supervisor", "supervisor", "assess"),
    ("mission", "mission", "step"),
    ("observation, pilot / fallback / blind descent", "core", "_fly"),
    ("OTE update", "ote", "update"),
    ("RC encode", "encoder", "encode"),
)
"""Stages of ``FlightCore.step`` timed by :func:`bench_tick_stages`: (label, owner, method)."""


def bench_tick_stages(cfg: Any, calls: list[tuple], repeats: int) -> dict[str, float]:
    """Mean microseconds per tick spent in each stage of ``FlightCore.step`` (classical
    pilot, same replay as :func:`bench_ticks`), and the rest of ``step`` (observation,
    command assembly, result record). Each stage is wrapped in a timer, which adds
    ~0.1-0.3 us per call: the stages add up to a little more than the plain tick."""
    clock = time.perf_counter
    spent: dict[str, float] = {label: 0.0 for label, _, _ in TICK_STAGES}
    total = 0.0
    ticks = 0
    for _ in range(repeats):
        core = fresh_core(cfg, "classical")
        owners = {"core": core, "estimator": core.estimator, "inertial": core.inertial,
                  "supervisor": core.supervisor, "mission": core.mission, "ote": core.ote,
                  "encoder": core.encoder}  # fmt: skip
        for label, owner, method in TICK_STAGES:
            obj = owners[owner]
            fn = getattr(obj, method)

            def timed(*a: Any, _fn: Any = fn, _label: str = label, **k: Any) -> Any:
                t0 = clock()
                try:
                    return _fn(*a, **k)
                finally:
                    spent[_label] += clock() - t0

            setattr(obj, method, timed)
        for t, mocap, imu, status, width, overrun in calls:
            t0 = clock()
            core.step(t, mocap, imu, status, width, overrun)
            total += clock() - t0
            ticks += 1
    out = {label: 1e6 * v / ticks for label, v in spent.items()}
    # every stage runs inside step (arm_check inside the mission stage's caller)
    out["rest of step"] = 1e6 * total / ticks - sum(out.values())
    out["whole step (timed stages)"] = 1e6 * total / ticks
    return out


def child_ticks(calls: list[tuple], quick: bool) -> dict[str, Any]:
    """Tick compute, replayed in a fresh child process, away from this process's torch and
    pybullet (the daemon imports neither): plain replays, the stage breakdown, the tick after
    idle, the machine's interruptions and the daemon alone on fake drivers."""
    import pickle
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        inputs = Path(tmp) / "calls.pickle"
        inputs.write_bytes(pickle.dumps(plain_calls(calls)))
        argv = [sys.executable, __file__, "--replay-ticks", str(inputs)] + ["--quick"] * quick
        out = subprocess.run(argv, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def plain_calls(calls: list[tuple]) -> list[tuple]:
    """Recorded step inputs as plain values (tuples, not sample classes, so the child reads
    them whatever the classes hold); :func:`sample_calls` builds the samples again."""
    out = []
    for t, mocap, imu, status, width, overrun in calls:
        poses = [
            (p.body, p.t, p.t_source, p.position, p.quaternion, p.quality, p.seq) for p in mocap
        ]
        imus = [astuple_shallow(s) for s in imu]
        st = None if status is None else astuple_shallow(status)
        out.append((t, poses, imus, st, width, overrun))
    return out


def astuple_shallow(obj: Any) -> tuple:
    """A dataclass instance's field values, in order (not copied)."""
    return tuple(getattr(obj, f.name) for f in fields(obj))


def sample_calls(plain: list[tuple]) -> list[tuple]:
    """The step inputs of :func:`plain_calls`, as samples again."""
    from swooper_rt.samples import FcStatus, ImuSample, PoseSample

    return [
        (t, [PoseSample(*p) for p in poses], [ImuSample(*s) for s in imus],
         None if st is None else FcStatus(*st), width, overrun)
        for t, poses, imus, st, width, overrun in plain
    ]  # fmt: skip


def bench_paced_ticks(cfg: Any, calls: list[tuple], every: int) -> dict[str, float]:
    """Tick compute as the loop runs it: the same replay, but every ``every``-th tick is
    timed after one control period of idle (``time.sleep``), as a 30 Hz loop waits for its
    deadline; the ticks between run back to back, untimed (the state goes on as recorded).
    What the idle costs the next tick depends on the machine: here (a VM) the host runs
    other work on the core meanwhile and the tick starts with cold caches."""
    core = fresh_core(cfg, "classical")
    period = 1.0 / cfg.control.rate_hz
    clock = time.perf_counter
    out = []
    for k, (t, mocap, imu, status, width, overrun) in enumerate(calls):
        if k % every:
            core.step(t, mocap, imu, status, width, overrun)
            continue
        time.sleep(period)
        t0 = clock()
        core.step(t, mocap, imu, status, width, overrun)
        out.append(clock() - t0)
    return percentiles_us(out)


def bench_paced_ticks_with_latency_request(
    cfg: Any, calls: list[tuple], every: int
) -> dict[str, Any] | None:
    """:func:`bench_paced_ticks` while holding the daemon's CPU wake-up latency request
    (``realtime.cpu_latency_us`` = 0, swooper_rt/realtime.py); None where the host refuses
    it (no write access to /dev/cpu_dma_latency)."""
    from swooper_rt.realtime import CpuLatencyRequest

    req = CpuLatencyRequest(0)
    if req.acquire() is not None:
        return None
    try:
        return bench_paced_ticks(cfg, calls, every)
    finally:
        req.release()


def _replay_child(calls: list[tuple], quick: bool) -> dict[str, Any]:
    cfg = load_config(default_config_path(True))
    ticks = bench_ticks(cfg, calls, 1 if quick else 5)
    return {
        "tick_bench": ticks,
        "machine_floor": bench_machine_floor(ticks["classical"]["median"], 200 if quick else 2200),
        "tick_paced": bench_paced_ticks(cfg, calls, 20 if quick else 3),
        "tick_paced_latency": bench_paced_ticks_with_latency_request(
            cfg, calls, 20 if quick else 3
        ),
        "machine_interruptions": bench_machine_interruptions(
            0.2 if quick else 2.0, ticks["classical"]["median"]
        ),
        "realtime_daemon": bench_realtime_daemon(cfg, 1.0 if quick else 10.0),
        "tick_stages_us": bench_tick_stages(cfg, calls, 1 if quick else 3),
    }


def bench_tick_to_wire(cfg: Any, calls: list[tuple], repeats: int) -> dict[str, Any]:
    """Tick start to SET_RAW_RC bytes written into a pty (pyserial on the slave side)."""
    import pty

    import serial

    from swooper_rt.betaflight import msp

    master, slave = pty.openpty()
    port = serial.Serial(os.ttyname(slave), 115200, timeout=0, write_timeout=1)
    clock = time.perf_counter
    samples: list[float] = []
    drained = 0
    try:
        for _ in range(repeats):
            core = fresh_core(cfg, "classical")
            for t, mocap, imu, status, width, overrun in calls:
                t0 = clock()
                r = core.step(t, mocap, imu, status, width, overrun)
                port.write(msp.encode(msp.Cmd.SET_RAW_RC, msp.encode_set_raw_rc(r.channels)))
                samples.append(clock() - t0)
                drained += len(os.read(master, 4096))
    finally:
        port.close()
        os.close(master)
        os.close(slave)
    return {**percentiles_us(samples), "bytes_on_wire": drained}


# --------------------------------------------------------------------------- HIL


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def bench_realtime(cfg: Any, seconds: float) -> dict[str, Any]:
    """One realtime HIL mission (cut at ``seconds``): period jitter, CPU, RSS."""
    import dataclasses

    from swooper_rt.hil.runner import run_mission
    from swooper_rt.hil.scenario import find_scenario, load_scenario

    cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, max_mission_s=seconds))
    starts: list[float] = []
    loop_ref: list[Any] = []

    def setup(rt: Any, twin: Any) -> None:
        loop_ref.append(rt.loop)
        rt.loop.sinks.append(lambda r: starts.append(r.t))

    cpu0, wall0 = time.process_time(), time.perf_counter()
    result = run_mission(
        cfg, load_scenario(find_scenario("table1_a")), 0, "classical", realtime=True, setup=setup
    )
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    period = 1.0 / cfg.control.rate_hz
    dev = np.abs(np.diff(np.asarray(starts)) - period) * 1e3
    compute = float(np.sum(np.asarray(loop_ref[0].stats.compute))) if loop_ref else math.nan
    return {
        "ticks": len(starts),
        "period_jitter_ms_p50": float(np.median(dev)),
        "period_jitter_ms_p99": float(np.percentile(dev, 99)),
        "period_jitter_ms_max": float(dev.max()),
        "missed_deadlines": result.timing.get("missed_deadlines", 0),
        "overruns": result.timing.get("overruns", 0),
        "cpu_percent_process": 100.0 * cpu / wall,
        "cpu_percent_tick": 100.0 * compute / wall,
        "rss_mb": rss_mb(),
        "wall_s": wall,
    }


def bench_wire_daemon(cfg: Any, seconds: float) -> dict[str, Any]:
    """The daemon's own process in a wire-level HIL mission (``--hil --wire``): its real
    drivers (MSP over a pty, ZMQ mocap, the servo on a mock pin) against the twin in its own
    process, as on the drone. CPU time of this process only (the twin's child is not
    counted), from the first tick to the last, over that wall time."""
    import dataclasses

    from swooper_rt.hil.scenario import find_scenario, load_scenario
    from swooper_rt.hil.wire import run_wire_mission

    cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, max_mission_s=seconds))
    marks: list[tuple[float, float]] = []
    computes: list[float] = []

    def sink(r: Any) -> None:
        marks.append((time.process_time(), time.perf_counter()))
        computes.append(r.compute_s)

    result = run_wire_mission(cfg, load_scenario(find_scenario("table1_a")), 0, sinks=[sink])
    (cpu0, wall0), (cpu1, wall1) = marks[0], marks[-1]
    compute = np.asarray(computes[1:]) * 1e6
    return {
        "ticks": len(marks),
        "success": result.success,
        "cpu_percent_process": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
        "compute_us_p50": float(np.median(compute)),
        "compute_us_p99": float(np.percentile(compute, 99)),
        "wall_s": wall1 - wall0,
    }


def bench_realtime_daemon(cfg: Any, seconds: float) -> dict[str, Any]:
    """The daemon as on the drone, without a physics engine: the automatic mission on the
    wall clock on the point-mass plant (its ``plant`` drivers; stepped at ``hil.physics_hz``
    in the loop, a few us a step), the realtime requests of ``cfg.realtime`` held as the
    daemon holds them.
    Period jitter (tick starts), the loop's own compute figure, process CPU."""
    import dataclasses

    from swooper_rt.clock import WallClock, run_realtime
    from swooper_rt.hil.pointmass import point_mass_runtime

    cfg = dataclasses.replace(cfg, ote=dataclasses.replace(cfg.ote, hover_throttle=0.3))
    clock = WallClock()
    rt, _ = point_mass_runtime(cfg, clock, measure_overruns=True)
    t0 = [0.0]  # the wall clock reads the running event loop: set in main()
    starts: list[float] = []

    def stop(r: Any) -> bool:
        starts.append(r.t)
        return r.t - t0[0] >= seconds

    async def main() -> None:
        t0[0] = clock.now()
        await rt.start()
        await rt.run(stop_when=stop)

    cpu0, wall0 = time.process_time(), time.perf_counter()
    run_realtime(main())
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    dev = np.abs(np.diff(np.asarray(starts)) - 1.0 / cfg.control.rate_hz) * 1e3
    compute = np.asarray(rt.loop.stats.compute) * 1e6
    return {
        "ticks": len(starts),
        "period_jitter_ms_p50": float(np.median(dev)),
        "period_jitter_ms_p99": float(np.percentile(dev, 99)),
        "compute_us_p50": float(np.median(compute)),
        "compute_us_p99": float(np.percentile(compute, 99)),
        "cpu_percent_process": 100.0 * cpu / wall,
        "realtime": None if rt.realtime is None else rt.realtime.to_dict(),
    }


def bench_lockstep(cfg: Any, missions: int) -> dict[str, Any]:
    from swooper_rt.hil.runner import run_mission
    from swooper_rt.hil.scenario import find_scenario, load_scenario

    sim = wall = 0.0
    for seed in range(missions):
        r = run_mission(cfg, load_scenario(find_scenario("table1_a")), seed, "classical")
        sim += r.mission_time_s
        wall += r.wall_time_s
    return {"missions": missions, "sim_s": sim, "wall_s": wall, "rtf": sim / wall}


# --------------------------------------------------------------------------- MSP


class _Sink:
    def __init__(self) -> None:
        self.n = 0

    def write(self, data: bytes | bytearray) -> int:
        self.n += len(data)
        return len(data)


class _Source:
    def __init__(self, data: bytes) -> None:
        self.buf = io.BytesIO(data)

    def read(self, n: int = 1) -> bytes:
        return self.buf.read(n)


def bench_msp(n: int) -> dict[str, Any]:
    """Frames per second: SET_RAW_RC encode, RAW_IMU reply parse; ours vs YAMSPy."""
    from swooper_rt.betaflight import msp

    channels = [1500, 1500, 1500, 1000, 1800, 1000, 1000, 1000]
    imu = msp.encode(msp.Cmd.RAW_IMU, bytes(range(18)), direction=">")
    stream = imu * n
    out: dict[str, Any] = {}
    t0 = time.perf_counter()
    for _ in range(n):
        msp.encode(msp.Cmd.SET_RAW_RC, msp.encode_set_raw_rc(channels))
    out["encode_fps"] = n / (time.perf_counter() - t0)
    parser = msp.MspParser()
    t0 = time.perf_counter()
    frames = []
    for i in range(0, len(stream), 64):
        frames += parser.feed(stream[i : i + 64])
    out["parse_fps"] = len(frames) / (time.perf_counter() - t0)
    out["parsed_frames"] = len(frames)
    try:
        from yamspy import MSPy
    except ImportError:
        return out
    with contextlib.redirect_stderr(io.StringIO()):
        board = MSPy("/dev/null", logfilename=os.devnull, loglevel="WARNING")
    sink = _Sink()
    board.conn = sink
    ours = msp.encode(msp.Cmd.SET_RAW_RC, msp.encode_set_raw_rc(channels))
    board.send_RAW_RC(channels)
    out["yamspy_same_bytes"] = sink.n == len(ours)
    t0 = time.perf_counter()
    for _ in range(n):
        board.send_RAW_RC(channels)
    out["yamspy_encode_fps"] = n / (time.perf_counter() - t0)
    board.conn = _Source(stream)
    m = n // 4
    t0 = time.perf_counter()
    ok = 0
    for _ in range(m):
        d = board.receive_msg()
        ok += int(not d.get("crcError", True) and d.get("code") == msp.Cmd.RAW_IMU)
    out["yamspy_parse_fps"] = m / (time.perf_counter() - t0)
    out["yamspy_parsed_ok"] = ok
    return out


# --------------------------------------------------------------------------- main


def machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
        "platform": platform.platform(),
    }


def run(quick: bool, realtime_s: float) -> dict[str, Any]:
    cfg = load_config(default_config_path(True))
    n = 2000 if quick else 20000
    res: dict[str, Any] = {"machine": machine(), "quick": quick}
    calls, mission = record_mission_inputs(cfg)
    if quick:
        calls = calls[:: max(1, len(calls) // 60)]
    installed = child_ticks(calls, quick)
    res["tick_bench"] = installed["tick_bench"]
    res["tick_stages_us"] = installed["tick_stages_us"]
    res["tick_to_wire_bench"] = bench_tick_to_wire(cfg, calls, 1 if quick else 5)
    res["policy_bench"] = bench_policy(n)
    res["realtime_bench"] = bench_realtime(cfg, 2.0 if quick else realtime_s)
    res["wire_bench"] = bench_wire_daemon(cfg, 4.0 if quick else 30.0)
    res["lockstep_bench"] = (
        {"missions": 1, "rtf": mission.mission_time_s / mission.wall_time_s}
        if quick
        else bench_lockstep(cfg, 5)
    )
    res["msp_bench"] = bench_msp(2000 if quick else 50000)
    p = res["policy_bench"]
    rt = res["realtime_bench"]

    def get(d: dict, *keys: str) -> Any:
        for k in keys:
            if not isinstance(d, dict) or k not in d:
                return None
            d = d[k]
        return d

    res.update(
        policy_us_median=get(p, "policy", "median"),
        policy_us_p99=get(p, "policy", "p99"),
        policy_bundled_us_median=get(p, "bundled", "median"),
        policy_bundled_us_p99=get(p, "bundled", "p99"),
        sb3_predict_us_median=get(p, "sb3_predict", "median"),
        sb3_predict_us_p99=get(p, "sb3_predict", "p99"),
        torch_us_median=get(p, "torch", "median"),
        torch_us_p99=get(p, "torch", "p99"),
        tick_us_p50=res["tick_bench"]["classical"]["median"],
        tick_us_p99=res["tick_bench"]["classical"]["p99"],
        tick_us_max=res["tick_bench"]["classical"]["max"],
        tick_policy_us_p50=res["tick_bench"]["policy"]["median"],
        tick_policy_us_p99=res["tick_bench"]["policy"]["p99"],
        tick_us_per_tick_median_p99=res["tick_bench"]["classical"]["per_tick_median_p99"],
        machine_floor_us_p50=installed["machine_floor"]["median"],
        machine_floor_us_p99=installed["machine_floor"]["p99"],
        machine_gaps_per_s_over_20us=installed["machine_interruptions"]["gaps_per_s_over_20us"],
        machine_gaps_per_s_over_50us=installed["machine_interruptions"]["gaps_per_s_over_50us"],
        machine_lost_percent=installed["machine_interruptions"]["lost_percent"],
        machine_tick_hit_percent=installed["machine_interruptions"]["hit_percent"],
        tick_paced_us_p50=installed["tick_paced"]["median"],
        tick_paced_us_p99=installed["tick_paced"]["p99"],
        tick_paced_latency_us_p50=get(installed, "tick_paced_latency", "median"),
        tick_paced_latency_us_p99=get(installed, "tick_paced_latency", "p99"),
        tick_to_wire_us_p50=res["tick_to_wire_bench"]["median"],
        tick_to_wire_us_p99=res["tick_to_wire_bench"]["p99"],
        period_jitter_ms_p99=rt["period_jitter_ms_p99"],
        daemon_jitter_ms_p99=installed["realtime_daemon"]["period_jitter_ms_p99"],
        daemon_compute_us_p50=installed["realtime_daemon"]["compute_us_p50"],
        daemon_compute_us_p99=installed["realtime_daemon"]["compute_us_p99"],
        daemon_cpu_percent=installed["realtime_daemon"]["cpu_percent_process"],
        wire_daemon_cpu_percent=res["wire_bench"]["cpu_percent_process"],
        wire_compute_us_p99=res["wire_bench"]["compute_us_p99"],
        cpu_percent=rt["cpu_percent_process"],
        cpu_percent_tick=rt["cpu_percent_tick"],
        rss_mb=rt["rss_mb"],
        hil_rtf=res["lockstep_bench"]["rtf"],
    )
    sb3 = res["sb3_predict_us_median"]
    res["numpy_speedup_vs_sb3"] = sb3 / res["policy_us_median"] if sb3 else None
    return res


def table(res: dict[str, Any]) -> str:
    m = res["msp_bench"]

    def f(v: Any, d: int = 1) -> str:
        return "-" if v is None else f"{v:.{d}f}"

    rows = [
        ("policy NumPy MLP, median / p99 (us)", f"{f(res['policy_us_median'], 2)} / "
         f"{f(res['policy_us_p99'], 2)}", "<= 10 us median"),
        ("bundled policy (observation normalised), median / p99 (us)",
         f"{f(res['policy_bundled_us_median'], 2)} / {f(res['policy_bundled_us_p99'], 2)}",
         "<= 10 us median"),
        ("SB3 predict, median / p99 (us)", f"{f(res['sb3_predict_us_median'])} / "
         f"{f(res['sb3_predict_us_p99'])}", ""),
        ("torch forward, median / p99 (us)", f"{f(res['torch_us_median'])} / "
         f"{f(res['torch_us_p99'])}", ""),
        ("NumPy speed-up vs SB3 predict (same run)", f"{f(res['numpy_speedup_vs_sb3'])}x",
         ">= 25x"),
        ("tick compute p50 / p99 / max (us)", f"{f(res['tick_us_p50'])} / "
         f"{f(res['tick_us_p99'])} / {f(res['tick_us_max'])}", "<= 500 us p99"),
        ("tick compute, p99 of each tick's median over the replays (us)",
         f(res["tick_us_per_tick_median_p99"]), ""),
        ("machine floor: fixed work of the tick's median, p50 / p99 (us)",
         f"{f(res['machine_floor_us_p50'])} / {f(res['machine_floor_us_p99'])}", ""),
        ("machine interruptions, per s > 20 us / > 50 us; time lost (%); ticks hit (%)",
         f"{f(res['machine_gaps_per_s_over_20us'], 0)} / "
         f"{f(res['machine_gaps_per_s_over_50us'], 0)}; {f(res['machine_lost_percent'], 2)}; "
         f"{f(res['machine_tick_hit_percent'], 2)}", ""),
        ("tick compute, each after a period of idle (as at 30 Hz), p50 / p99 (us)",
         f"{f(res['tick_paced_us_p50'])} / {f(res['tick_paced_us_p99'])}", ""),
        ("the same, holding the daemon's CPU wake-up latency request (0 us), p50 / p99 (us)",
         f"{f(res['tick_paced_latency_us_p50'])} / {f(res['tick_paced_latency_us_p99'])}", ""),
        ("tick compute, policy pilot p50 / p99 (us)", f"{f(res['tick_policy_us_p50'])} / "
         f"{f(res['tick_policy_us_p99'])}", ""),
        ("tick-to-wire p50 / p99 (us)", f"{f(res['tick_to_wire_us_p50'])} / "
         f"{f(res['tick_to_wire_us_p99'])}", ""),
        ("realtime HIL (pybullet in the loop): period jitter p99 (ms)",
         f(res["period_jitter_ms_p99"], 3), "<= 1 ms"),
        ("daemon alone (fake drivers, no physics engine): period jitter p99 (ms)",
         f(res["daemon_jitter_ms_p99"], 3), "<= 1 ms"),
        ("daemon alone: loop compute p50 / p99 (us); process CPU (% of a core)",
         f"{f(res['daemon_compute_us_p50'])} / {f(res['daemon_compute_us_p99'])}; "
         f"{f(res['daemon_cpu_percent'])}", ""),
        ("CPU, realtime HIL process (twin in it) / tick only (% of a core)",
         f"{f(res['cpu_percent'])} / {f(res['cpu_percent_tick'], 2)}", ""),
        ("wire HIL (twin in its own process): daemon process CPU (% of a core); "
         "loop compute p99 (us)", f"{f(res['wire_daemon_cpu_percent'])}; "
         f"{f(res['wire_compute_us_p99'])}", "<= 10%"),
        ("RSS (MB)", f(res["rss_mb"]), ""),
        ("lockstep HIL real-time factor", f"{f(res['hil_rtf'])}x", ">= 30x"),
        ("MSP encode ours / YAMSPy (frames/s)", f"{f(m.get('encode_fps'), 0)} / "
         f"{f(m.get('yamspy_encode_fps'), 0)}", ""),
        ("MSP parse ours / YAMSPy (frames/s)", f"{f(m.get('parse_fps'), 0)} / "
         f"{f(m.get('yamspy_parse_fps'), 0)}", ""),
    ]  # fmt: skip
    lines = ["| benchmark | result | target |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    lines += ["", "| tick stage (classical pilot) | mean us per tick |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in res["tick_stages_us"].items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small iteration counts (CI smoke)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--realtime-s", type=float, default=12.0, help="realtime HIL run length (s)")
    p.add_argument("--replay-ticks", metavar="FILE", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    import logging

    logging.disable(logging.WARNING)
    if a.replay_ticks:  # the child of child_ticks: replay the pickled inputs, print JSON
        import pickle

        calls = sample_calls(pickle.loads(Path(a.replay_ticks).read_bytes()))
        print(json.dumps(_replay_child(calls, a.quick)))
        return 0
    res = run(a.quick, a.realtime_s)
    print(json.dumps(res) if a.json else table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
