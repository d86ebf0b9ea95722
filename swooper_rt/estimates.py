"""What the tick derives each period: the drone's state, the object's pose, the command.

SI and the project's frames (see :mod:`swooper_rt.samples`). Compiled with the tick
(``setup.py``), so every ``__init__`` is written out (a dataclass-generated one would run
interpreted) and the types are checked when an estimate is built. Not frozen: a compiled
``__init__`` cannot assign a frozen dataclass's fields; treat them as read-only all the
same (consumers that need another value build a new one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True, init=False)
class CtbrCommand:
    """Collective thrust + body rates + gripper, in SI.

    ``thrust`` is mass-normalised collective thrust in m/s^2 along body z;
    ``rates`` body rates in rad/s, FLU; ``gripper`` normalised width
    (-1 closed, +1 open).
    """

    thrust: float
    rates: np.ndarray  # (3,) rad/s, body FLU
    gripper: float

    def __init__(self, thrust: float, rates: np.ndarray, gripper: float) -> None:
        self.thrust = thrust
        self.rates = rates
        self.gripper = gripper


@dataclass(slots=True, init=False)
class StateEstimate:
    """The drone's fused state at time ``t`` (world z-up, body FLU, SI).

    ``mocap_age`` / ``imu_age`` are seconds since the last accepted sample of
    each source (``inf`` before the first one); ``valid`` is False until the
    first accepted mocap pose.
    """

    t: float
    position: np.ndarray  # (3,) m, world
    velocity: np.ndarray  # (3,) m/s, world
    quaternion: np.ndarray  # (4,) w, x, y, z
    euler: np.ndarray  # (3,) roll, pitch, yaw rad, ZYX
    omega: np.ndarray  # (3,) rad/s, body FLU
    accel: np.ndarray  # (3,) specific force m/s^2, body FLU (IMU)
    mocap_age: float
    imu_age: float
    mocap_rate_hz: float
    valid: bool

    def __init__(
        self,
        t: float,
        position: np.ndarray,
        velocity: np.ndarray,
        quaternion: np.ndarray,
        euler: np.ndarray,
        omega: np.ndarray,
        accel: np.ndarray,
        mocap_age: float,
        imu_age: float,
        mocap_rate_hz: float,
        valid: bool,
    ) -> None:
        self.t = t
        self.position = position
        self.velocity = velocity
        self.quaternion = quaternion
        self.euler = euler
        self.omega = omega
        self.accel = accel
        self.mocap_age = mocap_age
        self.imu_age = imu_age
        self.mocap_rate_hz = mocap_rate_hz
        self.valid = valid


@dataclass(slots=True, init=False)
class ObjectEstimate:
    """The target object's pose at time ``t`` (last accepted mocap pose, held)."""

    t: float
    position: np.ndarray  # (3,) m, world
    quaternion: np.ndarray  # (4,) w, x, y, z
    yaw: float  # rad
    tilt: float  # rad between the object's z axis and world z
    age: float
    valid: bool

    def __init__(
        self,
        t: float,
        position: np.ndarray,
        quaternion: np.ndarray,
        yaw: float,
        tilt: float,
        age: float,
        valid: bool,
    ) -> None:
        self.t = t
        self.position = position
        self.quaternion = quaternion
        self.yaw = yaw
        self.tilt = tilt
        self.age = age
        self.valid = valid
