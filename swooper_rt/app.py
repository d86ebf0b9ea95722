"""Composition root: builds the runtime from config, runs its tasks, shuts down cleanly.

:func:`build_runtime` is the one way a runtime is put together, for every entry point (the
daemon, ``--hil``, ``--wire``, ``--fc sitl``, eval, the bench, the tests): the drivers are the
kinds ``drivers.*.kind`` names (:mod:`swooper_rt.drivers.registry`: hardware ``zmq`` /
``msp`` / ``gpiozero``, or ``plant`` on a simulated world handed in), the core and the loop
around them, and a plant kept at the clock's time. Nothing else chooses an implementation.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from swooper_rt.clock import Clock, WallClock
from swooper_rt.config import Config
from swooper_rt.control.commands import Command, OperatorCommand
from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.core import FlightCore, TickResult
from swooper_rt.control.pilots import ClassicalPilot, Pilot, PolicyPilot
from swooper_rt.control.policy import Policy, PolicyError, bundled_policy_path, load_policy
from swooper_rt.drivers.base import DriverError, FlightController, Gripper, MocapSource
from swooper_rt.drivers.registry import build_drivers
from swooper_rt.loop import ControlLoop, Sink
from swooper_rt.realtime import RealtimeReport, session_for
from swooper_rt.samples import Inbox
from swooper_rt.stopping import StopControl, signal_handlers

if TYPE_CHECKING:
    from swooper_rt.drivers.plant import Plant

log = logging.getLogger("swooper_rt.app")

SHUTDOWN_STEP_S = 2.0
"""Longest wait (s) for the tasks to stop, and for each driver to close, at shutdown."""


@dataclass
class PilotChoice:
    pilot: Pilot | None
    scaling: ActionScaling
    policy: Policy | None
    policy_ok: bool
    error: str = ""


def policy_path(cfg: Config, override: str | None = None) -> str:
    """The policy file to fly: ``override`` (a command-line path, relative to the working
    directory; a bare file name not found there names a policy shipped in the package, e.g.
    ``swooper-v5-fast.npz``) or the config's ``control.policy_file`` (relative to the config
    file); ``bundled`` in either is the package's default policy."""
    if not override:
        name = cfg.control.policy_file
        return str(bundled_policy_path() if name == "bundled" else cfg.resolve(name))
    if override == "bundled":
        return str(bundled_policy_path())
    path = Path(override)
    if not path.exists() and path.name == override:
        shipped = bundled_policy_path().parent / override
        if shipped.is_file():
            return str(shipped)
    return str(path.resolve())


def with_controller(cfg: Config, controller: str | None) -> Config:
    """The config with ``control.controller`` set to ``controller`` (None: unchanged)."""
    if not controller:
        return cfg
    control = dataclasses.replace(cfg.control, controller=controller)  # type: ignore[arg-type]
    return dataclasses.replace(cfg, control=control)


def choose_pilot(
    cfg: Config, controller: str | None = None, policy_file: str | None = None
) -> PilotChoice:
    """The pilot for APPROACH..LIFT. A policy that fails to load or self-test refuses to arm."""
    controller = controller or cfg.control.controller
    policy: Policy | None = None
    error = ""
    if controller == "policy" or policy_file:
        try:
            policy = load_policy(policy_path(cfg, policy_file))
        except PolicyError as exc:
            error = str(exc)
        if policy is not None and policy.control_rate_hz != cfg.control.rate_hz:
            error = (
                f"{Path(policy.path).name}: trained for {policy.control_rate_hz:g} Hz, "
                f"control.rate_hz is {cfg.control.rate_hz:g} Hz"
            )
            policy = None
    scaling = policy.scaling if policy is not None else ActionScaling()
    if controller == "policy":
        pilot: Pilot | None = PolicyPilot(policy) if policy is not None else None
        return PilotChoice(pilot, scaling, policy, policy is not None, error)
    return PilotChoice(ClassicalPilot(cfg.fallback, scaling), scaling, policy, True, error)


@dataclass
class Runtime:
    """One assembled daemon: clock, drivers, core and loop."""

    cfg: Config
    clock: Clock
    mocap: MocapSource
    fc: FlightController
    gripper: Gripper
    core: FlightCore
    loop: ControlLoop
    inbox: Inbox
    extra_tasks: list[Callable[[], Any]] = field(default_factory=list)
    fc_info: dict = field(default_factory=dict)
    realtime: RealtimeReport | None = None
    """What the host granted the last wall-clock run (``cfg.realtime``); None in lockstep."""
    stop: StopControl = field(init=False)
    """The stop requests (SIGTERM, SIGINT): a landing in the air, see :meth:`catching_stops`."""
    plant: Plant | None = None
    """The simulated world the ``plant`` drivers read (HIL, tests); None on the drone."""

    def __post_init__(self) -> None:
        self.stop = StopControl(
            self.core.land_for_stop, self.clock.now, self.cfg.safety.stop_land_timeout_s
        )

    def catching_stops(self) -> contextlib.AbstractContextManager[bool]:
        """SIGTERM and SIGINT go to :attr:`stop` while inside (it yields whether the handlers
        could be installed). :meth:`run` catches them itself; a caller wraps the drivers'
        start (and a ground link's) in it too, so a stop before the first tick ends the
        run cleanly instead of killing the process."""
        return signal_handlers(self.stop.request)

    def command(self, kind: Command | str, target: tuple[float, float, float, float] | None = None):
        """An operator command now (``kind`` by name or enum; ``target`` for a grasp)."""
        return self.core.command(OperatorCommand(Command(kind), target), self.clock.now())

    async def start(self) -> None:
        if self.plant is not None:
            self.plant.rebase(self.clock.now())  # the plant's t = 0 is the run's start
        await self.mocap.start()
        self.fc_info = dict(await self.fc.start() or {})

    async def run(self, stop_when: Callable[[TickResult], bool] | None = None) -> None:
        """Run driver tasks and the control loop until the loop stops; then shut down. On a
        wall clock, the host's realtime requests (``cfg.realtime``) are held meanwhile."""
        if not self.clock.realtime:
            await self._run(stop_when)
            return
        with session_for(self.cfg) as report:
            self.realtime = report
            await self._run(stop_when)

    async def _run(self, stop_when: Callable[[TickResult], bool] | None) -> None:
        stop = self.stop
        if stop.requested:
            log.info("%s before the first tick: stopping", stop.reason)
            await self.shutdown()
            return

        def until(r: TickResult) -> bool:
            asked = stop_when is not None and stop_when(r)
            return stop.done(r) or asked

        with self.catching_stops():
            await self._run_tasks(until)

    async def _run_tasks(self, stop_when: Callable[[TickResult], bool]) -> None:
        tasks = [
            asyncio.create_task(self.mocap.run(self.inbox, self.clock), name="mocap"),
            asyncio.create_task(self.fc.run(self.inbox, self.clock), name="fc"),
        ]
        tasks += [asyncio.create_task(f(), name="extra") for f in self.extra_tasks]
        loop_task = asyncio.create_task(self.loop.run(stop_when), name="control")
        async with self.clock.running():
            try:
                done, _ = await asyncio.wait(
                    [loop_task, *tasks], return_when=asyncio.FIRST_COMPLETED
                )
                for t in done:
                    if t is not loop_task and t.exception() is not None:
                        log.error("driver task %s died: %r", t.get_name(), t.exception())
                        raise DriverError(f"driver task {t.get_name()} died: {t.exception()!r}")
            finally:
                await self.shutdown([*tasks, loop_task])

    async def shutdown(self, tasks: Sequence[asyncio.Task] = ()) -> None:
        """Disarm, gripper failsafe, stop tasks, close drivers. Safe to call twice."""
        with contextlib.suppress(Exception):
            self.fc.set_rc(self.core.disarmed_channels())
        with contextlib.suppress(Exception):
            self.gripper.failsafe()
        self.loop.stop()
        for t in tasks:
            t.cancel()
        if tasks:
            # bounded: a driver stuck on a peer that stopped reading must not hang the stop
            _, pending = await asyncio.wait(tasks, timeout=SHUTDOWN_STEP_S)
            for t in pending:
                log.error("task %s did not stop within %.1f s", t.get_name(), SHUTDOWN_STEP_S)
        for t in tasks:
            if t.done() and not t.cancelled():
                t.exception()  # retrieved: no "exception never retrieved" at exit
        for close in (self.mocap.close, self.fc.close):
            try:
                await asyncio.wait_for(close(), SHUTDOWN_STEP_S)
            except Exception as exc:
                log.error("closing %s failed: %r", getattr(close, "__qualname__", close), exc)
        with contextlib.suppress(Exception):
            self.gripper.close()


def build_runtime(
    cfg: Config,
    clock: Clock,
    plant: Plant | None = None,
    *,
    pilot: PilotChoice | None = None,
    auto: bool = False,
    sinks: Sequence[Sink] = (),
    measure_overruns: bool | None = None,
    kick: Callable[[], None] | None = None,
) -> Runtime:
    """A runtime: the drivers ``drivers.*.kind`` names (``plant`` kinds read ``plant``), the
    core flying ``pilot`` (default: the config's, :func:`choose_pilot`), the loop with its
    ``sinks`` on ``clock``, and ``plant`` (when given) kept at the clock's time at
    ``hil.physics_hz``. ``auto``: the mission flies itself once armed-ready (HIL); otherwise
    operator commands fly it. ``measure_overruns`` defaults to whether the clock is realtime;
    ``kick`` is called after every tick (the systemd watchdog). Driver construction errors
    (a bad endpoint, a kind without the plant it needs) raise DriverError before anything
    starts."""
    mocap, fc, gripper = build_drivers(cfg, plant)
    choice = pilot if pilot is not None else choose_pilot(cfg)
    inbox = Inbox()
    core = FlightCore(cfg, choice.pilot, choice.scaling, choice.policy_ok, auto=auto)
    loop = ControlLoop(
        clock,
        core,
        inbox,
        fc,
        gripper,
        sinks,
        cfg.control.rate_hz,
        cfg.control.overrun_fraction,
        measure_overruns=clock.realtime if measure_overruns is None else measure_overruns,
        kick=kick,
    )
    rt = Runtime(cfg, clock, mocap, fc, gripper, core, loop, inbox, plant=plant)
    if plant is not None:
        stepping = clock.attach(plant.step_to, cfg.hil.physics_hz)
        if stepping is not None:
            rt.extra_tasks.append(stepping)
    return rt


def daemon_sinks(cfg: Config, policy_file: str | None) -> list:
    """Telemetry sinks the config asks for: rerun (``telemetry.rerun``) and the flight
    recorder (``telemetry.log_dir``, one time-stamped sub-directory per start)."""
    import argparse
    import time

    from swooper_rt.files import output_file_problem
    from swooper_rt.telemetry.snapshot import MissionTimeline

    sinks: list = []
    t = cfg.telemetry
    if t.rerun == "save" and (why := output_file_problem(t.rerun_file or ".")):
        from swooper_rt.config import ConfigError

        where = Path(cfg.source).name if cfg.source else "config"
        raise ConfigError(where, "telemetry.rerun_file", why)
    timeline = MissionTimeline()  # the live view and the log carry the same times
    if t.rerun != "off":
        from swooper_rt.telemetry.rerun_sink import RerunSink

        sinks.append(RerunSink.from_args(argparse.Namespace(), cfg, timeline))
    if t.log_dir:
        from swooper_rt.config import ConfigError
        from swooper_rt.telemetry.recorder import FlightRecorder, LogError

        run_dir = cfg.resolve(t.log_dir) / time.strftime("flight-%Y%m%d-%H%M%S")
        try:
            sinks.append(
                FlightRecorder.open_dir(run_dir, cfg, policy_file=policy_file, timeline=timeline)
            )
        except (OSError, LogError) as exc:
            where = Path(cfg.source).name if cfg.source else "config"
            why = getattr(exc, "strerror", None) or str(exc)
            msg = f"cannot record into {run_dir}: {why}"
            raise ConfigError(where, "telemetry.log_dir", msg) from None
    return sinks


async def run_daemon(cfg: Config) -> int:
    """The drone daemon: hardware drivers, wall clock, ground link, until SIGTERM/SIGINT."""
    from swooper_rt.watchdog import Watchdog

    choice = choose_pilot(cfg)
    if choice.error:
        log.error("policy refused, the drone will not arm: %s", choice.error)
    wd = Watchdog()
    sinks = daemon_sinks(cfg, choice.policy.path if choice.policy is not None else None)
    rt = build_runtime(cfg, WallClock(), pilot=choice, sinks=sinks, kick=wd.kick)
    try:
        return await serve(rt, wd)
    finally:
        for s in sinks:
            with contextlib.suppress(Exception):
                s.close()


async def serve(rt: Runtime, wd: Any) -> int:
    """The daemon's life of an assembled runtime: start the drivers and the ground link,
    report ready, fly until SIGTERM/SIGINT (in the air: land first), exit code 0."""
    cfg = rt.cfg
    server = None
    try:
        with rt.catching_stops():
            await rt.start()
            if cfg.ground.enabled:
                from swooper_rt.ground.wiring import attach_ground_link

                server = await attach_ground_link(rt)
        if rt.stop.requested:
            log.info("%s while starting: stopping before the first tick", rt.stop.reason)
            await rt.shutdown()
            return 0
        return await _fly(rt, wd)
    finally:
        if server is not None:
            with contextlib.suppress(Exception):
                await server.close()


async def _fly(rt: Runtime, wd: Any) -> int:
    """Run until SIGTERM/SIGINT: in the air, land first (``swooper_rt.stopping``)."""
    wd.ready("swooper-rt running")
    await rt.run()
    wd.stopping()
    return 0
