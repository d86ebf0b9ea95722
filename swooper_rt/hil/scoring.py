"""How a HIL mission went: the watch that follows its ticks, and its scored result.

:class:`MissionWatch` sees every tick (``stop_when`` of :meth:`Runtime.run`) and says when
the mission is over (disarmed after flying, crashed, or out of time); :func:`score` turns the
twin's truth and events and the watch's record into a :class:`MissionResult`. The twin is
any object with the :class:`~swooper_rt.hil.twin.Twin`'s truth, events and ``crashed``: the
in-process twin, or the proxy of one in its own process (``--wire``, ``--fc sitl``).
Success = the object was carried to the terminal point and the drone landed disarmed without
a crash.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from swooper_rt.control.phases import FLYING_PHASES, Phase

if TYPE_CHECKING:
    from swooper_rt.app import Runtime
    from swooper_rt.control.core import TickResult
    from swooper_rt.hil.scenario import Scenario
    from swooper_rt.hil.twin import Twin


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
class MissionWatch:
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


def score(
    rt: Runtime, twin: Twin, watch: MissionWatch, seed: int, wall: float, scenario: Scenario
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
        stopped_by=rt.stop.reason,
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
