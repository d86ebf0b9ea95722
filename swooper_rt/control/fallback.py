"""Fallback controller: cascaded position -> attitude -> body-rate control emitting CTBR.

It flies take-off, hover, landing and every failsafe, and (with a feed-forward
trajectory) the classical grasp controller. Outer loop: PD on position with an
integral on z gives a desired acceleration; the desired thrust direction and
yaw give a desired attitude; the inner loop maps the attitude error (geometric,
on SO(3)) to body rates. All in SI, world z-up, body FLU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from swooper_rt.config import FallbackConfig
from swooper_rt.estimates import Vec3
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import rotmat_entries
from swooper_rt.samples import CtbrCommand, StateEstimate
from swooper_rt.vecmath import clamp

BUMPLESS_FADE_S: Final = 0.2
"""Time constant (s) over which a hand-over's thrust difference fades out."""

STILL: Final[Vec3] = (0.0, 0.0, 0.0)
"""A zero vector: no feed-forward."""


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Desired position (m, world), yaw (rad), feed-forward velocity (m/s) and acceleration
    (m/s^2), world."""

    position: Vec3
    yaw: float
    velocity: Vec3 = STILL
    acceleration: Vec3 = STILL


def limit_tilt(ax: float, ay: float, az: float, tan_max_tilt: float) -> Vec3:
    """The desired acceleration ``(ax, ay, az)`` (m/s^2, world, gravity compensation
    included) with its direction limited to the tilt whose tangent is ``tan_max_tilt``,
    keeping the vertical component (at least 0.1 g)."""
    az = max(az, 0.1 * GRAVITY)
    max_h = az * tan_max_tilt
    n = math.hypot(ax, ay)
    if n > max_h:
        ax, ay = ax * (max_h / n), ay * (max_h / n)
    return ax, ay, az


def desired_axes(
    zx: float, zy: float, zz: float, yaw: float
) -> tuple[float, float, float, float, float, float]:
    """Body x and y axes (world, unit) of the attitude whose z axis is the unit vector
    ``(zx, zy, zz)`` and whose heading is ``yaw`` (rad): ``(xx, xy, xz, yx, yy, yz)``."""
    cx, cy = math.cos(yaw), math.sin(yaw)
    # y = z x x_c with x_c = (cx, cy, 0)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    if ny < 1e-6:
        yx, yy, yz = -cy, cx, 0.0
    else:
        yx, yy, yz = yx / ny, yy / ny, yz / ny
    # x = y x z
    return yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx, yx, yy, yz


def attitude_error(r: Sequence[float], d: Sequence[float]) -> Vec3:
    """Geometric attitude error ``e_R = 0.5 vee(R_d^T R - R^T R_d)`` (rad, body frame) of the
    rotation ``r`` against the desired ``d``, both row-major (9 floats): ``(R_d^T R)[i, j]`` is
    column i of R_d dotted with column j of R."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = d
    return (
        0.5 * ((d02 * r01 + d12 * r11 + d22 * r21) - (r02 * d01 + r12 * d11 + r22 * d21)),
        0.5 * ((d00 * r02 + d10 * r12 + d20 * r22) - (r00 * d02 + r10 * d12 + r20 * d22)),
        0.5 * ((d01 * r00 + d11 * r10 + d21 * r20) - (r01 * d00 + r11 * d10 + r21 * d20)),
    )


def _vertical(thrust: float, est: StateEstimate) -> float:
    """World-vertical component (m/s^2) of a collective thrust applied at attitude ``est``."""
    w, x, y, z = est.quaternion
    return thrust * rotmat_entries(w, x, y, z)[8]


class FallbackController:
    """Cascaded controller with a z integrator (anti-windup) and bumpless start."""

    def __init__(self, cfg: FallbackConfig) -> None:
        self.cfg = cfg
        self._gains = (cfg.kp_att, cfg.kp_att, cfg.kp_yaw)
        """Body rate per radian of attitude error, roll, pitch, yaw (1/s)."""
        self._tan_max_tilt = math.tan(math.radians(cfg.max_tilt_deg))
        self.integral_z = 0.0
        self._t_last: float | None = None
        self._bumpless_vertical: float | None = None
        self._fade = 0.0
        """Vertical acceleration (m/s^2) added at ``_fade_t0``, fading out (bumpless start)."""
        self._fade_t0 = 0.0

    def reset(self, last_thrust: float | None = None, est: StateEstimate | None = None) -> None:
        """Restart the integrator at zero. With the last applied thrust (m/s^2) and the state
        it was applied in, start without a thrust step: the difference between that
        thrust's vertical component and the first command fades out with time constant
        :data:`BUMPLESS_FADE_S`. (Seeding the integrator with it instead kept a pilot's
        braking thrust as a bias: a HIL mission held 20 cm low and hit the table.)"""
        self._t_last = None
        self.integral_z = 0.0
        self._fade = 0.0
        self._bumpless_vertical = None
        if last_thrust is not None and est is not None:
            self._bumpless_vertical = _vertical(last_thrust, est)

    def reset_steady(self, last_thrust: float, est: StateEstimate) -> None:
        """Restart from a settled hover (the pilot hand-over envelope): the integrator starts
        at the last thrust's vertical component minus g, the bias that held the drone there,
        so neither the thrust nor the bias steps. For a hand-over from a transient (a pilot
        braking) use :meth:`reset`, which does not take the thrust as a bias."""
        self.reset()
        self.integral_z = clamp(_vertical(last_thrust, est) - GRAVITY, -3.0, 3.0)

    def compute(self, est: StateEstimate, sp: Setpoint, t: float, gripper: float) -> CtbrCommand:
        """CTBR command flying toward ``sp`` at time ``t`` (s)."""
        cfg = self.cfg
        dt = 0.0 if self._t_last is None else max(0.0, min(t - self._t_last, 0.1))
        self._t_last = t
        px, py, pz = est.position
        vx, vy, vz = est.velocity
        sx, sy, sz = sp.position
        svx, svy, svz = sp.velocity
        sax, say, saz = sp.acceleration
        ez = sz - pz
        if dt > 0:
            iz = self.integral_z + cfg.ki_pos_z * ez * dt
            self.integral_z = -3.0 if iz < -3.0 else 3.0 if iz > 3.0 else iz
        kp, kd = cfg.kp_pos, cfg.kd_vel
        ax = kp[0] * (sx - px) + kd[0] * (svx - vx) + sax
        ay = kp[1] * (sy - py) + kd[1] * (svy - vy) + say
        az = kp[2] * ez + kd[2] * (svz - vz) + saz
        n = math.sqrt(ax * ax + ay * ay + az * az)
        if n > cfg.max_accel_mps2:
            f = cfg.max_accel_mps2 / n
            ax, ay, az = ax * f, ay * f, az * f
        if self._bumpless_vertical is not None:
            self._fade = self._bumpless_vertical - (az + GRAVITY + self.integral_z)
            self._fade_t0 = t
            self._bumpless_vertical = None
        if self._fade != 0.0:
            k = math.exp(-(t - self._fade_t0) / BUMPLESS_FADE_S)
            if k < 0.01:
                self._fade = 0.0
            else:
                az += self._fade * k
        ax, ay, az = limit_tilt(ax, ay, az + GRAVITY + self.integral_z, self._tan_max_tilt)
        w, x, y, z = est.quaternion
        r = rotmat_entries(w, x, y, z)
        thrust = min(max(ax * r[2] + ay * r[5] + az * r[8], 0.0), cfg.max_thrust_mps2)
        inv = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
        zx, zy, zz = ax * inv, ay * inv, az * inv
        xx, xy, xz, yx, yy, yz = desired_axes(zx, zy, zz, sp.yaw)
        e = attitude_error(r, (xx, yx, zx, xy, yy, zy, xz, yz, zz))
        g, m = self._gains, cfg.max_rate
        rates = (
            clamp(-g[0] * e[0], -m[0], m[0]),
            clamp(-g[1] * e[1], -m[1], m[1]),
            clamp(-g[2] * e[2], -m[2], m[2]),
        )
        return CtbrCommand(thrust=thrust, rates=rates, gripper=gripper)
