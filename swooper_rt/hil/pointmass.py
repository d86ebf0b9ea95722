"""A point-mass drone plant: the second :class:`~swooper_rt.drivers.plant.Plant`, for tests.

Not a simulator of record (that is the pybullet twin, :mod:`swooper_rt.hil.twin`): a rigid
body with ideal first-order body-rate tracking and thrust proportional to throttle, enough
to fly take-off, hover, a grasp and a landing in the loop's tests and the bench. Its
simulated FC decodes RC channels with the runtime's own
:class:`~swooper_rt.betaflight.rc.RcDecoder` (as the twin's does); its mocap is exact, at
``mocap_rate_hz`` without latency, silent over the given dropout windows; the gripper slews
at ``close_time_s`` per full travel and holds an object closed around it.

:func:`point_mass_runtime` builds a whole runtime on it through
:func:`swooper_rt.app.build_runtime` (the ``plant`` driver kinds).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from swooper_rt.betaflight.rc import RcDecoder
from swooper_rt.config import Config
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import quat_normalize
from swooper_rt.samples import FcStatus

if TYPE_CHECKING:
    from swooper_rt.app import Runtime
    from swooper_rt.clock import Clock


def rotmat_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    tr = float(np.trace(r))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return quat_normalize(np.array(q))


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (rad)."""
    th = float(np.linalg.norm(w))
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-9:
        return np.eye(3) + k
    return np.eye(3) + math.sin(th) / th * k + (1 - math.cos(th)) / th**2 * (k @ k)


@dataclasses.dataclass
class ExactMocap:
    """Mocap timing of the point-mass plant: sample k valid and delivered at
    ``start_time + k / rate_hz`` (s, runtime clock), none within a dropout window."""

    rate_hz: float = 150.0
    dropouts: Sequence[tuple[float, float]] = ()
    """(start, end) times (s, runtime clock) without poses."""
    start_time: float = 0.0

    def sample_time(self, k: int) -> float:
        return self.start_time + k / self.rate_hz

    def delivery_time(self, k: int) -> float:
        return self.sample_time(k)

    def first_sample_delivered_after(self, t: float) -> int:
        return max(0, math.ceil((t - self.start_time) * self.rate_hz - 1e-9))

    def dropped(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.dropouts)


class PointMassPlant:
    """Rigid body: thrust = gain * throttle along body z, body rates track commands (tau).

    State is public for the tests that place or read it: ``p``, ``v`` (m, m/s world), ``r``
    (body -> world rotation), ``omega`` (rad/s body), ``throttle`` and ``rates_cmd`` (what
    the FC decoded), ``armed``, ``object_position`` (m), ``attached``.
    """

    def __init__(
        self,
        cfg: Config,
        hover_throttle: float = 0.3,
        dropouts: Sequence[tuple[float, float]] = (),
        mocap_rate_hz: float = 150.0,
        close_time_s: float = 0.1,
    ) -> None:
        self.hover_throttle = hover_throttle
        self.rate_tau = 0.03
        self.drag = 0.1
        self.dt = 1.0 / 500.0
        self.t = 0.0
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.r = np.eye(3)
        self.omega = np.zeros(3)
        self.throttle = 0.0
        self.rates_cmd = np.zeros(3)
        self.armed = False
        self.object_position = np.array([1.0, 0.0, 0.5])
        self.object_yaw = 0.0
        self.gripper_target = 1.0
        self._gripper_width = 1.0
        self._slew = 2.0 / close_time_s if close_time_s > 0 else math.inf
        self.attached = False
        self.grasp_offset = np.array([0.0, 0.0, 0.16])
        self.specific_force = np.array([0.0, 0.0, GRAVITY])
        self._imu_v = np.zeros(3)
        self._imu_t = 0.0
        self.mocap = ExactMocap(mocap_rate_hz, tuple(dropouts))
        self._decoder = RcDecoder(cfg.rates, cfg.drivers.fc)
        self.rc_frames = 0
        self._rc_rejected = 0

    # ------------------------------------------------------------------ Plant

    def rebase(self, start_time: float) -> None:
        self.t = start_time
        self._imu_t = start_time
        self.mocap.start_time = start_time

    def step_to(self, t: float) -> None:
        while self.t + self.dt <= t + 1e-12:
            self._step(self.dt)
        if t > self.t:
            self._step(t - self.t)

    def mocap_sample(self, body: str, k: int) -> tuple[float, np.ndarray, np.ndarray] | None:
        t_k = self.mocap.sample_time(k)
        if self.mocap.dropped(t_k):
            return None
        pos, quat = self.drone_pose() if body == "drone" else self.object_pose()
        return t_k, pos, quat

    def imu_sample(self) -> tuple[np.ndarray, np.ndarray]:
        """Body rates and the mean specific force (m/s^2, body FLU) since the previous
        sample, as a decimating accelerometer reports it: the ground's stop of a touchdown
        shows, however short."""
        dt = self.t - self._imu_t
        if dt <= 0.0:
            return self.omega.copy(), self.specific_force.copy()
        felt = (self.v - self._imu_v) / dt
        self._imu_v, self._imu_t = self.v.copy(), self.t
        return self.omega.copy(), self.r.T @ (felt + np.array([0.0, 0.0, GRAVITY]))

    def fc_status(self, t: float) -> FcStatus:
        return FcStatus(t, self.armed)

    def fc_info(self) -> Mapping[str, Any]:
        return {"variant": "POINTMASS", "hover_throttle": self.hover_throttle}

    def push_rc(self, channels_us: Sequence[int]) -> None:
        try:
            throttle, rates, armed = self._decoder.decode(channels_us)
        except ValueError:
            self._rc_rejected += 1
            return
        self.throttle = throttle
        self.rates_cmd = np.asarray(rates, dtype=float)
        self.armed = armed
        self.rc_frames += 1

    def set_gripper_target(self, width: float) -> None:
        if math.isfinite(width):
            self.gripper_target = min(1.0, max(-1.0, float(width)))

    @property
    def gripper_width(self) -> float:
        return self._gripper_width

    @property
    def rc_rejected(self) -> int:
        return self._rc_rejected

    # ------------------------------------------------------------------ physics

    def _step(self, dt: float) -> None:
        gain = GRAVITY / self.hover_throttle
        thrust = gain * self.throttle if self.armed else 0.0
        cmd = self.rates_cmd if self.armed else np.zeros(3)
        self.omega += (cmd - self.omega) * min(1.0, dt / self.rate_tau)
        f_body = np.array([0.0, 0.0, thrust]) - self.drag * (self.r.T @ self.v)
        acc = self.r @ f_body - np.array([0.0, 0.0, GRAVITY])
        on_ground = self.p[2] <= 0.0 and acc[2] <= 0.0
        if on_ground:
            acc = np.zeros(3)
            self.v = np.zeros(3)
            self.omega = np.zeros(3)
        self.specific_force = self.r.T @ (acc + np.array([0.0, 0.0, GRAVITY]))
        self.v = self.v + acc * dt
        self.p = self.p + self.v * dt
        if self.p[2] < 0.0:
            self.p[2] = 0.0
            self.v[2] = max(self.v[2], 0.0)
        self.r = self.r @ so3_exp(self.omega * dt)
        u, _, vt = np.linalg.svd(self.r)
        self.r = u @ vt
        self.t += dt
        step = self._slew * dt
        err = self.gripper_target - self._gripper_width
        self._gripper_width += min(max(err, -step), step)
        grasp_here = self.p - self.grasp_offset
        if not self.attached and self._gripper_width < -0.5:
            self.attached = float(np.linalg.norm(grasp_here - self.object_position)) < 0.05
        if self.attached:
            if self._gripper_width > 0.5:
                self.attached = False
            else:
                self.object_position = grasp_here.copy()

    def drone_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.p.copy(), rotmat_to_quat(self.r)

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        half = self.object_yaw / 2
        return self.object_position.copy(), np.array([math.cos(half), 0, 0, math.sin(half)])


def point_mass_runtime(
    cfg: Config,
    clock: Clock,
    dropouts: Sequence[tuple[float, float]] = (),
    hover_throttle: float = 0.3,
    auto: bool = True,
    measure_overruns: bool = False,
) -> tuple[Runtime, PointMassPlant]:
    """A whole runtime (classical pilot) on a point-mass plant, an object on the table at
    (0.9, 0.05, 0.65) m; ``dropouts``: mocap silent over these (start, end) times (s). The
    config's driver kinds are the runtime's (``plant`` for all three reads the plant, as
    config/hil.yaml has them). Returns ``(runtime, plant)``."""
    from swooper_rt.app import build_runtime, choose_pilot

    plant = PointMassPlant(cfg, hover_throttle=hover_throttle, dropouts=dropouts)
    plant.object_position = np.array([0.9, 0.05, 0.65])
    rt = build_runtime(
        cfg, clock, plant, pilot=choose_pilot(cfg, "classical"), auto=auto,
        measure_overruns=measure_overruns,
    )  # fmt: skip
    return rt, plant
