"""Twin-backed drivers behind the protocols of :mod:`swooper_rt.drivers.base`.

They wait only on the clock handed to ``run(inbox, clock)``; on a
:class:`~swooper_rt.clock.SimClock` each driver task registers itself as a
lockstep participant. The twin itself is advanced by whoever owns the clock
(``SimClock.add_advance_hook(lambda t0, t1: twin.step_to(t1))`` in lockstep,
a stepping task in realtime); a driver only reads samples from it and feeds
it commands.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from swooper_rt.clock import Clock, SimClock
from swooper_rt.config import Config
from swooper_rt.hil.twin import Twin
from swooper_rt.rotations import quat_to_euler_zyx
from swooper_rt.samples import FcStatus, ImuSample, Inbox, PoseSample
from swooper_rt.vecmath import quat4, vec3

TWIN_API_VERSION = "1.47"
TWIN_FIRMWARE = "4.6.0"


def lockstep(clock: Clock) -> contextlib.AbstractContextManager[Any]:
    """The clock's participant registration on a SimClock, a no-op context otherwise."""
    return clock.participant() if isinstance(clock, SimClock) else contextlib.nullcontext()


class TwinMocap:
    """Mocap poses of the drone and the object from the twin (noise, latency, dropouts).

    Sample k is valid at k / hil.mocap_rate_hz and delivered after the twin's
    mocap latency; like the real driver it dates each pose as receive time
    minus ``drivers.mocap.latency_s`` and keeps the source time in ``t_source``.
    """

    def __init__(self, twin: Twin, cfg: Config) -> None:
        self._twin = twin
        m = cfg.drivers.mocap
        self._bodies = (("drone", m.drone_body), ("object", m.object_body))
        self._assumed_latency = m.latency_s
        self._stats = {"received": 0, "dropped_dropout": 0}
        self._closed = False

    async def start(self) -> None:
        return None

    async def run(self, inbox: Inbox, clock: Clock) -> None:
        model = self._twin.mocap
        with lockstep(clock):
            k = model.first_sample_delivered_after(clock.now())
            while not self._closed:
                await clock.sleep_until(model.delivery_time(k))
                t_recv = clock.now()
                for body, name in self._bodies:
                    sample = self._twin.mocap_sample(body, k)
                    if sample is None:
                        self._stats["dropped_dropout"] += 1
                        continue
                    t_src, pos, quat = sample
                    inbox.put_mocap(
                        PoseSample(
                            name,
                            t_recv - self._assumed_latency,
                            t_src,
                            vec3(pos),
                            quat4(quat),
                            1.0,
                            k,
                        )
                    )
                    self._stats["received"] += 1
                k += 1

    async def close(self) -> None:
        self._closed = True

    @property
    def stats(self) -> Mapping[str, int]:
        return dict(self._stats)


class TwinFlightController:
    """The simulated Betaflight as a link: IMU polls, status, steady RC frames with latency.

    ``run`` polls the IMU at ``drivers.fc.imu_rate_hz``, reports
    :class:`FcStatus` at ``drivers.fc.status_rate_hz`` and forwards the latest
    ``set_rc`` channels to the twin at ``drivers.fc.rc_rate_hz``, as the MSP
    link resends them; the twin's FC applies each frame after its command latency,
    counted from the twin's own time (so a realtime twin stepped on another time
    base still receives them).
    """

    def __init__(self, twin: Twin, cfg: Config) -> None:
        self._twin = twin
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
        """What the real link learns in its handshake, from the twin's FC."""
        return {
            "api_version": TWIN_API_VERSION,
            "variant": "BTFL",
            "version": TWIN_FIRMWARE,
            "target": "SWOOPER_TWIN",
            "rate_profile": self._cfg.rates,
            "receiver": "msp",
            "hover_throttle": self._twin.hover_throttle(),
        }

    def set_rc(self, channels_us: Sequence[int]) -> None:
        values = [int(c) for c in channels_us]
        if len(values) < self._cfg.drivers.fc.n_channels:
            self._stats["rc_rejected"] += 1
            return
        self._channels = values

    async def run(self, inbox: Inbox, clock: Clock) -> None:
        t0 = clock.now()
        due = dict.fromkeys(self._periods, t0)
        with lockstep(clock):
            while not self._closed:
                name = min(due, key=lambda n: due[n])
                await clock.sleep_until(due[name])
                t = clock.now()
                if name == "imu":
                    gyro, accel = self._twin.imu_sample()
                    inbox.put_imu(ImuSample(t, vec3(gyro), vec3(accel)))
                    self._stats["imu_samples"] += 1
                elif name == "rc":
                    if self._channels is not None:
                        self._twin.push_rc(self._channels)
                        self._stats["rc_frames"] += 1
                else:
                    inbox.put_fc_status(self.status(t))
                    self._stats["status"] += 1
                due[name] += self._periods[name]

    def status(self, t: float) -> FcStatus:
        """The FC's state as the link would report it at ``t``."""
        fc = self._twin.fc
        q = self._twin.truth().quaternion
        return FcStatus(
            t=t,
            armed=fc.armed,
            arming_disable_flags=fc.arming_disable_flags,
            battery_v=self._twin.battery_voltage(),
            failsafe=False,
            link_ok=True,
            attitude=np.array(quat_to_euler_zyx(q)),
        )

    async def close(self) -> None:
        self._closed = True

    @property
    def stats(self) -> Mapping[str, int]:
        return {**self._stats, "fc_rc_rejected": self._twin.fc.rc_rejected}


class TwinGripper:
    """The gripper servo of the twin; it slews at the airframe's servo speed."""

    def __init__(self, twin: Twin, cfg: Config) -> None:
        self._twin = twin
        self._failsafe = cfg.drivers.gripper.failsafe
        self.rejected = 0

    def command(self, width: float, t: float) -> None:
        if not math.isfinite(width):
            self.rejected += 1
            return
        self._twin.set_gripper_target(width)

    @property
    def width(self) -> float:
        return self._twin.gripper_width

    def failsafe(self) -> None:
        target = {"open": 1.0, "closed": -1.0}.get(self._failsafe, self._twin.gripper_width)
        self._twin.set_gripper_target(target)

    def close(self) -> None:
        return None
