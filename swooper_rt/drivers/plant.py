"""Drivers over a simulated world: the :class:`Plant` protocol and the one set of drivers on it.

A plant is a simulated drone, gripper and object the drivers sense and command, with its
own physics stepped to the runtime clock (``plant.step_to(t)``; :meth:`Clock.attach` keeps
it there). Two implement it: the pybullet twin (:class:`swooper_rt.hil.twin.Twin`, the
simulator of record) and the point-mass plant (:class:`swooper_rt.hil.pointmass.
PointMassPlant`, for tests of the core and the loop). The drivers here are the
``plant`` kind of each part (:mod:`swooper_rt.drivers.registry`): they read samples from the
plant and feed it commands at the rates a real driver would, and wait only on the clock
handed to ``run(inbox, clock)`` (registered as lockstep participants).

Units and frames are the runtime's: SI, world z up, body FLU, quaternions ``(w, x, y, z)``
body -> world, times on the runtime clock (s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

from swooper_rt.betaflight.msp import RATE_PROFILE_KEYS
from swooper_rt.samples import FcStatus, ImuSample, Inbox, PoseSample
from swooper_rt.vecmath import quat4, vec3

if TYPE_CHECKING:
    from swooper_rt.clock import Clock
    from swooper_rt.config import Config


class MocapTiming(Protocol):
    """When the plant's mocap samples exist: sample ``k`` reaches the receiver at
    ``delivery_time(k)``."""

    def delivery_time(self, k: int) -> float: ...

    def first_sample_delivered_after(self, t: float) -> int: ...


class Plant(Protocol):
    """A simulated world the ``plant`` drivers sense and command."""

    mocap: MocapTiming

    def rebase(self, start_time: float) -> None:
        """Put the plant's t = 0 at ``start_time`` on the runtime clock (before it steps)."""
        ...

    def step_to(self, t: float) -> None:
        """Advance the physics to time ``t`` (s, runtime clock)."""
        ...

    def mocap_sample(
        self, body: str, k: int
    ) -> tuple[float, Sequence[float], Sequence[float]] | None:
        """Mocap sample ``k`` of ``"drone"`` or ``"object"``: (source time s, position m,
        quaternion), or None when it is not delivered (a dropout)."""
        ...

    def imu_sample(self) -> tuple[Sequence[float], Sequence[float]]:
        """(gyro rad/s, specific force m/s^2), body FLU, as the FC's IMU reads them now."""
        ...

    def fc_status(self, t: float) -> FcStatus:
        """The simulated FC's state as its link would report it at ``t``."""
        ...

    def fc_info(self) -> Mapping[str, Any]:
        """What a link learns about the simulated FC in its handshake."""
        ...

    def push_rc(self, channels_us: Sequence[int]) -> None:
        """An RC frame (µs, FC channel order) arriving now."""
        ...

    def set_gripper_target(self, width: float) -> None:
        """Servo target, normalised width (-1 closed, +1 open); the servo slews to it."""
        ...

    @property
    def gripper_width(self) -> float:
        """The servo's width now (normalised)."""
        ...

    @property
    def rc_rejected(self) -> int:
        """RC frames the simulated FC refused."""
        ...


class PlantMocap:
    """Mocap poses of the drone and the object from the plant (its noise, latency, dropouts).

    Sample k is delivered at ``plant.mocap.delivery_time(k)``; like the real driver it dates
    each pose as receive time minus ``drivers.mocap.latency_s`` and keeps the source time in
    ``t_source``.
    """

    def __init__(self, plant: Plant, cfg: Config) -> None:
        self._plant = plant
        m = cfg.drivers.mocap
        self._bodies = (("drone", m.drone_body), ("object", m.object_body))
        self._assumed_latency = m.latency_s
        self._stats = {"received": 0, "dropped_dropout": 0}
        self._closed = False

    async def start(self) -> None:
        return None

    async def run(self, inbox: Inbox, clock: Clock) -> None:
        timing = self._plant.mocap
        with clock.participant():
            k = timing.first_sample_delivered_after(clock.now())
            while not self._closed:
                await clock.sleep_until(timing.delivery_time(k))
                t_recv = clock.now()
                for body, name in self._bodies:
                    sample = self._plant.mocap_sample(body, k)
                    if sample is None:
                        self._stats["dropped_dropout"] += 1
                        continue
                    t_src, pos, quat = sample
                    pose = PoseSample(
                        name, t_recv - self._assumed_latency, t_src, vec3(pos), quat4(quat), 1.0, k
                    )
                    inbox.put_mocap(pose)
                    self._stats["received"] += 1
                k += 1

    async def close(self) -> None:
        self._closed = True

    @property
    def stats(self) -> Mapping[str, int]:
        return dict(self._stats)


class PlantFlightController:
    """The plant's simulated FC as a link: IMU polls, status, steady RC frames.

    ``run`` polls the IMU at ``drivers.fc.imu_rate_hz``, reports :class:`FcStatus` at
    ``drivers.fc.status_rate_hz`` and forwards the latest ``set_rc`` channels to the plant at
    ``drivers.fc.rc_rate_hz``, as the MSP link resends them.
    """

    def __init__(self, plant: Plant, cfg: Config) -> None:
        self._plant = plant
        self._cfg = cfg
        fc = cfg.drivers.fc
        self._periods = {
            "imu": 1.0 / fc.imu_rate_hz,
            "rc": 1.0 / fc.rc_rate_hz,
            "status": 1.0 / fc.status_rate_hz if fc.status_rate_hz > 0 else math.inf,
        }
        self._channels: list[int] | None = None
        self._stats = {"imu_samples": 0, "status": 0, "rc_frames": 0, "rc_rejected": 0}
        self._closed = False

    async def start(self) -> Mapping[str, Any]:
        """What the real link learns in its handshake, from the plant's FC (its rate profile
        is the config's, in the link's form: ``RcTuning.rate_profile_fields``)."""
        rates = self._cfg.rates
        profile = {k: getattr(rates, k) for k in (*RATE_PROFILE_KEYS, "thr_hover")}
        return {"rate_profile": profile, "receiver": "msp", **self._plant.fc_info()}

    @property
    def channels(self) -> tuple[int, ...] | None:
        """The latest channels given to :meth:`set_rc` (µs), None before the first."""
        return None if self._channels is None else tuple(self._channels)

    def set_rc(self, channels_us: Sequence[int]) -> None:
        values = [int(c) for c in channels_us]
        if len(values) < self._cfg.drivers.fc.n_channels:
            self._stats["rc_rejected"] += 1
            return
        self._channels = values

    async def run(self, inbox: Inbox, clock: Clock) -> None:
        t0 = clock.now()
        due = dict.fromkeys(self._periods, t0)
        with clock.participant():
            while not self._closed:
                name = min(due, key=lambda n: due[n])
                await clock.sleep_until(due[name])
                t = clock.now()
                if name == "imu":
                    gyro, accel = self._plant.imu_sample()
                    inbox.put_imu(ImuSample(t, vec3(gyro), vec3(accel)))
                    self._stats["imu_samples"] += 1
                elif name == "rc":
                    if self._channels is not None:
                        self._plant.push_rc(self._channels)
                        self._stats["rc_frames"] += 1
                else:
                    inbox.put_fc_status(self._plant.fc_status(t))
                    self._stats["status"] += 1
                due[name] += self._periods[name]

    async def close(self) -> None:
        self._closed = True

    @property
    def stats(self) -> Mapping[str, int]:
        return {**self._stats, "fc_rc_rejected": self._plant.rc_rejected}


class PlantGripper:
    """The plant's gripper servo; it slews at the plant's servo speed."""

    def __init__(self, plant: Plant, cfg: Config) -> None:
        self._plant = plant
        self._failsafe = cfg.drivers.gripper.failsafe
        self.rejected = 0

    def command(self, width: float, t: float) -> None:
        if not math.isfinite(width):
            self.rejected += 1
            return
        self._plant.set_gripper_target(width)

    @property
    def width(self) -> float:
        return self._plant.gripper_width

    def failsafe(self) -> None:
        width = self._plant.gripper_width
        self._plant.set_gripper_target({"open": 1.0, "closed": -1.0}.get(self._failsafe, width))

    def close(self) -> None:
        return None


def _plant(part: str, plant: Plant | None) -> Plant:
    if plant is None:
        from swooper_rt.drivers.registry import NeedsPlant

        raise NeedsPlant(part)
    return plant


def build_mocap(cfg: Config, plant: Plant | None) -> PlantMocap:
    """The ``plant`` kind of ``drivers.mocap``."""
    return PlantMocap(_plant("mocap", plant), cfg)


def build_flight_controller(cfg: Config, plant: Plant | None) -> PlantFlightController:
    """The ``plant`` kind of ``drivers.fc``."""
    return PlantFlightController(_plant("fc", plant), cfg)


def build_gripper(cfg: Config, plant: Plant | None) -> PlantGripper:
    """The ``plant`` kind of ``drivers.gripper``."""
    return PlantGripper(_plant("gripper", plant), cfg)
