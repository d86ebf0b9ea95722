"""Fusion of mocap poses and flight-controller gyro into the drone's state (pure, no I/O).

Mocap gives world position and attitude (quaternion body -> world) of the drone
and the object; a Kalman filter (:mod:`.kalman`) turns drone positions into
position and velocity; the gyro gives body rates. Every input passes the gates
of :mod:`.gates` first and every rejection is counted by reason. Time is always
an argument: ``t`` of a sample is the runtime clock at which it was valid,
``t_source`` the mocap system's own timestamp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from swooper_rt.config import EstimationConfig
from swooper_rt.estimation import gates
from swooper_rt.estimation.kalman import ConstantVelocityKF
from swooper_rt.estimation.ordering import time_key, time_order
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import (
    body_rates_from_quats,
    quat_integrate_body_rates,
    quat_to_euler_zyx,
    rotmat_entries,
    tilt_angle,
    yaw_of_quat,
)
from swooper_rt.samples import ImuSample, ObjectEstimate, PoseSample, Quat, StateEstimate, Vec3

IDENTITY_QUAT: Final[Quat] = (1.0, 0.0, 0.0, 0.0)
ZERO3: Final[Vec3] = (0.0, 0.0, 0.0)
OBJECT_POSE_REASONS: Final = gates.POSE_REASONS[:6]
"""The object is only checked for form, finiteness, quaternion and order: it may be moved."""


@dataclass(frozen=True, slots=True)
class AcceptedPose:
    """A body's last accepted pose: valid at ``t`` (s, runtime clock), sent at ``t_source``
    (s, the mocap system's clock), ``position`` m, world, ``quaternion`` canonical."""

    t: float
    t_source: float
    position: Vec3
    quaternion: Quat


NO_POSE: Final = AcceptedPose(-math.inf, -math.inf, ZERO3, IDENTITY_QUAT)
NO_IMU: Final = ImuSample(-math.inf, ZERO3, ZERO3)


def stats_keys() -> list[str]:
    """Every counter key :attr:`Estimator.stats` reports (all start at zero)."""
    keys = ["drone.accepted", "drone.late", "drone.reinit", "drone.reinit_after_gap"]
    keys += [f"drone.rejected.{r}" for r in gates.POSE_REASONS]
    keys += ["object.accepted", "object.reinit"]
    keys += [f"object.rejected.{r}" for r in OBJECT_POSE_REASONS]
    keys += ["imu.accepted"]
    keys += [f"imu.rejected.{r}" for r in gates.IMU_REASONS]
    keys += ["unknown_body"]
    return keys


class Estimator:
    """Drone state and object pose from gated mocap and IMU samples.

    Feed samples with :meth:`add_mocap` / :meth:`add_imu` (in timestamp order
    ideally; out-of-order ones are rejected and counted), then read
    :meth:`estimate` and :meth:`object_estimate` at the control time. Reads
    never change the filter.
    """

    def __init__(self, cfg: EstimationConfig, drone_body: str, object_body: str):
        self.cfg = cfg
        self.drone_body = drone_body
        self.object_body = object_body
        self.kf = ConstantVelocityKF(
            cfg.aided_accel_noise_mps2, cfg.position_noise_m, cfg.initial_velocity_std_mps
        )
        self._counts: dict[str, int] = dict.fromkeys(stats_keys(), 0)
        self._rate = gates.RateMonitor(cfg.rate_window_s, cfg.mocap_rate_max_hz)
        self._drone_run = gates.ConsistencyTracker(
            cfg.reinit_after_rejections,
            cfg.max_position_jump_m,
            cfg.max_speed_mps,
            cfg.position_noise_m,
        )
        self._object_run = gates.ConsistencyTracker(
            cfg.reinit_after_rejections, math.inf, math.inf, cfg.position_noise_m
        )
        self._drone = NO_POSE
        self._drone_before: AcceptedPose | None = None
        """The drone pose accepted before :attr:`_drone` in the same track (attitude rates)."""
        self._object = NO_POSE
        self._imu = NO_IMU
        """The last accepted IMU sample, its vectors as floats."""
        # running minimum of (receive-based time - source time) over accepted drone poses:
        # the fastest path from the mocap to here (s), and the source time it was last moved
        self._offset = math.inf
        self._offset_ts = 0.0

    # ------------------------------------------------------------------ inputs

    def ingest(self, mocap: list[PoseSample], imu: list[ImuSample]) -> list[ImuSample]:
        """One tick's samples, merged in time order (each pose is predicted with the IMU
        sample current at its time); returns the IMU samples accepted, the only ones
        that may drive anything else (throttle estimation, the inertial tracker)."""
        accepted: list[ImuSample] = []
        n_mocap = len(mocap)
        times = [time_key(s.t) for s in mocap], [time_key(s.t) for s in imu]
        for k in time_order(*times):
            if k < n_mocap:
                self.add_mocap(mocap[k])
            elif self.add_imu(imu[k - n_mocap]):
                accepted.append(imu[k - n_mocap])
        return accepted

    def add_mocap(self, sample: PoseSample) -> bool:
        """Gate one pose and route it by body name; True when accepted."""
        body = sample.body
        if body == self.drone_body:
            return self._add_drone(sample)
        if body == self.object_body:
            return self._add_object(sample)
        self._counts["unknown_body"] += 1
        return False

    def add_imu(self, sample: ImuSample) -> bool:
        """Gate one IMU sample (gyro rad/s, specific force m/s^2, body FLU); True when accepted."""
        gyro, accel = gates.as_floats(sample.gyro, 3), gates.as_floats(sample.accel, 3)
        t = sample.t if type(sample.t) is float else _as_float(sample.t)
        if gyro is None or accel is None or t is None:
            return self._reject_imu(gates.MALFORMED)
        if not math.isfinite(gyro[0] + gyro[1] + gyro[2] + accel[0] + accel[1] + accel[2] + t):
            return self._reject_imu(gates.NON_FINITE)
        if t < self._imu.t:
            return self._reject_imu(gates.OUT_OF_ORDER)
        cfg = self.cfg
        reason = gates.range_gate(gyro, cfg.max_gyro_radps, gates.GYRO_RANGE) or (
            gates.range_gate(accel, cfg.max_accel_mps2, gates.ACCEL_RANGE)
        )
        if reason is not None:
            return self._reject_imu(reason)
        self._imu = ImuSample(t, gyro, accel)  # type: ignore[arg-type]
        self._counts["imu.accepted"] += 1
        return True

    def _reject_imu(self, reason: str) -> bool:
        self._counts["imu.rejected." + reason] += 1
        return False

    def _static_pose_gate(
        self, sample: PoseSample
    ) -> tuple[str | None, tuple[float, ...], tuple[float, ...], float, float]:
        """Form, finiteness and quaternion checks shared by both bodies; an accepted
        quaternion comes back canonical (unit, ``w >= 0``)."""
        pos_or_none = gates.as_floats(sample.position, 3)
        quat_or_none = gates.as_floats(sample.quaternion, 4)
        if pos_or_none is None or quat_or_none is None:
            return gates.MALFORMED, (), (), 0.0, 0.0
        pos, quat = pos_or_none, quat_or_none
        t, ts = sample.t, sample.t_source
        if type(t) is not float or type(ts) is not float:
            t_or_none, ts_or_none = _as_float(t), _as_float(ts)
            if t_or_none is None or ts_or_none is None:
                return gates.MALFORMED, (), (), 0.0, 0.0
            t, ts = t_or_none, ts_or_none
        w, x, y, z = quat
        # one sum finds any NaN or inf (or values so huge that they overflow)
        if not math.isfinite(pos[0] + pos[1] + pos[2] + w + x + y + z + t + ts):
            return gates.NON_FINITE, pos, quat, t, ts
        reason, quat = gates.quaternion_gate(quat, self.cfg.quaternion_norm_tolerance)
        return reason, pos, quat, t, ts

    def _pose_offset(self, t: float, ts: float) -> float:
        """The running minimum of ``t - ts`` with this pose (not stored): it may rise by
        ``clock_offset_drift`` per second of source time, and falls at once."""
        offset = self._offset
        if offset != math.inf:
            offset += self.cfg.clock_offset_drift * max(ts - self._offset_ts, 0.0)
        d = t - ts
        return d if d < offset else offset

    def _add_drone(self, sample: PoseSample) -> bool:
        counts = self._counts
        reason, pos, q, t_recv, ts = self._static_pose_gate(sample)
        if reason is not None:
            counts["drone.rejected." + reason] += 1
            return False
        # the time the pose was valid at: by arrival, unless it came late (a backlog)
        offset = self._pose_offset(t_recv, ts)
        late = t_recv - ts - offset > self.cfg.late_pose_s
        t = ts + offset if late else t_recv
        kf, cfg, last = self.kf, self.cfg, self._drone
        # silence (not a run of rejections) longer than the timeout voids the prediction
        after_gap = not kf.initialised or (
            self._drone_run.count == 0 and (t - last.t) > cfg.mocap_timeout_s
        )
        accel: tuple[float, ...] | None = None
        if ts <= last.t_source:
            reason = gates.order_gate(ts, last.t_source)
        elif not after_gap:
            accel = self._world_accel(t)
            if accel is None:
                predicted = kf.predicted_position(t)
            else:
                predicted = kf.predicted_position_accel(t, accel[0], accel[1], accel[2])
            if gates.distance(pos, predicted) > cfg.max_position_jump_m:
                reason = gates.POSITION_JUMP
            else:
                speed = gates.implied_speed(
                    gates.distance(pos, last.position),
                    ts - last.t_source,
                    cfg.position_noise_m,
                )
                if speed > cfg.max_speed_mps:
                    reason = gates.SPEED
        if reason is not None:
            if not self._drone_run.observe(pos, ts):
                counts["drone.rejected." + reason] += 1
                return False
            counts["drone.reinit"] += 1
            after_gap = True
        elif after_gap and kf.initialised:
            counts["drone.reinit_after_gap"] += 1
        if after_gap:
            offset, t = t_recv - ts, t_recv  # a new start: its own path is the reference
            late = False
            kf.reset(t, pos)
            self._rate.clear()
            self._drone_before = None
        else:
            if accel is None:
                kf.predict(t)
            else:
                kf.predict_accel(t, accel[0], accel[1], accel[2])
            kf.update_xyz(pos[0], pos[1], pos[2])
            self._drone_before = last
        self._drone_run.clear()
        self._rate.push(t_recv, ts)
        self._drone = AcceptedPose(t, ts, pos, q)  # type: ignore[arg-type]
        self._offset, self._offset_ts = offset, ts
        counts["drone.accepted"] += 1
        if late:
            counts["drone.late"] += 1
        return True

    def _add_object(self, sample: PoseSample) -> bool:
        counts = self._counts
        reason, pos, q, t, ts = self._static_pose_gate(sample)
        if reason is None:
            reason = gates.order_gate(ts, self._object.t_source)
            if reason is not None and self._object_run.observe(pos, ts):
                counts["object.reinit"] += 1
                reason = None
        if reason is not None:
            counts["object.rejected." + reason] += 1
            return False
        self._object_run.clear()
        self._object = AcceptedPose(t, ts, pos, q)  # type: ignore[arg-type]
        counts["object.accepted"] += 1
        return True

    def _world_accel(self, t: float) -> tuple[float, ...] | None:
        """Acceleration input (m/s^2, world) from the latest fresh IMU sample, or None."""
        if t - self._imu.t > self.cfg.imu_timeout_s:
            return None
        w, x, y, z = self._drone.quaternion
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotmat_entries(w, x, y, z)
        f0, f1, f2 = self._imu.accel
        return (
            r00 * f0 + r01 * f1 + r02 * f2,
            r10 * f0 + r11 * f1 + r12 * f2,
            r20 * f0 + r21 * f1 + r22 * f2 - GRAVITY,
        )

    # ------------------------------------------------------------------ outputs

    @property
    def stats(self) -> dict[str, int]:
        """Counters (a copy): accepted and rejected-by-reason per source, re-initialisations."""
        return dict(self._counts)

    def mocap_age(self, t: float) -> float:
        """Seconds since the last accepted drone pose (inf before the first)."""
        return t - self._drone.t

    def imu_age(self, t: float) -> float:
        """Seconds since the last accepted IMU sample (inf before the first)."""
        return t - self._imu.t

    def mocap_rate(self, t: float) -> float:
        """Accepted drone-pose rate (Hz) over the configured sliding window."""
        return self._rate.rate(t)

    def rate_ok(self, t: float) -> bool:
        """True when the drone mocap rate lies within the configured bounds."""
        return self.rate_in_bounds(self._rate.rate(t))

    def rate_in_bounds(self, rate_hz: float) -> bool:
        """True when a drone mocap rate (Hz, e.g. an estimate's) lies within the bounds."""
        return self.cfg.mocap_rate_min_hz <= rate_hz <= self.cfg.mocap_rate_max_hz

    def estimate(self, t: float) -> StateEstimate:
        """Fused drone state at runtime time ``t`` (s); does not change the filter.

        Position/velocity: the Kalman filter predicted to ``t`` (extrapolation
        capped at ``mocap_timeout_s`` past the last pose). Attitude: the last
        mocap quaternion, rotated forward with the gyro when enabled and the
        IMU is fresh. Omega: the latest gyro while fresh, otherwise the rate
        between the last two mocap attitudes. ``valid``: a pose was accepted
        and is no older than ``mocap_timeout_s``.
        """
        cfg, kf, last, before, imu = self.cfg, self.kf, self._drone, self._drone_before, self._imu
        timeout = cfg.mocap_timeout_s
        mocap_age = t - last.t
        imu_age = t - imu.t
        imu_fresh = imu_age <= cfg.imu_timeout_s
        horizon = max(-timeout, min(timeout, t - kf.t))
        px, py, pz, vx, vy, vz = kf.px, kf.py, kf.pz, kf.vx, kf.vy, kf.vz
        q = last.quaternion
        omega: Vec3
        if imu_fresh:
            dt_att = min(mocap_age, timeout)
            if cfg.propagate_attitude_with_gyro and kf.initialised and dt_att > 0.0:
                q = quat_integrate_body_rates(q, imu.gyro, dt_att)
            omega = imu.gyro
        elif before is not None and last.t_source > before.t_source:
            omega = body_rates_from_quats(before.quaternion, q, last.t_source - before.t_source)
        else:
            omega = ZERO3
        a = self._world_accel(t) if imu_fresh else None
        if a is None:
            pos = (px + vx * horizon, py + vy * horizon, pz + vz * horizon)
            vel = (vx, vy, vz)
        else:
            h2 = 0.5 * horizon * horizon
            pos = (
                px + vx * horizon + a[0] * h2,
                py + vy * horizon + a[1] * h2,
                pz + vz * horizon + a[2] * h2,
            )
            vel = (vx + a[0] * horizon, vy + a[1] * horizon, vz + a[2] * horizon)
        return StateEstimate(
            t=t,
            position=pos,
            velocity=vel,
            quaternion=q,
            euler=quat_to_euler_zyx(q),
            omega=omega,
            accel=imu.accel,
            mocap_age=mocap_age,
            imu_age=imu_age,
            mocap_rate_hz=self._rate.rate(t),
            valid=kf.initialised and mocap_age <= timeout,
        )

    def object_estimate(self, t: float) -> ObjectEstimate:
        """The object's last accepted pose, held, at runtime time ``t`` (s).

        ``valid`` when a pose was accepted no more than ``object_timeout_s`` ago.
        """
        o = self._object
        age = t - o.t
        return ObjectEstimate(
            t=t,
            position=o.position,
            quaternion=o.quaternion,
            yaw=yaw_of_quat(o.quaternion),
            tilt=tilt_angle(o.quaternion),
            age=age,
            valid=age <= self.cfg.object_timeout_s,
        )


def _as_float(x: object) -> float | None:
    """``x`` as a float, or None when it is not a real number."""
    try:
        return float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
