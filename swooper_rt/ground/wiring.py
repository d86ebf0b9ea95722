"""Wires the ground-link server into a running :class:`~swooper_rt.app.Runtime`.

Commands from the ground station become :class:`OperatorCommand` s for the
core (answered at once with the mission's accepted/rejected reason, applied
on the next tick); the status publisher reads the last tick and the loop's
timing. Everything runs on the event loop; nothing here touches the tick.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swooper_rt.control import commands
from swooper_rt.ground.protocol import Command, Reply
from swooper_rt.ground.server import CommandServer

if TYPE_CHECKING:
    from swooper_rt.app import Runtime


def operator_command(cmd: Command) -> commands.OperatorCommand:
    """The core's command for a validated ground command (grasp target: m, world; yaw rad)."""
    target = None
    if cmd.target is not None:
        x, y, z = cmd.target.position
        target = (float(x), float(y), float(z), float(cmd.target.yaw))
    return commands.OperatorCommand(commands.Command(cmd.name), target)


def command_handler(rt: Runtime):
    """A :data:`~swooper_rt.ground.server.CommandHandler` driving ``rt.core``."""

    def handle(cmd: Command) -> Reply:
        reply = rt.core.command(operator_command(cmd), rt.clock.now())
        return Reply(reply.accepted, reply.reason, reply.phase)

    return handle


def _vec(v: np.ndarray | None) -> list[float] | None:
    return None if v is None else [float(x) for x in v]


def runtime_status(rt: Runtime) -> dict[str, Any]:
    """Phase, safety, battery, estimate, rates, OTE and loop timing (SI, world / body FLU)."""
    last = rt.loop.last
    now = rt.clock.now()
    core = rt.core.status(now)
    fc = core.fc
    est = last.estimate if last is not None else core.estimate
    status: dict[str, Any] = {
        "t": float(last.t) if last is not None else now,
        "phase": core.phase.value,
        "safety_level": core.level.name,
        "safety_reasons": list(last.reasons) if last is not None else [],
        "armed": bool(last.armed) if last is not None else False,
        "pilot": str(last.pilot) if last is not None else "off",
        "battery_v": fc.battery_v if fc is not None else None,
        "fc_link_ok": fc.link_ok if fc is not None else False,
        "estimate_valid": bool(est.valid),
        "position_m": _vec(est.position),
        "velocity_mps": _vec(est.velocity),
        "euler_rad": _vec(est.euler),
        "body_rates_radps": _vec(est.omega),
        "rates_cmd_radps": _vec(last.command.rates) if last is not None else None,
        "thrust_cmd_mps2": float(last.command.thrust) if last is not None else None,
        "throttle": float(last.throttle) if last is not None else None,
        "ote_gain": core.ote_gain,
        "ote_hover_throttle": core.ote_hover_throttle,
        "loop": {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in rt.loop.stats.summary().items()
        },
    }
    return status


async def attach_ground_link(rt: Runtime) -> CommandServer:
    """Build, start and schedule the ground link of ``rt`` (``rt.cfg.ground``).

    The server is bound before this returns (a bad bind or key is a
    :class:`~swooper_rt.config.ConfigError` now, not later); its run task is
    appended to ``rt.extra_tasks`` and ends with the runtime.
    """
    config_dir = Path(rt.cfg.source).parent if rt.cfg.source else Path.cwd()
    server = CommandServer(
        rt.cfg.ground,
        command_handler(rt),
        lambda: runtime_status(rt),
        config_dir,
        config_name=Path(rt.cfg.source).name if rt.cfg.source else "config",
    )
    await server.start()

    async def serve() -> None:
        try:
            await server.run()
        finally:
            await server.close()

    rt.extra_tasks.append(serve)
    return server
