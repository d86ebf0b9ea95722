"""The body's horizontal velocity read from the accelerometer by rotor drag (pure).

A multirotor's thrust is along its body z, so the horizontal components of the specific force
the accelerometer measures are the horizontal forces other than thrust over the mass: mostly
rotor drag, which is close to linear in the body-frame velocity (Leishman, Macdonald, Beard
and McLain, "Quadrotors and accelerometers", IEEE Control Systems 2014). Per body axis
(x, y): ``f = c - k v``, with ``k`` the drag over the mass (1/s) and ``c`` the accelerometer's
offset on that axis (its bias, and any tilt of the thrust). Both are learned in tracked
flight by least squares against the estimate's velocity, forgetting slowly; once learned,
``v = (c - f) / k`` is a velocity measurement that needs no attitude. Until then the
airframe's drag (``estimation.rotor_drag_per_s``) stands in for ``k`` and the accelerometer
bias calibrated at rest for ``c``: a loss early in a flight (the first swoop just begun) has
not taught the fit anything yet.

Why (docs/reliability.md): through a mocap loss the dead-reckoned velocity drifts by the
attitude error times g (10-20 mrad after a swoop: 0.1-0.2 m/s^2), 0.3-0.8 m/s (up to 1.7)
within the 4-6 s of a blind descent, and the drone drifted into the table. The drag
measurement does not drift: its error is the offset's error over ``k`` and the noise,
averaged.

Body FLU, SI.
"""

from __future__ import annotations

import math
from typing import Final

from swooper_rt.estimates import Vec3
from swooper_rt.rotations import rotmat_entries
from swooper_rt.samples import ImuSample, StateEstimate

MEMORY_S: Final = 30.0
"""Time constant of the least squares' forgetting (s)."""
MAX_RELATIVE_ERROR: Final = 0.2
"""The drag counts as learned once its standard error (from the fit's own residuals) is
below this fraction of it: hovering alone cannot tell the drag from the offsets; in the
twin the first swoop's approach and grasp do."""
MIN_DRAG_PER_S: Final = 0.05
"""Smallest drag over mass taken as learned (1/s); below it the velocity is not observable."""
MAX_DRAG_PER_S: Final = 3.0
"""Largest drag over mass taken as plausible (1/s)."""
CALM_RADPS: Final = 0.5
"""Body rates above this (rad/s) leave a sample out, in learning and in use: turning, the
horizontal specific force is more than drag (an accelerometer off the centre of mass sees
the lever arm's acceleration; a sample's mean over its interval mixes attitudes). In the
twin's swoops the fit's residual is 0.05 m/s^2 on calm ticks, 0.18 m/s^2 over all of them,
most of it while pitching into and out of a swoop."""


class _AxisSums:
    """Weighted sums of one axis's ``(v, f)`` pairs, with forgetting."""

    __slots__ = ("s1", "sf", "sff", "sv", "svf", "svv")

    def __init__(self) -> None:
        self.s1 = self.sv = self.sf = self.svv = self.svf = self.sff = 0.0

    def add(self, v: float, f: float, keep: float) -> None:
        self.s1 = keep * self.s1 + 1.0
        self.sv = keep * self.sv + v
        self.sf = keep * self.sf + f
        self.svv = keep * self.svv + v * v
        self.svf = keep * self.svf + v * f
        self.sff = keep * self.sff + f * f

    def centred(self) -> tuple[float, float, float]:
        """The weighted sums of ``(v - mean v)^2``, ``(v - mean v)(f - mean f)`` and
        ``(f - mean f)^2``."""
        if self.s1 <= 0.0:
            return 0.0, 0.0, 0.0
        n = self.s1
        return (
            self.svv - self.sv * self.sv / n,
            self.svf - self.sv * self.sf / n,
            self.sff - self.sf * self.sf / n,
        )

    def offset(self, k: float) -> float:
        """The least-squares ``c`` for the drag ``k``: mean f + k mean v."""
        return (self.sf + k * self.sv) / self.s1


class DragModel:
    """See module docstring. :meth:`learn` on every tick of tracked flight, :meth:`velocity`
    through a loss. One drag for both axes (a symmetric frame; a swoop moves along one
    body axis mostly, which then teaches the other), one offset per axis."""

    def __init__(self, prior_per_s: float) -> None:
        self.prior_per_s = prior_per_s
        """The airframe's drag over mass (1/s) until learned; 0: none."""
        self._x = _AxisSums()
        self._y = _AxisSums()
        self._fit: tuple[float, float, float] | None = None
        self._stale = False  # solved when read: tracked flight only adds to the sums
        self._t: float | None = None

    @property
    def learned(self) -> bool:
        return self._current() is not None

    @property
    def drag_per_s(self) -> float | None:
        """The learned drag over mass (1/s), or None."""
        fit = self._current()
        return None if fit is None else fit[0]

    def learn(self, imu: list[ImuSample], est: StateEstimate) -> None:
        """Add the tick's accelerometer readings against the estimate's velocity, turned
        into the body by its attitude (a tick with a turning sample is left out)."""
        if not imu or not all(is_calm(s.gyro) for s in imu):
            return
        keep = 1.0 if self._t is None else math.exp(-max(est.t - self._t, 0.0) / MEMORY_S)
        self._t = est.t
        vbx, vby, _ = body_velocity(est.quaternion, est.velocity)
        fx = sum(s.accel[0] for s in imu) / len(imu)
        fy = sum(s.accel[1] for s in imu) / len(imu)
        self._x.add(vbx, fx, keep)
        self._y.add(vby, fy, keep)
        self._stale = True

    def _current(self) -> tuple[float, float, float] | None:
        if self._stale:
            self._fit = self._solve()
            self._stale = False
        return self._fit

    def _solve(self) -> tuple[float, float, float] | None:
        """``(k, c_x, c_y)`` by least squares over both axes, or None while the data
        cannot tell the drag from the offsets."""
        vvx, vfx, ffx = self._x.centred()
        vvy, vfy, ffy = self._y.centred()
        vv, vf, ff = vvx + vvy, vfx + vfy, ffx + ffy
        dof = self._x.s1 + self._y.s1 - 3.0
        if vv <= 0.0 or dof <= 0.0:
            return None
        k = -vf / vv
        residual = max(ff - vf * vf / vv, 0.0) / dof  # variance of f about the fit
        if not MIN_DRAG_PER_S <= k <= MAX_DRAG_PER_S:
            return None
        if residual > (MAX_RELATIVE_ERROR * k) ** 2 * vv:  # the standard error of k, squared
            return None
        return k, self._x.offset(k), self._y.offset(k)

    def velocity(self, sample: ImuSample, rest_bias: Vec3) -> tuple[float, float] | None:
        """The body-frame horizontal velocity (m/s, x, y) the sample's specific force says;
        ``rest_bias`` (m/s^2, body): the accelerometer's bias measured at rest, the offsets
        until learned. None: no drag known, or the body turning."""
        if not is_calm(sample.gyro):
            return None
        accel = sample.accel
        fit = self._current()
        if fit is not None:
            k, cx, cy = fit
        elif self.prior_per_s > 0.0:
            k, cx, cy = self.prior_per_s, rest_bias[0], rest_bias[1]
        else:
            return None
        return (cx - accel[0]) / k, (cy - accel[1]) / k


def is_calm(gyro: Vec3) -> bool:
    """The body rates ``gyro`` (rad/s) below ``CALM_RADPS``."""
    x, y, z = gyro
    return x * x + y * y + z * z < CALM_RADPS * CALM_RADPS


def body_velocity(q: tuple[float, float, float, float], v: Vec3) -> Vec3:
    """``R^T v``: the world velocity ``v`` (m/s) in the body frame of attitude ``q``."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotmat_entries(*q)
    vx, vy, vz = v
    return (
        r00 * vx + r10 * vy + r20 * vz,
        r01 * vx + r11 * vy + r21 * vz,
        r02 * vx + r12 * vy + r22 * vz,
    )
