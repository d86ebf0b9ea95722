"""Plain data passed between drivers, estimation and control.

The samples that come off the wire (poses, IMU, FC status) are defined here and are not
compiled: a malformed one must still be constructible, then counted and dropped by the
estimator. The estimates and the command the tick derives are in
:mod:`swooper_rt.estimates` (compiled with the tick) and re-exported here.

Everything here is SI and in the project's frames (see docs/architecture.md):
world = mocap frame, right-handed, z up; body = FLU (x forward, y left, z up).
Quaternions are scalar-first ``(w, x, y, z)`` and rotate body vectors into the
world frame. Timestamps ``t`` are seconds on the runtime's clock
(:mod:`swooper_rt.clock`), never wall time read by the core.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# what the tick derives (compiled with it): re-exported, the one import place stays here
from swooper_rt.estimates import CtbrCommand, ObjectEstimate, StateEstimate

__all__ = [
    "CtbrCommand", "FcStatus", "ImuSample", "Inbox", "ObjectEstimate", "PoseSample",
    "StateEstimate",
]  # fmt: skip


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One motion-capture pose of a rigid body.

    ``t`` is the runtime clock at which the pose was valid (receive time minus
    the configured transport latency); ``t_source`` is the mocap system's own
    timestamp (used for ordering, duplicate detection and rate monitoring).
    The drivers deliver vectors as tuples of floats, decoded straight from the wire
    (no array: the tick reads floats); the estimator gates whatever a field holds
    (an array or any sequence passes the same checks).
    """

    body: str
    t: float
    t_source: float
    position: tuple[float, float, float]  # m, world
    quaternion: tuple[float, float, float, float]  # w, x, y, z, body -> world
    quality: float = 1.0
    seq: int = 0


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Flight-controller IMU sample in body FLU.

    ``gyro`` in rad/s, ``accel`` is specific force in m/s^2 (reads +g on z when
    level and still); tuples of floats, as :class:`PoseSample`'s vectors.
    """

    t: float
    gyro: tuple[float, float, float]  # rad/s, body FLU
    accel: tuple[float, float, float]  # m/s^2, body FLU, specific force


@dataclass(frozen=True, slots=True)
class FcStatus:
    """Flight-controller state reported by the link driver."""

    t: float
    armed: bool
    arming_disable_flags: tuple[str, ...] = ()
    battery_v: float | None = None
    failsafe: bool = False
    link_ok: bool = True
    attitude: np.ndarray | None = None  # (3,) roll, pitch, yaw rad (ZYX), FC's own estimate


@dataclass(slots=True)
class Inbox:
    """Samples the driver tasks delivered since the last control tick.

    Driver tasks append; the control tick drains. Single asyncio thread, so no
    locking. Bounded: beyond ``limit`` samples per list the oldest are dropped
    and counted (a stalled tick must not grow memory).
    """

    limit: int = 512
    mocap: list[PoseSample] = field(default_factory=list)
    imu: list[ImuSample] = field(default_factory=list)
    fc_status: FcStatus | None = None
    dropped: int = 0

    def put_mocap(self, sample: PoseSample) -> None:
        self._append(self.mocap, sample)

    def put_imu(self, sample: ImuSample) -> None:
        self._append(self.imu, sample)

    def put_fc_status(self, status: FcStatus) -> None:
        self.fc_status = status

    def _append(self, items: list, sample: object) -> None:
        items.append(sample)
        if len(items) > self.limit:
            del items[0]
            self.dropped += 1

    def drain(self) -> tuple[list[PoseSample], list[ImuSample], FcStatus | None]:
        mocap, imu, status = self.mocap, self.imu, self.fc_status
        self.mocap, self.imu = [], []
        return mocap, imu, status
