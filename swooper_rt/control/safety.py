"""Safety supervisor: arming preconditions, in-flight checks and the escalation ladder (pure).

Ladder (levels only go up while flying, with one exception: BLIND_DESCENT steps
down to LAND when mocap comes back, a controlled landing being safer than a
dead-reckoned one; levels reset when the drone is disarmed on the ground)::

    NOMINAL        pilot (policy / classical) may fly
    HOLD           latched fallback hover at the current position, then land
    LAND           fallback landing at the current xy
    BLIND_DESCENT  mocap lost: level, dead-reckoned vertical descent on the estimated hover thrust
    DISARM         motors off now (kill, or landed/blind descent over)

Each :class:`Fault` either escalates at once to the level :data:`REACTIONS` gives (a
hard limit: geofence, tilt, speed, non-finite action, mocap lost) or adds one to a score
that decays at ``score_decay_per_s``; when the score reaches ``escalate_score`` the
level goes up one rung and the score restarts. Scores decay; they do not reset on one
good sample. Every transition is reported with its reasons, and faults are counted by
kind (:attr:`Supervisor.counts`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum
from typing import Final

import numpy as np

from swooper_rt.config import EstimationConfig, SafetyConfig
from swooper_rt.samples import FcStatus, StateEstimate
from swooper_rt.vecmath import norm3, vec3


class Level(IntEnum):
    NOMINAL = 0
    HOLD = 1
    LAND = 2
    BLIND_DESCENT = 3
    DISARM = 4


class Fault(StrEnum):
    """What the supervisor reacts to (the value is the log's wording)."""

    MOCAP_LOST = "mocap lost"
    MOCAP_STALE = "mocap stale"
    IMU_STALE = "IMU stale"
    FC_LINK_DOWN = "flight controller link down"
    NONFINITE_ACTION = "non-finite action"
    NONFINITE_ESTIMATE = "non-finite estimate"
    GEOFENCE_BREACH = "geofence breach"
    TILT = "tilt"
    SPEED = "speed"
    OVERRUN_BURST = "loop overruns"
    STEP_ERROR = "control step error"
    STOP_REQUESTED = "stop requested"
    """SIGTERM or SIGINT in the air: a controlled landing, then the daemon stops."""
    KILL = "kill"
    DESCENT_OVER = "blind descent over"
    """The blind descent touched down (or timed out): motors off."""


REACTIONS: Final[dict[Fault, Level | None]] = {
    Fault.MOCAP_LOST: Level.BLIND_DESCENT,
    Fault.MOCAP_STALE: None,
    Fault.IMU_STALE: None,
    Fault.FC_LINK_DOWN: Level.LAND,
    Fault.NONFINITE_ACTION: Level.HOLD,
    Fault.NONFINITE_ESTIMATE: Level.BLIND_DESCENT,
    Fault.GEOFENCE_BREACH: Level.LAND,
    Fault.TILT: Level.HOLD,
    Fault.SPEED: Level.HOLD,
    Fault.OVERRUN_BURST: None,
    Fault.STEP_ERROR: None,
    Fault.STOP_REQUESTED: Level.LAND,
    Fault.KILL: Level.DISARM,
    Fault.DESCENT_OVER: Level.DISARM,
}
"""The level each fault raises the ladder to at once; None: one point of escalation score."""


@dataclass(slots=True)
class SafetyState:
    """One tick's assessment."""

    level: Level
    faults: list[Fault] = field(default_factory=list)
    """Faults seen this tick (empty when all is well)."""
    reasons: list[str] = field(default_factory=list)
    """The same, worded with their figures for the log."""
    transitions: list[str] = field(default_factory=list)
    """Level changes this tick, with reasons, for the log."""
    score: float = 0.0


def arming_check(
    est: StateEstimate,
    cfg: SafetyConfig,
    ecfg: EstimationConfig,
    policy_ok: bool,
    rate_ok: bool,
    fc: FcStatus | None,
) -> tuple[bool, list[str]]:
    """Arming preconditions; returns (ok, reasons it is not)."""
    why: list[str] = []
    if not est.valid or est.mocap_age > ecfg.mocap_timeout_s:
        why.append("mocap not fresh")
    elif not rate_ok:
        why.append(f"mocap rate {est.mocap_rate_hz:.0f} Hz out of bounds")
    if est.imu_age > ecfg.imu_timeout_s:
        why.append("IMU not fresh")
    if not policy_ok:
        why.append("policy self-test not passed")
    if est.valid and not inside_geofence(est.position, cfg):
        why.append("outside geofence")
    if est.valid:
        tilt = tilt_deg(est.euler)
        if tilt > cfg.arm_max_tilt_deg:
            why.append(f"not level ({tilt:.1f} deg)")
        if norm3(est.velocity) > cfg.arm_max_speed_mps:
            why.append("not still")
    if fc is not None:
        if not fc.link_ok:
            why.append("flight controller link down")
        if fc.arming_disable_flags:
            why.append("FC arming disabled: " + ", ".join(fc.arming_disable_flags))
        if cfg.min_battery_v > 0 and fc.battery_v is not None and fc.battery_v < cfg.min_battery_v:
            why.append(f"battery {fc.battery_v:.2f} V below {cfg.min_battery_v:.2f} V")
    return not why, why


def inside_geofence(p: Sequence[float] | np.ndarray, cfg: SafetyConfig) -> bool:
    """Whether position ``p`` (m, world) lies inside the geofence box (bounds included)."""
    g = cfg.geofence
    x, y, z = vec3(p)
    lo, hi = g.min, g.max
    return lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]


def tilt_deg(euler: Sequence[float] | np.ndarray) -> float:
    """The larger of |roll| and |pitch| (deg) of ZYX Euler angles (rad)."""
    roll, pitch = float(euler[0]), float(euler[1])
    return math.degrees(max(abs(roll), abs(pitch)))


class Supervisor:
    """Tracks faults over time and decides the level of the ladder."""

    def __init__(self, cfg: SafetyConfig, ecfg: EstimationConfig, period_s: float) -> None:
        self.cfg = cfg
        self.ecfg = ecfg
        self.period_s = period_s
        self.level = Level.NOMINAL
        self.score = 0.0
        self._t_last: float | None = None
        self._overruns: list[float] = []
        self.counts: dict[Fault, int] = dict.fromkeys(Fault, 0)
        """How often each fault was seen (in flight: each tick it lasts counts)."""

    def reset(self) -> None:
        """Back to NOMINAL; only when disarmed on the ground."""
        self.level = Level.NOMINAL
        self.score = 0.0
        self._overruns.clear()

    def report(self, fault: Fault, t: float, reason: str | None = None) -> list[str]:
        """One fault seen at ``t`` outside :meth:`assess` (a bad pilot action, a step error,
        a kill, a stop request); ``reason`` words it for the log (default: the fault's
        name). Returns the level transitions it caused."""
        state = SafetyState(self.level)
        self._fault(state, fault, t, fault.value if reason is None else reason)
        return state.transitions

    def kill(self, t: float, reason: str = "kill") -> list[str]:
        """Disarm now (an operator kill); the transitions, as :meth:`report`."""
        return self.report(Fault.KILL, t, reason)

    def assess(
        self,
        t: float,
        est: StateEstimate,
        flying: bool,
        overrun: bool = False,
        fc: FcStatus | None = None,
    ) -> SafetyState:
        """Evaluate this tick's faults and return the (possibly escalated) level."""
        cfg, ecfg = self.cfg, self.ecfg
        dt = 0.0 if self._t_last is None else max(0.0, t - self._t_last)
        self._t_last = t
        self.score = max(0.0, self.score - cfg.score_decay_per_s * dt)
        state = SafetyState(self.level)
        if overrun:
            self._overruns.append(t)
        if self._overruns and t - self._overruns[0] > 1.0:
            self._overruns = [x for x in self._overruns if t - x <= 1.0]
        if not flying:
            return state
        if (
            self.level == Level.BLIND_DESCENT
            and est.valid
            and est.mocap_age <= ecfg.mocap_timeout_s
        ):
            # the one step down the ladder: mocap is back, so land with it instead of blind
            state.transitions.append("safety BLIND_DESCENT -> LAND: mocap back")
            self.level = Level.LAND
        age = est.mocap_age
        if age > cfg.mocap_lost_s:
            self._fault(state, Fault.MOCAP_LOST, t, f"mocap lost ({age:.2f} s)")
        elif age > ecfg.mocap_timeout_s:
            self._fault(state, Fault.MOCAP_STALE, t, f"mocap stale ({age:.2f} s)")
        if est.imu_age > ecfg.imu_timeout_s:
            self._fault(state, Fault.IMU_STALE, t, f"IMU stale ({est.imu_age:.2f} s)")
        if fc is not None and not fc.link_ok:
            self._fault(state, Fault.FC_LINK_DOWN, t, Fault.FC_LINK_DOWN.value)
        px, py, pz = est.position
        vx, vy, vz = est.velocity
        if not math.isfinite(px + py + pz + vx + vy + vz):
            self._fault(state, Fault.NONFINITE_ESTIMATE, t, Fault.NONFINITE_ESTIMATE.value)
        elif age <= cfg.mocap_lost_s:
            if not inside_geofence(est.position, cfg):
                self._fault(state, Fault.GEOFENCE_BREACH, t, Fault.GEOFENCE_BREACH.value)
            tilt = tilt_deg(est.euler)
            if tilt > cfg.max_tilt_deg:
                self._fault(state, Fault.TILT, t, f"tilt {tilt:.0f} deg")
            speed = math.sqrt(vx * vx + vy * vy + vz * vz)
            if speed > cfg.max_speed_mps:
                self._fault(state, Fault.SPEED, t, f"speed {speed:.1f} m/s")
        if len(self._overruns) >= cfg.overrun_burst:
            n = len(self._overruns)
            self._fault(state, Fault.OVERRUN_BURST, t, f"{n} loop overruns in 1 s")
            self._overruns.clear()
        state.level = self.level
        state.score = self.score
        return state

    def _fault(self, state: SafetyState, fault: Fault, t: float, reason: str) -> None:
        state.faults.append(fault)
        state.reasons.append(reason)
        self.counts[fault] += 1
        level = REACTIONS[fault]
        if level is None:
            self.score += 1.0
            if self.score >= self.cfg.escalate_score and self.level < Level.LAND:
                self._raise(state, Level(self.level + 1), t, f"escalation: {reason}")
        else:
            self._raise(state, level, t, reason)
        state.level = self.level

    def _raise(self, state: SafetyState, level: Level, t: float, reason: str) -> None:
        if level > self.level:
            state.transitions.append(f"safety {self.level.name} -> {level.name}: {reason}")
            self.level = level
            self.score = 0.0
