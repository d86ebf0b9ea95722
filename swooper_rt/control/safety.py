"""Safety supervisor: arming preconditions, in-flight checks and the escalation ladder (pure).

Ladder (levels only go up while flying, with one exception: BLIND_DESCENT steps
down to LAND when mocap comes back, a controlled landing being safer than a
dead-reckoned one; levels reset when the drone is disarmed on the ground)::

    NOMINAL        pilot (policy / classical) may fly
    HOLD           latched fallback hover at the current position, then land
    LAND           fallback landing at the current xy
    BLIND_DESCENT  mocap lost: level, dead-reckoned vertical descent on the estimated hover thrust
    DISARM         motors off now (kill, or landed/blind descent over)

Each fault either escalates at once (a hard limit: geofence, tilt, speed,
non-finite action, mocap lost) or adds to a score that decays at
``score_decay_per_s``; when the score reaches ``escalate_score`` the level goes
up one rung and the score restarts. Scores decay; they do not reset on one good
sample. Every transition is reported with its reasons.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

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


@dataclass(slots=True, init=False)
class SafetyState:
    """One tick's assessment."""

    level: Level
    reasons: list[str]
    """Faults seen this tick (empty when all is well)."""
    transitions: list[str]
    """Level changes this tick, with reasons, for the log."""
    score: float

    def __init__(
        self,
        level: Level,
        reasons: list[str] | None = None,
        transitions: list[str] | None = None,
        score: float = 0.0,
    ) -> None:
        self.level = level
        self.reasons = [] if reasons is None else reasons
        self.transitions = [] if transitions is None else transitions
        self.score = score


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
    if est.valid and not inside_geofence(est.position_f, cfg):
        why.append("outside geofence")
    if est.valid:
        tilt = tilt_deg(est.euler_f)
        if tilt > cfg.arm_max_tilt_deg:
            why.append(f"not level ({tilt:.1f} deg)")
        if norm3(est.velocity_f) > cfg.arm_max_speed_mps:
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
        self.t_level = 0.0
        self.counts: dict[str, int] = {}
        self._required: list[str] = []

    def reset(self, t: float) -> None:
        """Back to NOMINAL; only when disarmed on the ground."""
        self.level = Level.NOMINAL
        self.score = 0.0
        self.t_level = t
        self._overruns.clear()

    def _raise(self, state: SafetyState, level: Level, t: float, reason: str) -> None:
        if level > self.level:
            state.transitions.append(f"safety {self.level.name} -> {level.name}: {reason}")
            self.level = level
            self.t_level = t
            self.score = 0.0

    def require(self, level: Level, t: float, reason: str) -> None:
        """Raise the ladder to at least ``level`` from outside the tick (a stop request);
        the next :meth:`assess` reports the transition."""
        state = SafetyState(self.level)
        self._raise(state, level, t, reason)
        self._required += state.transitions

    def kill(self, t: float, reason: str = "kill") -> SafetyState:
        state = SafetyState(self.level, [reason])
        self._raise(state, Level.DISARM, t, reason)
        state.level = self.level
        return state

    def assess(
        self,
        t: float,
        est: StateEstimate,
        flying: bool,
        action_finite: bool = True,
        overrun: bool = False,
        fc: FcStatus | None = None,
    ) -> SafetyState:
        """Evaluate this tick's faults and return the (possibly escalated) level."""
        cfg, ecfg = self.cfg, self.ecfg
        dt = 0.0 if self._t_last is None else max(0.0, t - self._t_last)
        self._t_last = t
        self.score = max(0.0, self.score - cfg.score_decay_per_s * dt)
        state = SafetyState(self.level)
        if self._required:
            state.transitions += self._required
            self._required = []
        reasons = state.reasons
        if overrun:
            self._overruns.append(t)
        if self._overruns and t - self._overruns[0] > 1.0:
            self._overruns = [x for x in self._overruns if t - x <= 1.0]
        if not flying:
            if not action_finite:
                reasons.append("non-finite action")
            state.level = self.level
            return state

        if (
            self.level == Level.BLIND_DESCENT
            and est.valid
            and est.mocap_age <= ecfg.mocap_timeout_s
        ):
            # the one step down the ladder: mocap is back, so land with it instead of blind
            state.transitions.append("safety BLIND_DESCENT -> LAND: mocap back")
            self.level = Level.LAND
            self.t_level = t
        if est.mocap_age > cfg.mocap_lost_s:
            reasons.append(f"mocap lost ({est.mocap_age:.2f} s)")
            self._raise(state, Level.BLIND_DESCENT, t, reasons[-1])
        elif est.mocap_age > ecfg.mocap_timeout_s:
            reasons.append(f"mocap stale ({est.mocap_age:.2f} s)")
            self._add(state, t, 1.0, reasons[-1])
        if est.imu_age > ecfg.imu_timeout_s:
            reasons.append(f"IMU stale ({est.imu_age:.2f} s)")
            self._add(state, t, 1.0, reasons[-1])
        if fc is not None and not fc.link_ok:
            reasons.append("flight controller link down")
            self._raise(state, Level.LAND, t, reasons[-1])
        if not action_finite:
            reasons.append("non-finite action")
            self._raise(state, Level.HOLD, t, reasons[-1])
        px, py, pz = est.position_f
        vx, vy, vz = est.velocity_f
        if not math.isfinite(px + py + pz + vx + vy + vz):
            reasons.append("non-finite estimate")
            self._raise(state, Level.BLIND_DESCENT, t, reasons[-1])
        elif est.mocap_age <= cfg.mocap_lost_s:
            if not inside_geofence(est.position_f, cfg):
                reasons.append("geofence breach")
                self._raise(state, Level.LAND, t, reasons[-1])
            tilt = tilt_deg(est.euler_f)
            if tilt > cfg.max_tilt_deg:
                reasons.append(f"tilt {tilt:.0f} deg")
                self._raise(state, Level.HOLD, t, reasons[-1])
            speed = math.sqrt(vx * vx + vy * vy + vz * vz)
            if speed > cfg.max_speed_mps:
                reasons.append(f"speed {speed:.1f} m/s")
                self._raise(state, Level.HOLD, t, reasons[-1])
        if len(self._overruns) >= cfg.overrun_burst:
            reasons.append(f"{len(self._overruns)} loop overruns in 1 s")
            self._add(state, t, 1.0, reasons[-1])
            self._overruns.clear()
        for r in reasons:
            key = r.split(" (")[0].split(" 0")[0]
            self.counts[key] = self.counts.get(key, 0) + 1
        state.level = self.level
        state.score = self.score
        return state

    def _add(self, state: SafetyState, t: float, amount: float, reason: str) -> None:
        self.score += amount
        if self.score >= self.cfg.escalate_score and self.level < Level.LAND:
            self._raise(state, Level(self.level + 1), t, f"escalation: {reason}")
