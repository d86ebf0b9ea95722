#!/usr/bin/env python3
"""Ray's overhead in a sweep, against the same runs one after another (docs/training.md).

python tools/bench_sweep.py [--steps 4096] [--repeats 2] [--json]

The same two runs (the training config's defaults with ``n_envs`` 16 at a tiny budget,
stage ``both`` and stage ``scratch``, seed 1, no twin flights), each way from an empty folder,
as the user would start them (a fresh process, imports included):

- ``commands``: two ``swooper-rt train`` commands one after another;
- ``serial``: ``swooper-rt train --sweep FILE --serial`` (one process, one run after another);
- ``ray``: ``swooper-rt train --sweep FILE`` (a local Ray, as many runs at once as cores),
  its workers at the driver's priority; ``ray_nice15``: the same at Ray's default worker
  priority (nice 15); and the Ray start-up alone (``ray.init`` to first task result).

Wall times are medians over the repeats; the machine's load average is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-m", "swooper_rt.cli"]
SAME_NICE = {"RAY_worker_niceness": "0"}
"""Ray starts its workers at nice 15 (``worker_niceness``): here at the driver's, so that
both ways compete for the CPU alike on a loaded machine."""


def write_files(folder: Path, steps: int) -> Path:
    (folder / "tiny.yaml").write_text("n_envs: 16\ncheckpoint_every_steps: 100000000\n")
    (folder / "sweep.yaml").write_text(
        f"seeds: [1]\nsteps: {steps}\ntwin: {{trials: 0}}\nsettings:\n"
        "  - {name: both, stage: both, config: tiny.yaml}\n"
        "  - {name: scratch, stage: scratch, config: tiny.yaml}\n"
    )
    return folder / "sweep.yaml"


def timed(argv: list[str], cwd: Path, env: dict[str, str] | None = None) -> float:
    t0 = time.monotonic()
    subprocess.run(
        argv, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, **(env or {})},
    )  # fmt: skip
    return time.monotonic() - t0


def ray_startup() -> float:
    """``ray.init`` of a local instance to the first task's result, in a fresh process."""
    code = (
        "import time; t=time.monotonic()\n"
        "from swooper_rt.distributed import ray_session\n"
        "with ray_session(None, None) as ray:\n"
        "    ray.get(ray.remote(lambda: 1).remote())\n"
        "    print(time.monotonic() - t)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def once(steps: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        folder = Path(tmp)
        sweep = write_files(folder, steps)
        cfg = str(folder / "tiny.yaml")
        common = ["--steps", str(steps), "--seed", "1", "--no-progress"]
        commands = timed(
            [*CLI, "train", "--stage", "both", "--config", cfg, "--out", "c1", *common], folder
        ) + timed(
            [*CLI, "train", "--stage", "scratch", "--config", cfg, "--out", "c2", *common], folder
        )  # fmt: skip
        serial = timed([*CLI, "train", "--sweep", str(sweep), "--out", "s", "--serial"], folder)
        ray = timed([*CLI, "train", "--sweep", str(sweep), "--out", "r"], folder, SAME_NICE)
        ray_nice = timed([*CLI, "train", "--sweep", str(sweep), "--out", "n"], folder)
        return {
            "commands_s": commands, "serial_s": serial, "ray_s": ray, "ray_nice15_s": ray_nice,
            "ray_startup_s": ray_startup(),
        }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=4096, help="each stage's budget")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    runs = [once(args.steps) for _ in range(args.repeats)]
    res = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    res.update(steps=args.steps, repeats=args.repeats, cores=os.cpu_count(),
               load_average=os.getloadavg()[0])  # fmt: skip
    if args.json:
        print(json.dumps(res))
    else:
        print(f"2 tiny runs ({args.steps} steps per stage), median of {args.repeats}, "
              f"{res['cores']} cores, load average {res['load_average']:.1f}:")  # fmt: skip
        print(f"  two swooper-rt train commands, one after another  {res['commands_s']:6.1f} s")
        print(f"  train --sweep --serial (one process)               {res['serial_s']:6.1f} s")
        print(f"  train --sweep on a local Ray (2 at once)           {res['ray_s']:6.1f} s")
        print(f"  the same, Ray's workers at nice 15 (its default)   {res['ray_nice15_s']:6.1f} s")
        print(f"  of which Ray start-up (init to first result)       {res['ray_startup_s']:6.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
