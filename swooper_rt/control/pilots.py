"""Pilots: what flies APPROACH..LIFT. The learned policy, or the classical grasp controller.

Both emit the same thing, a raw normalised action ``[thrust, rate_x, rate_y,
rate_z, gripper]`` that the core clips, checks and decodes with the policy
file's action scaling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

from swooper_rt.config import FallbackConfig
from swooper_rt.control.contract import ActionScaling, encode_action
from swooper_rt.control.fallback import FallbackController, Setpoint
from swooper_rt.control.mission import MissionOutput, Phase
from swooper_rt.control.policy import Policy
from swooper_rt.samples import ObjectEstimate, StateEstimate
from swooper_rt.vecmath import dist3, norm3


@dataclass(slots=True, init=False)
class PilotInput:
    """What a pilot sees in one tick. (``__init__`` written out so that it is compiled.)"""

    t: float
    est: StateEstimate
    obj: ObjectEstimate
    mission: MissionOutput
    observation: np.ndarray
    prev_action: np.ndarray

    def __init__(
        self,
        t: float,
        est: StateEstimate,
        obj: ObjectEstimate,
        mission: MissionOutput,
        observation: np.ndarray,
        prev_action: np.ndarray,
    ) -> None:
        self.t = t
        self.est = est
        self.obj = obj
        self.mission = mission
        self.observation = observation
        self.prev_action = prev_action


class Pilot(Protocol):
    name: str

    def reset(self, t: float, est: StateEstimate, last_thrust: float) -> None:
        """Called when the pilot takes over (bumpless hand-over)."""
        ...

    def act(self, inp: PilotInput) -> np.ndarray:
        """Raw (unclipped) normalised action."""
        ...


class PolicyPilot:
    """The learned MLP: action = network(observation)."""

    name = "policy"

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.obs_frame = policy.obs_frame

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

    name = "classical"
    PARAMETERS: ClassVar[tuple[str, ...]] = (
        "speed_mps", "lead_m", "close_lead_s", "overshoot_m", "brake_m", "settle_m",
        "settle_max_s", "pregrasp_speed_mps", "carry_speed_mps",
    )  # fmt: skip
    """The tuning keyword arguments of ``__init__`` (compiled: no signature to inspect)."""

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
        self._plan: dict | None = None
        self._lift_plan: dict | None = None
        self._closing = False

    def reset(self, t: float, est: StateEstimate, last_thrust: float) -> None:
        """Take over from the stable hover the mission hands over in (its envelope)."""
        self.ctrl.reset_steady(last_thrust, est)
        self._plan = None
        self._lift_plan = None
        self._closing = False

    def _make_plan(self, t: float, est: StateEstimate, grasp: np.ndarray, yaw: float) -> dict:
        """Pre-grasp point ``lead_m`` behind the grasp point along the grasp heading: the
        fingers close across the drone's y axis, so the swoop must run along its x axis."""
        start = est.position.copy()
        direction = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        pre = grasp - self.lead * direction
        pre[2] = grasp[2]
        d_pre = float(np.linalg.norm(pre - start))
        t_pre = max(1.0, 1.875 * d_pre / self.pre_speed)  # min-jerk peak speed = 1.875 d/T
        # accelerate from rest at the pre-grasp point to swoop speed over the lead distance
        t_acc = 2.0 * self.lead / self.speed
        return {
            "t0": t, "start": start, "pre": pre, "grasp": grasp, "dir": direction,
            "t_pre": t_pre, "t_acc": t_acc,
        }  # fmt: skip

    def _approach_setpoint(
        self, t: float, plan: dict, yaw: float, est: StateEstimate
    ) -> tuple[Setpoint, bool]:
        """Setpoint of the approach plan at ``t``, and whether the swoop has begun.

        Between the pre-grasp move and the swoop the drone holds the pre-grasp point
        until it is on the line (within ``settle_m`` and slower than 0.15 m/s) or
        ``settle_max_s`` passed: a swoop started off the line passes beside the object.
        """
        tau = t - plan["t0"]
        if tau < plan["t_pre"]:
            s, ds, dds = min_jerk(tau / plan["t_pre"])
            seg = plan["pre"] - plan["start"]
            sp = Setpoint(
                plan["start"] + s * seg,
                yaw,
                seg * ds / plan["t_pre"],
                seg * dds / plan["t_pre"] ** 2,
            )
            return sp, False
        if plan.get("t_swoop") is None:
            err = dist3(est.position_f, plan["pre"])
            slow = norm3(est.velocity_f) < 0.15
            if (err < self.settle_m and slow) or tau - plan["t_pre"] > self.settle_max_s:
                plan["t_swoop"] = t
            else:
                return Setpoint(plan["pre"].copy(), yaw), False
        tau2 = t - plan["t_swoop"]
        acc = self.speed / plan["t_acc"]
        t_brake = self.overshoot / self.speed
        decel = self.speed**2 / (2.0 * self.brake)
        t_stop = self.speed / decel
        if tau2 < plan["t_acc"]:
            dist, vel, a = 0.5 * acc * tau2**2, acc * tau2, acc
        elif tau2 < plan["t_acc"] + t_brake:
            dist = self.lead + self.speed * (tau2 - plan["t_acc"])
            vel, a = self.speed, 0.0
        else:
            tb = min(tau2 - plan["t_acc"] - t_brake, t_stop)
            dist = self.lead + self.overshoot + self.speed * tb - 0.5 * decel * tb**2
            vel = self.speed - decel * tb
            a = -decel if tb < t_stop else 0.0
        pos = plan["pre"] + dist * plan["dir"]
        return Setpoint(pos, yaw, vel * plan["dir"], a * plan["dir"]), True

    def _gripper_for_arrival(self, est: StateEstimate, grasp: np.ndarray, planned: float) -> float:
        """Close once the drone's predicted arrival at the grasp point (from its actual
        position and velocity along the approach) is within ``close_lead_s``."""
        if self._closing:
            return -1.0
        to_go = grasp - est.position
        dist = norm3(to_go)
        closing_speed = float(est.velocity @ to_go) / max(dist, 1e-6)
        if planned < 0 and (
            dist < 0.03 or (closing_speed > 0.1 and dist / closing_speed <= self.close_lead)
        ):
            self._closing = True
            return -1.0
        return 1.0

    def act(self, inp: PilotInput) -> np.ndarray:
        m, est, t = inp.mission, inp.est, inp.t
        if m.phase in (Phase.APPROACH, Phase.GRASP):
            if self._plan is None:
                self._plan = self._make_plan(t, est, m.position.copy(), m.yaw)
            sp, in_swoop = self._approach_setpoint(t, self._plan, m.yaw, est)
            gripper = self._gripper_for_arrival(est, m.position, -1.0 if in_swoop else 1.0)
        else:  # LIFT: carry to the terminal point, holding the object
            if self._lift_plan is None:
                self._lift_plan = {"t0": t, "start": est.position.copy(), "v0": est.velocity.copy()}
            lp = self._lift_plan
            seg = m.position - lp["start"]
            dur = max(1.0, 1.875 * float(np.linalg.norm(seg)) / self.carry_speed)
            s, ds, dds = min_jerk((t - lp["t0"]) / dur)
            decay = math.exp(-(t - lp["t0"]) / 0.3)
            sp = Setpoint(
                lp["start"] + s * seg,
                m.yaw,
                seg * ds / dur + lp["v0"] * decay,
                seg * dds / dur**2,
            )
            gripper = -1.0
        cmd = self.ctrl.compute(est, sp, t, gripper)
        return encode_action(cmd, self.scaling)
