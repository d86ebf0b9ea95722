"""The policy's observation and action contract (paper eq. 1; docs/architecture.md).

Observation, 17 floats, in this order::

    p - p_d (3) | roll, pitch (2) | wrap(yaw - yaw_d) (1) | v (3) | omega (3, body FLU) |
    a_{t-1} (5)

``p - p_d`` and ``v`` in the desired-yaw frame (world axes turned by yaw_d about z).

Action, 5 floats in [-1, 1]: ``[thrust, rate_x, rate_y, rate_z, gripper]``.
The scale factors that turn it into SI belong to the policy file
(:class:`ActionScaling`); the same scaling encodes a fallback command back into
an action so that ``a_{t-1}`` is always the action actually applied.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import wrap_angle
from swooper_rt.samples import CtbrCommand, StateEstimate
from swooper_rt.vecmath import clamp

OBS_LAYOUT: Final[tuple[str, ...]] = (
    "pos_err_x", "pos_err_y", "pos_err_z",
    "roll", "pitch", "yaw_err",
    "vel_x", "vel_y", "vel_z",
    "omega_x", "omega_y", "omega_z",
    "prev_thrust", "prev_rate_x", "prev_rate_y", "prev_rate_z", "prev_gripper",
)  # fmt: skip
ACTION_LAYOUT: Final[tuple[str, ...]] = ("thrust", "rate_x", "rate_y", "rate_z", "gripper")
OBS_DIM: Final = len(OBS_LAYOUT)
ACT_DIM: Final = len(ACTION_LAYOUT)

OBS_FRAME: Final = "desired"
"""The observation frame (a policy file's manifest ``obs_frame`` must name it): ``p - p_d``
and ``v`` turned to the desired yaw. The body's heading in that frame is the observation's
own yaw error, so the observation always says which way the body points; in the world
frame, or one fixed at the hand-over heading, it does not once the desired yaw differs
from that heading, and learning failed there (docs/training.md)."""


@dataclass(frozen=True)
class ActionScaling:
    """Affine map from the normalised action to SI.

    thrust [m/s^2] = thrust_offset + thrust_scale * a[0];
    rates [rad/s] = rate_scale * a[1:4] (body FLU);
    gripper width (normalised) = a[4].
    """

    thrust_offset: float = GRAVITY
    thrust_scale: float = GRAVITY
    rate_scale: tuple[float, float, float] = (6.0, 6.0, 3.0)

    def to_dict(self) -> dict:
        return {
            "thrust_offset": self.thrust_offset,
            "thrust_scale": self.thrust_scale,
            "rate_scale": list(self.rate_scale),
        }

    def limit(self, cmd: CtbrCommand) -> CtbrCommand:
        """``cmd`` limited to what a normalised action in [-1, 1] can express: thrust to
        ``thrust_offset +- thrust_scale`` (m/s^2), each body rate to ``+-rate_scale``
        (rad/s), the gripper to [-1, 1]. A command another controller applies in the
        policy's place is limited so, so that ``a_{t-1}`` is the action actually applied."""
        t0, ts = self.thrust_offset, self.thrust_scale
        r0, r1, r2 = cmd.rates
        s0, s1, s2 = self.rate_scale
        return CtbrCommand(
            clamp(cmd.thrust, t0 - ts, t0 + ts),
            (clamp(r0, -s0, s0), clamp(r1, -s1, s1), clamp(r2, -s2, s2)),
            clamp(cmd.gripper, -1.0, 1.0),
        )

    @classmethod
    def from_dict(cls, d: dict) -> ActionScaling:
        rs = tuple(float(x) for x in d["rate_scale"])
        if len(rs) != 3:
            raise ValueError("rate_scale must have 3 values")
        s = cls(float(d["thrust_offset"]), float(d["thrust_scale"]), rs)  # type: ignore[arg-type]
        vals = (s.thrust_offset, s.thrust_scale, *s.rate_scale)
        if not all(math.isfinite(v) for v in vals) or s.thrust_scale <= 0 or min(rs) <= 0:
            raise ValueError("action scaling must be finite with positive scales")
        return s


def clip_action(values: Sequence[float]) -> list[float]:
    """The action clipped to [-1, 1] (floats); NaN stays NaN, for the caller to reject."""
    return [clamp(x, -1.0, 1.0) for x in values]


def decode_action(a: Sequence[float], scaling: ActionScaling) -> CtbrCommand:
    """Normalised action (already clipped) -> SI collective thrust, body rates, gripper."""
    a0, a1, a2, a3, a4 = (float(x) for x in a)
    rs = scaling.rate_scale
    return CtbrCommand(
        thrust=scaling.thrust_offset + scaling.thrust_scale * a0,
        rates=(rs[0] * a1, rs[1] * a2, rs[2] * a3),
        gripper=a4,
    )


def encode_action(cmd: CtbrCommand, scaling: ActionScaling) -> list[float]:
    """SI command -> normalised action, clipped to [-1, 1] (inverse of :func:`decode_action`)."""
    r0, r1, r2 = cmd.rates
    rs = scaling.rate_scale
    thrust = (cmd.thrust - scaling.thrust_offset) / scaling.thrust_scale
    return clip_action((thrust, r0 / rs[0], r1 / rs[1], r2 / rs[2], float(cmd.gripper)))


def build_observation(
    est: StateEstimate,
    p_desired: Sequence[float],
    yaw_desired: float,
    prev_action: Sequence[float],
) -> np.ndarray:
    """The 17-value policy observation (layout :data:`OBS_LAYOUT`) of one drone: the row of
    :func:`build_observation_batch` for it (one builder for the runtime and the training
    environment)."""
    return build_observation_batch(
        np.array((est.position,)), np.array((est.euler,)), np.array((est.velocity,)),
        np.array((est.omega,)), np.array((p_desired,), dtype=float),
        np.array((yaw_desired,)), np.array((prev_action,), dtype=float),
    )[0]  # fmt: skip


def choose_grasp_yaw(object_yaw: float, current_yaw: float) -> float:
    """Grasp heading for a two-finger gripper: ``object_yaw`` or ``object_yaw + pi``,
    whichever is nearer ``current_yaw``; result wrapped to [-pi, pi)."""
    a = wrap_angle(object_yaw)
    b = wrap_angle(object_yaw + math.pi)
    return a if abs(wrap_angle(a - current_yaw)) <= abs(wrap_angle(b - current_yaw)) else b


def wrap_angle_batch(a: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to [-pi, pi), element-wise (same convention as ``wrap_angle``)."""
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def build_observation_batch(
    position: np.ndarray,
    euler: np.ndarray,
    velocity: np.ndarray,
    omega: np.ndarray,
    p_desired: np.ndarray,
    yaw_desired: np.ndarray,
    prev_action: np.ndarray,
) -> np.ndarray:
    """The 17-value policy observation (layout :data:`OBS_LAYOUT`) of N drones: (N, 17).

    ``position``, ``velocity`` and ``p_desired`` (N, 3) world m and m/s,
    ``euler`` (N, 3) ZYX roll, pitch, yaw rad, ``omega`` (N, 3) body FLU rad/s,
    ``yaw_desired`` (N,) rad, ``prev_action`` (N, 5) the applied actions.
    ``p - p_d`` and ``v`` are given in the desired-yaw frame (:data:`OBS_FRAME`): the world
    frame turned about z by ``yaw_desired``. Roll, pitch, the yaw error and the body rates
    do not depend on it.
    """
    n = position.shape[0]
    obs = np.empty((n, OBS_DIM))
    e = position - p_desired
    c, s = np.cos(yaw_desired), np.sin(yaw_desired)
    for i, vec in ((0, e), (6, velocity)):
        obs[:, i] = c * vec[:, 0] + s * vec[:, 1]
        obs[:, i + 1] = -s * vec[:, 0] + c * vec[:, 1]
        obs[:, i + 2] = vec[:, 2]
    obs[:, 3:5] = euler[:, 0:2]
    obs[:, 5] = wrap_angle_batch(euler[:, 2] - yaw_desired)
    obs[:, 9:12] = omega
    obs[:, 12:17] = prev_action
    return obs


def decode_action_batch(
    a: np.ndarray, scaling: ActionScaling
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`decode_action` for (N, 5) clipped actions: thrust (N,) m/s^2,
    body rates (N, 3) rad/s FLU, gripper width (N,)."""
    thrust = scaling.thrust_offset + scaling.thrust_scale * a[:, 0]
    rates = a[:, 1:4] * np.asarray(scaling.rate_scale)
    return thrust, rates, a[:, 4].copy()
