"""One whole mission of the unchanged daemon against the pybullet twin (``swooper-rt --hil``).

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

import asyncio
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from swooper_rt.app import Runtime, assemble, choose_pilot
from swooper_rt.clock import SimClock, WallClock, run_realtime
from swooper_rt.config import Config
from swooper_rt.hil.drivers import TwinFlightController, TwinGripper, TwinMocap
from swooper_rt.hil.scenario import Scenario
from swooper_rt.hil.scoring import MissionResult, MissionWatch, score
from swooper_rt.hil.twin import Twin
from swooper_rt.loop import Sink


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
    watch = MissionWatch(twin, rt, max_mission_s=rt.cfg.hil.max_mission_s)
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
