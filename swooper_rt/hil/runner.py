"""One whole mission of the unchanged daemon against the pybullet twin (``swooper-rt --hil``).

The runtime is :func:`~swooper_rt.app.build_runtime` on the twin (the ``plant`` driver
kinds). Lockstep (default): the :class:`~swooper_rt.clock.SimClock` advances the twin's
physics as time advances; every driver task and the control tick wait on it, so a run is
deterministic for a seed and faster than real time. Realtime (``--realtime``): the wall
clock, with a task stepping the physics.

The mission runs with the autopilot (arm, take off, hover, grasp, lift, carry,
land) and ends when the drone is disarmed again, crashes, or the mission time
limit passes. Success = the object was carried to the terminal point and the
drone landed without a crash.
"""

from __future__ import annotations

import asyncio
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from swooper_rt.app import Runtime, build_runtime, choose_pilot, with_controller
from swooper_rt.clock import SimClock, WallClock, run_realtime
from swooper_rt.config import Config, ConfigError
from swooper_rt.drivers.registry import PARTS
from swooper_rt.hil.scenario import Scenario
from swooper_rt.hil.scoring import MissionResult, MissionWatch, score
from swooper_rt.hil.twin import Twin
from swooper_rt.loop import Sink


def check_plant_kinds(cfg: Config) -> None:
    """ConfigError naming the key unless every driver kind reads the twin (``plant``): the
    in-process HIL flies what the config says, and a hardware kind here would look for the
    drone's serial port and mocap relay."""
    for part in PARTS:
        kind = getattr(cfg.drivers, part).kind
        if kind != "plant":
            where = Path(cfg.source).name if cfg.source else "config"
            raise ConfigError(
                where,
                f"drivers.{part}.kind",
                f"--hil flies the twin: needs 'plant' (as config/hil.yaml has it), not {kind!r}",
            )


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
    """The runtime on the twin of ``scenario`` (lockstep, or realtime on the wall clock)."""
    cfg = with_controller(cfg, controller)
    check_plant_kinds(cfg)
    twin = Twin(cfg, scenario, seed, gui=gui)
    clock = WallClock() if realtime else SimClock()
    choice = choose_pilot(cfg, cfg.control.controller, policy_file)
    rt = build_runtime(cfg, clock, twin, pilot=choice, auto=auto, sinks=sinks)
    rt.core.set_terminal(scenario.terminal_point(cfg.mission))
    return rt, twin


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
    watch = MissionWatch(twin, rt, max_mission_s=rt.cfg.hil.max_mission_s)
    if setup is not None:
        setup(rt, twin)

    async def main() -> None:
        with rt.catching_stops():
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
        await rt.run(stop_when=watch)

    try:
        run_realtime(main()) if realtime else asyncio.run(main())
        return score(rt, twin, watch, seed, time.perf_counter() - wall0, scenario)
    finally:
        twin.close()
