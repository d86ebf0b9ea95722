"""Pilots: what flies APPROACH..LIFT. The learned policy, or the classical grasp controller.

Both emit the same thing, a raw normalised action ``[thrust, rate_x, rate_y,
rate_z, gripper]`` that the core clips, checks and decodes with the policy
file's action scaling.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import ClassVar, Protocol

import numpy as np

from swooper_rt.config import FallbackConfig
from swooper_rt.control.contract import ActionScaling, encode_action
from swooper_rt.control.fallback import FallbackController, Setpoint
from swooper_rt.control.mission import MissionOutput
from swooper_rt.control.phases import Phase
from swooper_rt.control.policy import Policy
from swooper_rt.estimates import Vec3
from swooper_rt.samples import ObjectEstimate, StateEstimate
from swooper_rt.vecmath import dist3, norm3


class PilotKind(StrEnum):
    """Who flew a tick: the grasp pilots, the fallback controller, the blind descent, or
    nobody (disarmed)."""

    POLICY = "policy"
    CLASSICAL = "classical"
    FALLBACK = "fallback"
    BLIND = "blind"
    OFF = "off"


@dataclass(frozen=True, slots=True)
class PilotInput:
    """What a pilot sees in one tick (s; the estimate, the object, the mission's output);
    ``observation`` the policy's 17 values, ``prev_action`` the normalised action applied
    last tick."""

    t: float
    est: StateEstimate
    obj: ObjectEstimate
    mission: MissionOutput
    observation: np.ndarray
    prev_action: Sequence[float]


class Pilot(Protocol):
    name: PilotKind

    def reset(self, t: float, est: StateEstimate, last_thrust: float) -> None:
        """Called when the pilot takes over (bumpless hand-over)."""
        ...

    def act(self, inp: PilotInput) -> Sequence[float] | np.ndarray:
        """Raw (unclipped) normalised action, 5 values."""
        ...


class PolicyPilot:
    """The learned MLP: action = network(observation)."""

    name = PilotKind.POLICY

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def reset(self, t: float, est: StateEstimate, last_thrust: float) -> None:
        return None

    def act(self, inp: PilotInput) -> np.ndarray:
        return self.policy(inp.observation)


def min_jerk(s: float) -> tuple[float, float, float]:
    """Minimum-jerk progress, its first and second derivatives for s in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    dp = 30 * s**2 - 60 * s**3 + 30 * s**4
    ddp = 60 * s - 180 * s**2 + 120 * s**3
    return p, dp, ddp


class ApproachPlan:
    """One grasp approach of :class:`ClassicalPilot` (world, m; s on the runtime clock): a
    minimum-jerk move from ``start`` to the pre-grasp point ``pre`` over ``t_pre``, a hold
    until on the line, then the swoop through ``grasp`` along the unit ``direction``,
    accelerating over ``t_acc``; ``t_swoop`` is when the swoop began (None before)."""

    def __init__(
        self,
        t0: float,
        start: Vec3,
        pre: Vec3,
        grasp: Vec3,
        direction: Vec3,
        t_pre: float,
        t_acc: float,
    ) -> None:
        self.t0 = t0
        self.start = start
        self.pre = pre
        self.grasp = grasp
        self.direction = direction
        self.t_pre = t_pre
        self.t_acc = t_acc
        self.t_swoop: float | None = None


class LiftPlan:
    """The carry after a grasp: from ``start`` (m, world) with the velocity ``v0`` (m/s)
    the drone had at ``t0`` (s); ``duration`` (s) of the move to ``goal``, computed when the
    goal is first seen (and again if it moves)."""

    def __init__(self, t0: float, start: Vec3, v0: Vec3) -> None:
        self.t0 = t0
        self.start = start
        self.v0 = v0
        self.goal: Vec3 | None = None
        self.duration = 1.0


class ClassicalPilot:
    """Trajectory-based grasp controller (the baseline the paper argues against).

    From the hand-over point it flies to a pre-grasp point ``lead_m`` behind the
    grasp point (along the approach direction), then swoops through the grasp
    point at ``speed_mps`` on a straight line (holding the speed for
    ``overshoot_m`` past it, then braking to a stop within ``brake_m``), closing
    the gripper ``close_lead_s`` before the arrival predicted from the drone's
    actual position and velocity, and after the grasp carries
    the object to the terminal point on a minimum-jerk trajectory. The
    fallback controller's cascaded loops track the trajectory with feed-forward.
    """

    name = PilotKind.CLASSICAL
    PARAMETERS: ClassVar[tuple[str, ...]] = (
        "speed_mps", "lead_m", "close_lead_s", "overshoot_m", "brake_m", "settle_m",
        "settle_max_s", "pregrasp_speed_mps", "carry_speed_mps",
    )  # fmt: skip
    """The tuning keyword arguments of ``__init__``."""

    def __init__(
        self,
        fallback_cfg: FallbackConfig,
        scaling: ActionScaling,
        speed_mps: float = 1.2,
        lead_m: float = 0.5,
        close_lead_s: float = 0.10,
        overshoot_m: float = 0.25,
        brake_m: float = 0.5,
        settle_m: float = 0.02,
        settle_max_s: float = 1.5,
        pregrasp_speed_mps: float = 1.0,
        carry_speed_mps: float = 1.0,
    ) -> None:
        self.ctrl = FallbackController(fallback_cfg)
        self.scaling = scaling
        self.speed = speed_mps
        self.lead = lead_m
        self.close_lead = close_lead_s
        self.overshoot = overshoot_m
        self.brake = brake_m
        self.settle_m = settle_m
        self.settle_max_s = settle_max_s
        self.pre_speed = pregrasp_speed_mps
        self.carry_speed = carry_speed_mps
        self._plan: ApproachPlan | None = None
        self._lift_plan: LiftPlan | None = None
        self._closing = False

    def reset(self, t: float, est: StateEstimate, last_thrust: float) -> None:
        """Take over from the stable hover the mission hands over in (its envelope)."""
        self.ctrl.reset_steady(last_thrust, est)
        self._plan = None
        self._lift_plan = None
        self._closing = False

    def _make_plan(self, t: float, est: StateEstimate, grasp: Vec3, yaw: float) -> ApproachPlan:
        """Pre-grasp point ``lead_m`` behind the grasp point along the grasp heading: the
        fingers close across the drone's y axis, so the swoop must run along its x axis."""
        gx, gy, gz = grasp
        dx, dy = math.cos(yaw), math.sin(yaw)
        pre = (gx - self.lead * dx, gy - self.lead * dy, gz)
        d_pre = float(np.linalg.norm(np.array(pre) - np.array(est.position)))
        t_pre = max(1.0, 1.875 * d_pre / self.pre_speed)  # min-jerk peak speed = 1.875 d/T
        # accelerate from rest at the pre-grasp point to swoop speed over the lead distance
        t_acc = 2.0 * self.lead / self.speed
        return ApproachPlan(t, est.position, pre, grasp, (dx, dy, 0.0), t_pre, t_acc)

    def _approach_setpoint(
        self, t: float, plan: ApproachPlan, yaw: float, est: StateEstimate
    ) -> tuple[Setpoint, bool]:
        """Setpoint of the approach plan at ``t``, and whether the swoop has begun.

        Between the pre-grasp move and the swoop the drone holds the pre-grasp point
        until it is on the line (within ``settle_m`` and slower than 0.15 m/s) or
        ``settle_max_s`` passed: a swoop started off the line passes beside the object.
        """
        tau = t - plan.t0
        px, py, pz = plan.pre
        if tau < plan.t_pre:
            s, ds, dds = min_jerk(tau / plan.t_pre)
            x0, y0, z0 = plan.start
            sx, sy, sz = px - x0, py - y0, pz - z0
            t_pre = plan.t_pre
            t_pre2 = t_pre**2
            sp = Setpoint(
                (x0 + s * sx, y0 + s * sy, z0 + s * sz),
                yaw,
                (sx * ds / t_pre, sy * ds / t_pre, sz * ds / t_pre),
                (sx * dds / t_pre2, sy * dds / t_pre2, sz * dds / t_pre2),
            )
            return sp, False
        t_swoop = plan.t_swoop
        if t_swoop is None:
            err = dist3(est.position, plan.pre)
            slow = norm3(est.velocity) < 0.15
            if (err < self.settle_m and slow) or tau - plan.t_pre > self.settle_max_s:
                t_swoop = plan.t_swoop = t
            else:
                return Setpoint(plan.pre, yaw), False
        tau2 = t - t_swoop
        acc = self.speed / plan.t_acc
        t_brake = self.overshoot / self.speed
        decel = self.speed**2 / (2.0 * self.brake)
        t_stop = self.speed / decel
        if tau2 < plan.t_acc:
            dist, vel, a = 0.5 * acc * tau2**2, acc * tau2, acc
        elif tau2 < plan.t_acc + t_brake:
            dist = self.lead + self.speed * (tau2 - plan.t_acc)
            vel, a = self.speed, 0.0
        else:
            tb = min(tau2 - plan.t_acc - t_brake, t_stop)
            dist = self.lead + self.overshoot + self.speed * tb - 0.5 * decel * tb**2
            vel = self.speed - decel * tb
            a = -decel if tb < t_stop else 0.0
        ux, uy, uz = plan.direction
        pos = (px + dist * ux, py + dist * uy, pz + dist * uz)
        return Setpoint(pos, yaw, (vel * ux, vel * uy, vel * uz), (a * ux, a * uy, a * uz)), True

    def _gripper_for_arrival(self, est: StateEstimate, grasp: Vec3, planned: float) -> float:
        """Close once the drone's predicted arrival at the grasp point (from its actual
        position and velocity along the approach) is within ``close_lead_s``."""
        if self._closing:
            return -1.0
        gx, gy, gz = grasp
        x, y, z = est.position
        to_go = (gx - x, gy - y, gz - z)
        dist = norm3(to_go)
        closing_speed = float(np.array(est.velocity) @ np.array(to_go)) / max(dist, 1e-6)
        if planned < 0 and (
            dist < 0.03 or (closing_speed > 0.1 and dist / closing_speed <= self.close_lead)
        ):
            self._closing = True
            return -1.0
        return 1.0

    def _lift_setpoint(self, t: float, est: StateEstimate, goal: Vec3, yaw: float) -> Setpoint:
        """Minimum-jerk carry from where LIFT began to ``goal``, with the velocity the drone
        had then fading out (time constant 0.3 s) on top of the trajectory's own."""
        lp = self._lift_plan
        if lp is None:
            lp = self._lift_plan = LiftPlan(t, est.position, est.velocity)
        gx, gy, gz = goal
        x0, y0, z0 = lp.start
        sx, sy, sz = gx - x0, gy - y0, gz - z0
        if goal != lp.goal:
            lp.goal = goal
            length = float(np.linalg.norm(np.array((sx, sy, sz))))
            lp.duration = max(1.0, 1.875 * length / self.carry_speed)
        dur = lp.duration
        s, ds, dds = min_jerk((t - lp.t0) / dur)
        decay = math.exp(-(t - lp.t0) / 0.3)
        vx, vy, vz = lp.v0
        dur2 = dur**2
        return Setpoint(
            (x0 + s * sx, y0 + s * sy, z0 + s * sz),
            yaw,
            (sx * ds / dur + vx * decay, sy * ds / dur + vy * decay, sz * ds / dur + vz * decay),
            (sx * dds / dur2, sy * dds / dur2, sz * dds / dur2),
        )

    def act(self, inp: PilotInput) -> list[float]:
        m, est, t = inp.mission, inp.est, inp.t
        goal = m.position
        if m.phase in (Phase.APPROACH, Phase.GRASP):
            if self._plan is None:
                self._plan = self._make_plan(t, est, goal, m.yaw)
            sp, in_swoop = self._approach_setpoint(t, self._plan, m.yaw, est)
            gripper = self._gripper_for_arrival(est, goal, -1.0 if in_swoop else 1.0)
        else:  # LIFT: carry to the terminal point, holding the object
            sp = self._lift_setpoint(t, est, goal, m.yaw)
            gripper = -1.0
        cmd = self.ctrl.compute(est, sp, t, gripper)
        return encode_action(cmd, self.scaling)
