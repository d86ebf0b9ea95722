"""Fake drivers over a point-mass plant, for tests of the core and the loop.

Not a simulator of record (that is the pybullet twin in ``hil/``): a rigid body
with ideal first-order body-rate tracking and thrust proportional to throttle,
enough to fly take-off, hover, a grasp and a landing in lockstep tests. The
fake flight controller decodes RC channels with the same
:class:`~swooper_rt.betaflight.rc.RcDecoder` the twin uses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swooper_rt.betaflight.rc import RcDecoder
from swooper_rt.clock import Clock, SimClock
from swooper_rt.config import Config
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import quat_normalize
from swooper_rt.samples import FcStatus, ImuSample, Inbox, PoseSample
from swooper_rt.vecmath import quat4, vec3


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


@dataclass
class PointMassPlant:
    """Rigid body: thrust = gain * throttle along body z, body rates track commands (tau)."""

    hover_throttle: float = 0.3
    rate_tau: float = 0.03
    drag: float = 0.1
    dt: float = 1.0 / 500.0
    t: float = 0.0
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    r: np.ndarray = field(default_factory=lambda: np.eye(3))
    omega: np.ndarray = field(default_factory=lambda: np.zeros(3))
    throttle: float = 0.0
    rates_cmd: np.ndarray = field(default_factory=lambda: np.zeros(3))
    armed: bool = False
    object_position: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.5]))
    object_yaw: float = 0.0
    gripper_width: float = 1.0
    attached: bool = False
    grasp_offset: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.16]))
    specific_force: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, GRAVITY]))

    def step_to(self, t: float) -> None:
        while self.t + self.dt <= t + 1e-12:
            self._step(self.dt)
        if t > self.t:
            self._step(t - self.t)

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
        grasp_here = self.p - self.grasp_offset
        if not self.attached and self.gripper_width < -0.5:
            self.attached = float(np.linalg.norm(grasp_here - self.object_position)) < 0.05
        if self.attached:
            if self.gripper_width > 0.5:
                self.attached = False
            else:
                self.object_position = grasp_here.copy()

    def drone_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.p.copy(), rotmat_to_quat(self.r)

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        half = self.object_yaw / 2
        return self.object_position.copy(), np.array([math.cos(half), 0, 0, math.sin(half)])


class _Participating:
    async def _participate(self, clock: Clock, body: Any) -> None:
        if isinstance(clock, SimClock):
            with clock.participant():
                await body()
        else:
            await body()


class FakeMocap(_Participating):
    """Publishes the plant's drone and object poses at ``rate_hz`` with optional dropouts."""

    def __init__(
        self,
        plant: PointMassPlant,
        cfg: Config,
        rate_hz: float = 150.0,
        dropouts: Sequence[tuple[float, float]] = (),
    ) -> None:
        self.plant = plant
        self.names = (cfg.drivers.mocap.drone_body, cfg.drivers.mocap.object_body)
        self.period = 1.0 / rate_hz
        self.dropouts = list(dropouts)
        self._stats = {"sent": 0, "dropped_dropout": 0}
        self._stop = False

    async def start(self) -> None:
        return None

    async def run(self, inbox: Inbox, clock: Clock) -> None:
        async def body() -> None:
            seq = 0
            t = clock.now()
            while not self._stop:
                t += self.period
                await clock.sleep_until(t)
                now = clock.now()
                if any(a <= now < b for a, b in self.dropouts):
                    self._stats["dropped_dropout"] += 1
                    continue
                seq += 1
                for name, (pos, quat) in zip(
                    self.names, (self.plant.drone_pose(), self.plant.object_pose()), strict=True
                ):
                    inbox.put_mocap(PoseSample(name, now, now, vec3(pos), quat4(quat), 1.0, seq))
                    self._stats["sent"] += 1

        await self._participate(clock, body)

    async def close(self) -> None:
        self._stop = True

    @property
    def stats(self) -> Mapping[str, int]:
        return dict(self._stats)


class FakeFlightController(_Participating):
    """Decodes RC channels into the plant and polls its IMU at ``imu_rate_hz``."""

    def __init__(self, plant: PointMassPlant, cfg: Config, imu_rate_hz: float = 150.0) -> None:
        self.plant = plant
        self.decoder = RcDecoder(cfg.rates, cfg.drivers.fc)
        self.period = 1.0 / imu_rate_hz
        self.channels: list[int] = []
        self.imu_stall: tuple[float, float] | None = None
        self._stats = {"rc_frames": 0, "imu_samples": 0}
        self._stop = False

    async def start(self) -> Mapping[str, Any]:
        return {"variant": "FAKE", "api_version": "0.0"}

    async def run(self, inbox: Inbox, clock: Clock) -> None:
        async def body() -> None:
            t = clock.now()
            n = 0
            while not self._stop:
                t += self.period
                await clock.sleep_until(t)
                now = clock.now()
                if self.imu_stall is not None and self.imu_stall[0] <= now < self.imu_stall[1]:
                    continue
                inbox.put_imu(
                    ImuSample(now, vec3(self.plant.omega), vec3(self.plant.specific_force))
                )
                self._stats["imu_samples"] += 1
                n += 1
                if n % 15 == 0:
                    inbox.put_fc_status(FcStatus(now, self.plant.armed))

        await self._participate(clock, body)

    def set_rc(self, channels_us: Sequence[int]) -> None:
        self.channels = list(channels_us)
        throttle, rates, armed = self.decoder.decode(self.channels)
        self.plant.throttle = throttle
        self.plant.rates_cmd = np.asarray(rates, dtype=float)
        self.plant.armed = armed
        self._stats["rc_frames"] += 1

    async def close(self) -> None:
        self._stop = True

    @property
    def stats(self) -> Mapping[str, int]:
        return dict(self._stats)


class FakeGripper:
    """Slew-limited normalised width; mirrors it into the plant."""

    def __init__(self, plant: PointMassPlant | None = None, close_time_s: float = 0.1) -> None:
        self.plant = plant
        self.rate = 2.0 / close_time_s if close_time_s > 0 else math.inf
        self._width = 1.0
        self._t: float | None = None
        self.commands: list[tuple[float, float]] = []

    def command(self, width: float, t: float) -> None:
        width = float(np.clip(width, -1.0, 1.0))
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        step = self.rate * dt
        self._width += float(np.clip(width - self._width, -step, step))
        self.commands.append((t, width))
        if self.plant is not None:
            self.plant.gripper_width = self._width

    @property
    def width(self) -> float:
        return self._width

    def failsafe(self) -> None:
        return None

    def close(self) -> None:
        return None


def fake_runtime(
    cfg: Config,
    clock: Clock,
    dropouts: Sequence[tuple[float, float]] = (),
    hover_throttle: float = 0.3,
    auto: bool = True,
    measure_overruns: bool = False,
) -> tuple[Any, PointMassPlant]:
    """A whole runtime (classical pilot) on these drivers over a point-mass plant, an
    object on the table at (0.9, 0.05, 0.65) m; ``dropouts``: mocap silent over these
    (start, end) times (s). On a :class:`SimClock` the plant steps with the clock; on a
    wall clock a task steps it at 240 Hz. Returns ``(runtime, plant)``."""
    import asyncio

    from swooper_rt.app import assemble, choose_pilot

    plant = PointMassPlant(hover_throttle=hover_throttle)
    plant.object_position = np.array([0.9, 0.05, 0.65])
    rt = assemble(
        cfg, FakeMocap(plant, cfg, dropouts=dropouts), FakeFlightController(plant, cfg),
        FakeGripper(plant), clock, choose_pilot(cfg, "classical"), auto=auto,
        measure_overruns=measure_overruns,
    )  # fmt: skip
    if isinstance(clock, SimClock):
        clock.add_advance_hook(lambda a, b: plant.step_to(b))
    else:

        async def physics() -> None:
            t0 = clock.now()
            while True:
                await asyncio.sleep(1 / 240)
                plant.step_to(clock.now() - t0)

        rt.extra_tasks.append(physics)
    return rt, plant
