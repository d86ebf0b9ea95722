"""`swooper-rt --hil`: one whole mission of the unchanged daemon against the pybullet twin.

Lockstep (default): the :class:`~swooper_rt.clock.SimClock` advances the twin's
physics in its advance hook; every driver task and the control tick wait on
it, so a run is deterministic for a seed and faster than real time.
Realtime (``--realtime``): the wall clock, with a task stepping the physics.

The mission runs with the autopilot (arm, take off, hover, grasp, lift, carry,
land) and ends when the drone is disarmed again, crashes, or the mission time
limit passes. Success = the object was carried to the terminal point and the
drone landed without a crash.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt.app import Runtime, assemble, choose_pilot
from swooper_rt.clock import SimClock, WallClock, run_realtime
from swooper_rt.config import Config, ConfigError, default_config_path, find_config, load_config
from swooper_rt.control.core import TickResult
from swooper_rt.control.phases import FLYING_PHASES, Phase
from swooper_rt.hil.drivers import TwinFlightController, TwinGripper, TwinMocap
from swooper_rt.hil.scenario import Scenario, find_scenario, load_scenario
from swooper_rt.hil.twin import Twin
from swooper_rt.loop import Sink
from swooper_rt.telemetry.worker import BackgroundSink


@dataclass
class MissionResult:
    success: bool
    grasped: bool
    crashed: bool
    final_phase: str
    grasp_speed_mps: float | None
    grasp_position_error_m: float | None
    mission_time_s: float
    wall_time_s: float
    seed: int
    controller: str
    scenario: str
    carried_to_terminal: bool = False
    landed: bool = False
    max_safety_level: str = "NOMINAL"
    reason: str = ""
    events: list[str] = field(default_factory=list)
    timing: dict[str, float] = field(default_factory=dict)
    realtime: dict[str, Any] | None = None
    """What the host granted a realtime run (swooper_rt/realtime.py); None in lockstep."""
    stopped_by: str = ""
    """The signal that stopped the mission (``SIGTERM``, ``SIGINT``); empty if none did."""

    @property
    def stopped_safely(self) -> bool:
        """Stopped by a signal and landed (disarmed on the ground) without a crash."""
        return (
            bool(self.stopped_by)
            and self.landed
            and not self.crashed
            and (self.final_phase in ("DISARMED", "IDLE"))
        )

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()
        }


@dataclass
class _Watch:
    """Follows the ticks: when the mission is over, and what happened on the way."""

    twin: Twin
    rt: Runtime | None = None
    flew: bool = False
    terminal_ok: bool = False
    max_level: int = 0
    end_t: float = math.inf
    log: list[str] = field(default_factory=list)
    max_mission_s: float = 60.0
    t_start: float | None = None

    def __call__(self, r: TickResult) -> bool:
        if self.t_start is None:
            self.t_start = r.t
        self.max_level = max(self.max_level, int(r.level))
        for e in r.events:
            self.log.append(f"{r.t:7.3f} {e}")
        if r.phase in FLYING_PHASES:
            self.flew = True
        if r.phase == Phase.TERMINAL and not self.terminal_ok and self.rt is not None:
            self.terminal_ok = self._object_at_terminal()
        if self.twin.crashed:
            self.end_t = min(self.end_t, r.t + 1.0)
        if self.flew and r.phase in (Phase.DISARMED, Phase.IDLE) and not r.armed:
            self.end_t = min(self.end_t, r.t + 1.5)  # let the twin see it come to rest
        return r.t >= self.end_t or r.t - self.t_start >= self.max_mission_s

    def _object_at_terminal(self) -> bool:
        assert self.rt is not None
        m = self.rt.core.mission
        truth = self.twin.truth()
        if not truth.object_attached or m.targets.terminal is None:
            return False
        expected = m.targets.terminal - np.asarray(self.rt.cfg.mission.grasp_offset_m)
        return float(np.linalg.norm(truth.object_position - expected)) < self.rt.cfg.mission.d_obj_m


def hil_config(cfg: Config, controller: str | None) -> Config:
    """The config with twin drivers (whatever the file said) and the chosen controller."""
    d = cfg.drivers
    drivers = dataclasses.replace(
        d,
        mocap=dataclasses.replace(d.mocap, kind="twin"),
        fc=dataclasses.replace(d.fc, kind="twin"),
        gripper=dataclasses.replace(d.gripper, kind="twin", pin_factory="mock"),
    )
    control = cfg.control
    if controller:
        control = dataclasses.replace(control, controller=controller)  # type: ignore[arg-type]
    return dataclasses.replace(cfg, drivers=drivers, control=control)


def build_hil_runtime(
    cfg: Config,
    scenario: Scenario,
    seed: int,
    controller: str | None = None,
    policy_file: str | None = None,
    realtime: bool = False,
    gui: bool = False,
    sinks: Sequence[Sink] = (),
    auto: bool = True,
) -> tuple[Runtime, Twin]:
    cfg = hil_config(cfg, controller)
    twin = Twin(cfg, scenario, seed, gui=gui)
    clock = WallClock() if realtime else SimClock()
    choice = choose_pilot(cfg, cfg.control.controller, policy_file)
    rt = assemble(
        cfg,
        TwinMocap(twin, cfg),
        TwinFlightController(twin, cfg),
        TwinGripper(twin, cfg),
        clock,
        choice,
        auto=auto,
        sinks=sinks,
        measure_overruns=realtime,
    )
    rt.core.set_terminal(scenario.terminal_point(cfg.mission))
    if isinstance(clock, SimClock):
        clock.add_advance_hook(lambda a, b: twin.step_to(b))
    else:
        rt.extra_tasks.append(_realtime_physics(twin, clock, cfg.hil.physics_hz))
    return rt, twin


def _realtime_physics(twin: Twin, clock: WallClock, hz: float) -> Callable[[], Any]:
    """Steps the twin to the wall clock (the twin was rebased to the clock at start)."""

    async def run() -> None:
        t0 = twin.start_time
        k = 0
        while True:
            k += 1
            await clock.sleep_until(t0 + k / hz)
            twin.step_to(clock.now())

    return run


def run_mission(
    cfg: Config,
    scenario: Scenario,
    seed: int = 0,
    controller: str | None = None,
    policy_file: str | None = None,
    realtime: bool = False,
    gui: bool = False,
    sinks: Sequence[Sink] = (),
    setup: Callable[[Runtime, Twin], None] | None = None,
    ground: bool = False,
) -> MissionResult:
    """Fly one mission; returns its scored result.

    With ``ground`` (realtime only) the ground link is served (``cfg.ground``, forced
    on) and the autopilot is off: the operator flies the mission with ``swooper-ctl``.
    """
    wall0 = time.perf_counter()
    if ground:
        realtime = True
        cfg = dataclasses.replace(cfg, ground=dataclasses.replace(cfg.ground, enabled=True))
    rt, twin = build_hil_runtime(
        cfg, scenario, seed, controller, policy_file, realtime, gui, sinks, auto=not ground
    )
    watch = _Watch(twin, rt, max_mission_s=rt.cfg.hil.max_mission_s)
    if setup is not None:
        setup(rt, twin)

    async def main() -> None:
        if realtime:
            twin.rebase(rt.clock.now())
        await rt.start()
        if ground:
            from swooper_rt.ground.wiring import attach_ground_link

            server = await attach_ground_link(rt)
            print(
                f"ground link: commands {server.command_endpoint}, "
                f"status {server.status_endpoint} (swooper-ctl --endpoint ...)",
                file=sys.stderr,
                flush=True,
            )
        clock = rt.clock
        runner = asyncio.create_task(clock.run()) if isinstance(clock, SimClock) else None
        try:
            await rt.run(stop_when=watch)
        finally:
            if runner is not None and isinstance(clock, SimClock):
                clock.stop()
                await runner

    try:
        run_realtime(main()) if realtime else asyncio.run(main())
        return score(rt, twin, watch, seed, time.perf_counter() - wall0, scenario)
    finally:
        twin.close()


def score(
    rt: Runtime, twin: Twin, watch: _Watch, seed: int, wall: float, scenario: Scenario
) -> MissionResult:
    from swooper_rt.control.safety import Level

    events = twin.events
    grasp = next((e for e in events if e.kind == "grasp"), None)
    crashed = any(e.kind == "crash" for e in events)
    truth = twin.truth()
    at_rest = (
        not truth.armed
        and float(np.linalg.norm(truth.velocity)) < 0.05
        and truth.position[2] < twin.airframe.skid_depth_m + 0.05
    )
    landed = bool(any(e.kind == "landed" for e in events) or at_rest)
    last = rt.loop.last
    final = last.phase.value if last is not None else "IDLE"
    grasp_speed = grasp_err = None
    if grasp is not None:
        grasp_speed = float(grasp.details.get("speed_mps", math.nan))
        dp = grasp.details.get("drone_position")
        op = grasp.details.get("object_position")
        if dp is not None and op is not None:
            target = np.asarray(op) + np.asarray(rt.cfg.mission.grasp_offset_m)
            grasp_err = float(np.linalg.norm(np.asarray(dp) - target))
    carried = watch.terminal_ok
    success = bool(grasp is not None and carried and landed and not crashed and final == "DISARMED")
    reason = (
        "ok" if success else _failure_reason(grasp is not None, carried, landed, crashed, final)
    )
    m_time = last.t - (watch.t_start or 0.0) if last is not None else 0.0
    return MissionResult(
        success=success,
        grasped=grasp is not None,
        crashed=crashed,
        final_phase=final,
        grasp_speed_mps=grasp_speed,
        grasp_position_error_m=grasp_err,
        mission_time_s=round(m_time, 6),
        wall_time_s=round(wall, 4),
        seed=seed,
        controller=rt.core.pilot.name if rt.core.pilot is not None else "none",
        scenario=scenario.name,
        carried_to_terminal=carried,
        landed=landed,
        max_safety_level=Level(watch.max_level).name,
        reason=reason,
        events=watch.log + [f"{e.t:7.3f} twin {e.kind}" for e in events],
        timing={k: round(v, 3) for k, v in rt.loop.stats.summary().items()},
        realtime=None if rt.realtime is None else rt.realtime.to_dict(),
        stopped_by=rt.stop.reason if rt.stop is not None else "",
    )


def _failure_reason(grasped: bool, carried: bool, landed: bool, crashed: bool, final: str) -> str:
    if crashed:
        return "crashed"
    if not grasped:
        return "no grasp"
    if not carried:
        return "object not carried to the terminal point"
    if not landed or final != "DISARMED":
        return f"did not land (final phase {final})"
    return "failed"


def summary_text(r: MissionResult) -> str:
    verdict = "SUCCESS" if r.success else f"FAILED ({r.reason})"
    if r.stopped_by:
        verdict = f"STOPPED by {r.stopped_by}: " + (
            "landed" if r.stopped_safely else f"did not land safely ({r.reason})"
        )
    lines = [
        f"swooper-rt HIL mission: {verdict}",
        f"  scenario {r.scenario}  seed {r.seed}  controller {r.controller}",
        f"  grasped {r.grasped}  carried {r.carried_to_terminal}  landed {r.landed}  "
        f"crashed {r.crashed}  final phase {r.final_phase}  max safety {r.max_safety_level}",
    ]
    if r.grasp_speed_mps is not None:
        err = r.grasp_position_error_m
        lines.append(
            f"  grasp speed {r.grasp_speed_mps:.2f} m/s"
            + (f", position error {err * 100:.1f} cm" if err is not None else "")
        )
    rtf = r.mission_time_s / r.wall_time_s if r.wall_time_s > 0 else math.inf
    lines.append(
        f"  mission {r.mission_time_s:.2f} s simulated in {r.wall_time_s:.2f} s wall "
        f"({rtf:.0f}x real time); tick p99 {r.timing.get('compute_us_p99', math.nan):.0f} us"
    )
    return "\n".join(lines)


def hil_main(args: argparse.Namespace) -> int:
    """Entry of ``swooper-rt --hil``: exit 0 success, 1 failed mission, 2 bad input."""
    from swooper_rt.hil.world import require_pybullet

    require_pybullet()  # here, not in the twin's own process (--wire) or after the checks
    cfg = load_config(find_config(args.config) if args.config else default_config_path(True))
    scenario = load_scenario(find_scenario(args.scenario))
    scenario.check(cfg.mission, cfg.safety)  # before any process starts (--wire, --fc sitl)
    controller = args.controller or cfg.control.controller
    if controller == "policy" or args.policy:
        choice = choose_pilot(cfg, controller, args.policy)
        if choice.error:  # a policy that would refuse to arm: say so, fly nothing
            print(f"swooper-rt: policy refused: {choice.error}", file=sys.stderr)
            return 2
    wire, sitl = getattr(args, "wire", False), getattr(args, "fc", "twin") == "sitl"
    sinks = telemetry_sinks(args, cfg, realtime=args.realtime or wire or sitl)
    try:
        if wire:
            from swooper_rt.hil.wire import run_wire_mission

            result = run_wire_mission(
                cfg, scenario, args.seed, args.controller, args.policy, sinks=sinks
            )
        elif sitl:
            from swooper_rt.hil.sitl_bridge import run_sitl_mission

            result = run_sitl_mission(
                cfg, scenario, args.seed, args.controller, args.policy, sinks=sinks
            )
        else:
            result = run_mission(
                cfg, scenario, args.seed, args.controller, args.policy, args.realtime, args.gui,
                sinks=sinks, ground=getattr(args, "ground", False),
            )  # fmt: skip
    finally:
        for s in sinks:
            s.close()
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(summary_text(result))
    return 0 if result.success or result.stopped_safely else 1


def telemetry_sinks(
    args: argparse.Namespace, cfg: Config, realtime: bool | None = None
) -> list[BackgroundSink]:
    """Telemetry and recorder sinks asked for on the command line (none by default), on
    one shared timeline.

    Lockstep runs have no deadline to protect, so their queues hold the whole
    mission (nothing is dropped); realtime runs (``realtime``, else ``args.realtime``) use
    the configured sizes.
    """
    sinks: list[BackgroundSink] = []
    tcfg = cfg.telemetry
    if not (getattr(args, "realtime", False) if realtime is None else realtime):
        whole = int(cfg.hil.max_mission_s * cfg.control.rate_hz) + 64
        tcfg = dataclasses.replace(
            tcfg,
            queue_size=max(tcfg.queue_size, whole),
            log_queue_size=max(tcfg.log_queue_size, whole),
        )
    cfg = dataclasses.replace(hil_config(cfg, args.controller), telemetry=tcfg)
    from swooper_rt.files import output_dir_problem, output_file_problem

    # outputs are checked before anything is built: a bad path is an error, not a traceback
    if args.rerun_save and (why := output_file_problem(args.rerun_save)):
        raise ConfigError("--rerun-save", "", why)
    log_dir = getattr(args, "log", None)
    if log_dir and (why := output_dir_problem(log_dir)):
        raise ConfigError("--log", "", why)
    if log_dir and (Path(log_dir) / "meta.json").exists():
        raise ConfigError("--log", "", f"{log_dir} already holds a flight log: choose a new one")
    from swooper_rt.telemetry.snapshot import MissionTimeline

    timeline = MissionTimeline()  # the live view and the log carry the same times
    wants_rerun = args.rerun or args.rerun_connect or args.rerun_save
    if wants_rerun:
        from swooper_rt.telemetry.rerun_sink import RerunSink

        sinks.append(RerunSink.from_args(args, cfg, timeline))
    if getattr(args, "log", None):
        from swooper_rt.app import policy_path
        from swooper_rt.telemetry.recorder import FlightRecorder

        uses_policy = cfg.control.controller == "policy" or args.policy
        policy = policy_path(cfg, args.policy) if uses_policy else None
        sinks.append(FlightRecorder.open_dir(args.log, cfg, policy_file=policy, timeline=timeline))
    return sinks


def main(argv: list[str] | None = None) -> int:
    from swooper_rt.cli import main as cli_main

    return cli_main(["--hil", *(argv or [])])


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except ConfigError as exc:
        print(f"swooper-rt: config error: {exc}", file=sys.stderr)
        sys.exit(2)
