"""Plain data passed between drivers, estimation and control.

The samples that come off the wire (poses, IMU, FC status) are defined here; the estimates
and the command the tick derives are in :mod:`swooper_rt.estimates` and are re-exported
here. All are immutable.

Everything here is SI and in the project's frames (see docs/architecture.md):
world = mocap frame, right-handed, z up; body = FLU (x forward, y left, z up).
Quaternions are scalar-first ``(w, x, y, z)`` and rotate body vectors into the
world frame. Timestamps ``t`` are seconds on the runtime's clock
(:mod:`swooper_rt.clock`), never wall time read by the core.
"""

from __future__ import annotations

from dataclasses import dataclass

# what the tick derives, and the drivers' inbox: re-exported, the one import place stays here
from swooper_rt.estimates import CtbrCommand, ObjectEstimate, Quat, StateEstimate, Vec3
from swooper_rt.inbox import Inbox

__all__ = [
    "CtbrCommand", "FcStatus", "ImuSample", "Inbox", "ObjectEstimate", "PoseSample",
    "StateEstimate",
]  # fmt: skip


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One motion-capture pose of a rigid body.

    ``t`` is the runtime clock at which the pose was valid (receive time minus the configured
    transport latency, s); ``t_source`` is the mocap system's own timestamp (s; ordering,
    duplicates, rate); ``position`` m, world; ``quaternion`` body -> world. The drivers decode
    vectors straight from the wire into tuples of floats; the estimator gates whatever a
    field holds, so a malformed sample is counted and dropped, never trusted.
    """

    body: str
    t: float
    t_source: float
    position: Vec3
    quaternion: Quat
    quality: float = 1.0
    """In [0, 1], the mocap system's own figure."""
    seq: int = 0


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Flight-controller IMU sample at ``t`` (s), body FLU: ``gyro`` rad/s, ``accel`` specific
    force m/s^2 (+g on z when level and still)."""

    t: float
    gyro: Vec3
    accel: Vec3


@dataclass(frozen=True, slots=True)
class FcStatus:
    """Flight-controller state reported by the link driver at ``t`` (s); ``attitude`` the
    FC's own estimate, roll, pitch, yaw rad (ZYX)."""

    t: float
    armed: bool
    arming_disable_flags: tuple[str, ...] = ()
    battery_v: float | None = None
    failsafe: bool = False
    link_ok: bool = True
    attitude: Vec3 | None = None
