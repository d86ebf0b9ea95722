"""What the tick derives each period: the drone's state, the object's pose, the command.

SI and the project's frames (see :mod:`swooper_rt.samples`): world z up, body FLU,
quaternions ``(w, x, y, z)`` body -> world. Each vector is one field, a tuple of Python
floats; the values are immutable.
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
"""Three components as Python floats."""
Quat = tuple[float, float, float, float]
"""A quaternion ``(w, x, y, z)`` as Python floats."""


@dataclass(frozen=True, slots=True)
class CtbrCommand:
    """Collective thrust + body rates + gripper, in SI: ``thrust`` mass-normalised collective
    thrust (m/s^2, along body z), ``rates`` body rates (rad/s, FLU), ``gripper`` normalised
    width (-1 closed, +1 open)."""

    thrust: float
    rates: Vec3
    gripper: float


@dataclass(frozen=True, slots=True)
class StateEstimate:
    """The drone's fused state at time ``t`` (s): ``position`` m, world; ``velocity`` m/s,
    world; ``quaternion`` body -> world; ``euler`` roll, pitch, yaw rad (ZYX); ``omega`` body
    rates rad/s, FLU; ``accel`` specific force m/s^2, body FLU (the IMU's). ``mocap_age`` /
    ``imu_age`` are seconds since the last accepted sample of each source (``inf`` before
    the first one); ``mocap_rate_hz`` the accepted pose rate; ``valid`` is False until the
    first accepted pose and once it is older than the estimator's timeout."""

    t: float
    position: Vec3
    velocity: Vec3
    quaternion: Quat
    euler: Vec3
    omega: Vec3
    accel: Vec3
    mocap_age: float
    imu_age: float
    mocap_rate_hz: float
    valid: bool


@dataclass(frozen=True, slots=True)
class ObjectEstimate:
    """The target object's pose at time ``t`` (s), its last accepted mocap pose, held:
    ``position`` m, world; ``quaternion``; ``yaw`` rad; ``tilt`` rad between the object's z
    axis and world z; ``age`` s since the pose was accepted (``inf``: never); ``valid``
    while that is within the estimator's object timeout."""

    t: float
    position: Vec3
    quaternion: Quat
    yaw: float
    tilt: float
    age: float
    valid: bool
