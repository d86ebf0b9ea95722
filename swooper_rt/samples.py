"""Plain data passed between drivers, estimation and control.

The samples that come off the wire (poses, IMU, FC status) are defined here. A malformed
pose or IMU sample must still be constructible, then counted and dropped by the
estimator: their fields are typed ``Any`` and the comments give what a driver delivers.
Treat a sample as read-only. The estimates and the command the tick derives are in
:mod:`swooper_rt.estimates` and are re-exported here.

Everything here is SI and in the project's frames (see docs/architecture.md):
world = mocap frame, right-handed, z up; body = FLU (x forward, y left, z up).
Quaternions are scalar-first ``(w, x, y, z)`` and rotate body vectors into the
world frame. Timestamps ``t`` are seconds on the runtime's clock
(:mod:`swooper_rt.clock`), never wall time read by the core.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

# what the tick derives, and the drivers' inbox: re-exported, the one import place stays here
from swooper_rt.estimates import CtbrCommand, ObjectEstimate, StateEstimate
from swooper_rt.inbox import Inbox

__all__ = [
    "CtbrCommand", "FcStatus", "ImuSample", "Inbox", "ObjectEstimate", "PoseSample",
    "StateEstimate",
]  # fmt: skip


@dataclass(slots=True)
class PoseSample:
    """One motion-capture pose of a rigid body.

    ``t`` is the runtime clock at which the pose was valid (receive time minus
    the configured transport latency); ``t_source`` is the mocap system's own
    timestamp (used for ordering, duplicate detection and rate monitoring).
    The drivers deliver vectors as tuples of floats, decoded straight from the wire
    (no array: the tick reads floats); the estimator gates whatever a field holds
    (an array or any sequence passes the same checks).
    """

    body: Any  # str: the rigid body's name
    t: Any  # float, s
    t_source: Any  # float, s
    position: Any  # tuple[float, float, float], m, world
    quaternion: Any  # tuple[float, float, float, float], w, x, y, z, body -> world
    quality: Any = 1.0  # float in [0, 1]
    seq: Any = 0  # int


@dataclass(slots=True)
class ImuSample:
    """Flight-controller IMU sample in body FLU.

    ``gyro`` in rad/s, ``accel`` is specific force in m/s^2 (reads +g on z when
    level and still); tuples of floats, as :class:`PoseSample`'s vectors.
    """

    t: Any  # float, s
    gyro: Any  # tuple[float, float, float], rad/s, body FLU
    accel: Any  # tuple[float, float, float], m/s^2, body FLU, specific force


@dataclass(slots=True)
class FcStatus:
    """Flight-controller state reported by the link driver."""

    t: float
    armed: bool
    arming_disable_flags: tuple[str, ...] = ()
    battery_v: float | None = None
    failsafe: bool = False
    link_ok: bool = True
    attitude: np.ndarray | None = None  # (3,) roll, pitch, yaw rad (ZYX), FC's own estimate
