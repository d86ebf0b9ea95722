"""An attitude, velocity and position that survive a mocap loss, from the IMU alone (pure).

The tracker integrates every accepted IMU sample (gyro and accelerometer, with their
biases removed) into an attitude, a velocity and a position; while mocap is fresh it is
pulled toward the fused estimate, softly, like a complementary filter, and learns the
sensor biases from what the pull has to correct. When mocap is lost it goes on
integrating: what it holds then is what the blind descent flies on.

Why soft, and why biases (measured in the fault campaign, docs/reliability.md): taking the
estimate's attitude as it was at the last fresh tick kept whatever error that attitude
had at that moment for the rest of the descent. In a swoop or a turn the mocap attitude
lags the body by the part of the transport latency the config does not know (a few ms at
~1 rad/s: 10-25 mrad); every milliradian of tilt error is 0.01 m/s^2 of gravity in the
horizontal, which the inertial velocity cannot see, and the drone drifted at up to
1-2 m/s into the table or out of the geofence. The soft pull averages that lag over about
a second. The gyro bias (0.005 rad/s here) tilts the attitude further after the loss, the
accelerometer's bias shifts the velocity: both are calibrated at rest on the ground
(running means: the body is still, its attitude is mocap's) and refined in tracked flight.
What attitude error is left after a swoop (10-20 mrad) still drifted the velocity by
0.3-0.7 m/s over a blind descent; through a loss the body-horizontal velocity is therefore
pulled toward the one rotor drag shows in the accelerometer (estimation/drag.py), which does
not drift.

World frame z up, body FLU, SI; quaternions ``(w, x, y, z)`` body -> world.
"""

from __future__ import annotations

import math
from typing import Final

from swooper_rt.estimates import Quat, Vec3
from swooper_rt.estimation.drag import DragModel
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import quat_integrate_body_rates, rotmat_entries
from swooper_rt.samples import ImuSample, StateEstimate

FRESH_S: Final = 0.05
"""Mocap no older than this (s) pulls the tracker toward the estimate."""
STILL_MPS: Final = 0.2
"""Estimated speed below which the drone on the ground may be at rest (m/s)."""
STILL_RADPS: Final = 0.1
"""Gyro reading below which a sample on the ground counts as at rest (rad/s)."""
STILL_MPS2: Final = 0.5
"""Largest difference of the specific force's magnitude from g at rest (m/s^2)."""
MAX_STEP_S: Final = 0.05
"""Longest integration step between two IMU samples (s)."""
IMPACT_MPS2: Final = 6.0
"""Upward world acceleration beyond this is an impact (m/s^2): a touchdown, or a hit."""
ATTITUDE_GAIN: Final = 1.0
"""1/s: pull of the attitude toward the estimate's."""
GYRO_BIAS_GAIN: Final = 0.05
"""1/s^2: gyro-bias learning from the attitude pull in flight."""
VELOCITY_GAIN: Final = 2.0
"""1/s: pull of the velocity toward the estimate's."""
ACCEL_BIAS_GAIN: Final = 0.3
"""1/s^2: accelerometer-bias learning from the velocity pull in flight."""
POSITION_GAIN: Final = 2.0
"""1/s: pull of the position toward the estimate's."""
REST_MIN_WEIGHT: Final = 0.005
"""Per-sample weight of the at-rest running means once they hold 200 samples."""
DRAG_GAIN: Final = 2.0
"""1/s: pull of the dead-reckoned body-horizontal velocity toward the one rotor drag says."""


class InertialTracker:
    """See module docstring. :meth:`track` once a tick with the tick's accepted IMU
    samples; read :attr:`quaternion`, :attr:`velocity` (m/s, world) and :attr:`position`
    (m, world)."""

    def __init__(self, rotor_drag_per_s: float = 0.0) -> None:
        self.quaternion: Quat = (1.0, 0.0, 0.0, 0.0)
        self.velocity: Vec3 = (0.0, 0.0, 0.0)
        self.position: Vec3 = (0.0, 0.0, 0.0)
        self.gyro_bias: Vec3 = (0.0, 0.0, 0.0)
        """rad/s, body FLU: what the gyro reads with the body still."""
        self.accel_bias: Vec3 = (0.0, 0.0, 0.0)
        """m/s^2, body FLU: the accelerometer's reading minus the true specific force."""
        self.impact = False
        """An upward acceleration spike among the last tick's samples."""
        self.initialised = False
        self.drag = DragModel(rotor_drag_per_s)
        """Rotor drag, learned in tracked flight: a velocity measurement through a loss."""
        self.rest_accel_bias: Vec3 = (0.0, 0.0, 0.0)
        """The accelerometer bias as last calibrated at rest (m/s^2, body FLU): the sensor's
        own, where :attr:`accel_bias` also absorbs attitude error in flight."""
        self._t = -math.inf
        self._t_pull: float | None = None
        self._rest_samples = 0

    def track(self, imu: list[ImuSample], est: StateEstimate, grounded: bool) -> None:
        """Integrate ``imu`` (accepted samples, in time order), then pull toward ``est`` if
        mocap is fresh. ``grounded``: the mission is on the ground (IDLE, ARMED, DISARMED)."""
        fresh = est.valid and est.mocap_age <= FRESH_S
        if not self.initialised:
            if not fresh:
                return
            self._reset_to(est)
        self.impact = False
        aided = not fresh
        for s in imu:
            self._integrate(s, aided)
        if not fresh:
            self._t_pull = None
            return
        vx, vy, vz = est.velocity
        if grounded and math.sqrt(vx * vx + vy * vy + vz * vz) < STILL_MPS:
            self._calibrate_at_rest(imu, est)
        else:
            if not grounded:
                self.drag.learn(imu, est)
            self._pull(est)

    def height_above(self, z: float) -> float:
        """Dead-reckoned height (m) above the height ``z`` (m, world)."""
        return self.position[2] - z

    # ------------------------------------------------------------------ internals

    def _reset_to(self, est: StateEstimate) -> None:
        self.quaternion = est.quaternion
        self.velocity = est.velocity
        self.position = est.position
        self._t = est.t
        self.initialised = True

    def _integrate(self, s: ImuSample, aided: bool) -> None:
        """Advance by one sample; ``aided``: correct the body-horizontal velocity toward
        the rotor drag's (mocap lost)."""
        t = s.t
        if t <= self._t:
            return
        dt = min(t - self._t, MAX_STEP_S)
        self._t = t
        gx, gy, gz = s.gyro
        bx, by, bz = self.gyro_bias
        q = quat_integrate_body_rates(self.quaternion, (gx - bx, gy - by, gz - bz), dt)
        self.quaternion = q
        fx, fy, fz = s.accel
        ax, ay, az = self.accel_bias
        fx, fy, fz = fx - ax, fy - ay, fz - az
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotmat_entries(*q)
        wx = r00 * fx + r01 * fy + r02 * fz
        wy = r10 * fx + r11 * fy + r12 * fz
        wz = r20 * fx + r21 * fy + r22 * fz - GRAVITY
        vx, vy, vz = self.velocity
        px, py, pz = self.position
        self.position = (px + vx * dt, py + vy * dt, pz + vz * dt)
        vx, vy, vz = vx + wx * dt, vy + wy * dt, vz + wz * dt
        drag = self.drag.velocity(s, self.rest_accel_bias) if aided else None
        if drag is not None:
            # the body x, y components of the velocity, pulled toward drag's; world again
            k = DRAG_GAIN * dt
            ex = k * (drag[0] - (r00 * vx + r10 * vy + r20 * vz))
            ey = k * (drag[1] - (r01 * vx + r11 * vy + r21 * vz))
            vx, vy, vz = (
                vx + r00 * ex + r01 * ey,
                vy + r10 * ex + r11 * ey,
                vz + r20 * ex + r21 * ey,
            )
        self.velocity = (vx, vy, vz)
        if wz > IMPACT_MPS2:
            self.impact = True

    def _calibrate_at_rest(self, imu: list[ImuSample], est: StateEstimate) -> None:
        """Still on the ground: the body rates are zero and the specific force is gravity
        seen in the body, so the readings' running means are the biases."""
        self._reset_to(est)
        self._t_pull = None
        # gravity's specific force in the body: R^T (0, 0, g), the world z row of R times g
        r20, r21, r22 = rotmat_entries(*est.quaternion)[6:]
        g0, g1, g2 = r20 * GRAVITY, r21 * GRAVITY, r22 * GRAVITY
        bgx, bgy, bgz = self.gyro_bias
        bax, bay, baz = self.accel_bias
        for s in imu:
            wx, wy, wz = s.gyro
            fx, fy, fz = s.accel
            turning = wx * wx + wy * wy + wz * wz > STILL_RADPS * STILL_RADPS
            if turning or abs(math.sqrt(fx * fx + fy * fy + fz * fz) - GRAVITY) > STILL_MPS2:
                continue  # moved, bumped or carried: not a reading at rest
            self._rest_samples += 1
            k = max(1.0 / self._rest_samples, REST_MIN_WEIGHT)
            bgx, bgy, bgz = bgx + k * (wx - bgx), bgy + k * (wy - bgy), bgz + k * (wz - bgz)
            bax += k * (fx - g0 - bax)
            bay += k * (fy - g1 - bay)
            baz += k * (fz - g2 - baz)
        self.gyro_bias = (bgx, bgy, bgz)
        self.accel_bias = self.rest_accel_bias = (bax, bay, baz)

    def _pull(self, est: StateEstimate) -> None:
        """Tracked flight: move toward the estimate by the gains times the time since the
        last pull, and learn the biases from what was corrected."""
        last, self._t_pull = self._t_pull, est.t
        if last is None:
            return
        dt = min(max(est.t - last, 0.0), MAX_STEP_S * 2)
        # attitude: the small rotation (body frame) from ours to the estimate's
        ex, ey, ez = _rotation_between(self.quaternion, est.quaternion)
        k = ATTITUDE_GAIN * dt
        self.quaternion = quat_integrate_body_rates(self.quaternion, (ex, ey, ez), k)
        kb = GYRO_BIAS_GAIN * dt
        bx, by, bz = self.gyro_bias
        self.gyro_bias = (bx - kb * ex, by - kb * ey, bz - kb * ez)
        # velocity and position, world frame; the accelerometer bias in the body
        vx, vy, vz = self.velocity
        mx, my, mz = est.velocity
        dx, dy, dz = mx - vx, my - vy, mz - vz
        kv = VELOCITY_GAIN * dt
        self.velocity = (vx + kv * dx, vy + kv * dy, vz + kv * dz)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotmat_entries(*self.quaternion)
        ka = ACCEL_BIAS_GAIN * dt
        ax, ay, az = self.accel_bias
        self.accel_bias = (
            ax - ka * (r00 * dx + r10 * dy + r20 * dz),
            ay - ka * (r01 * dx + r11 * dy + r21 * dz),
            az - ka * (r02 * dx + r12 * dy + r22 * dz),
        )
        px, py, pz = self.position
        ox, oy, oz = est.position
        kp = POSITION_GAIN * dt
        self.position = (px + kp * (ox - px), py + kp * (oy - py), pz + kp * (oz - pz))


def _rotation_between(q: Quat, target: Quat) -> Vec3:
    """The rotation vector (rad, in ``q``'s body frame) that turns ``q`` into ``target``,
    for small angles: twice the vector part of ``q^-1 target`` (sign chosen for w >= 0)."""
    aw, ax, ay, az = q
    bw, bx, by, bz = target
    # conj(a) * b
    w = aw * bw + ax * bx + ay * by + az * bz
    x = aw * bx - ax * bw - ay * bz + az * by
    y = aw * by + ax * bz - ay * bw - az * bx
    z = aw * bz - ax * by + ay * bx - az * bw
    s = 2.0 if w >= 0.0 else -2.0
    return (s * x, s * y, s * z)
