"""What the tick derives each period: the drone's state, the object's pose, the command.

SI and the project's frames (see :mod:`swooper_rt.samples`).

The estimates hold their vectors as tuples of Python floats (``position_f``,
``velocity_f``, ...), which is what the tick computes with; the NumPy arrays of the same
values (``position``, ``velocity``, ...) are built on first read, once, and are
read-only. Building six small arrays per tick cost more than all the float arithmetic
that reads them; most ticks nobody but the recorder and the telemetry asks for them,
after the tick. Treat an estimate as immutable.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from swooper_rt.vecmath import quat4, vec3

Vec3 = tuple[float, float, float]
"""Three components as Python floats."""
Quat = tuple[float, float, float, float]
"""A quaternion ``(w, x, y, z)`` as Python floats."""


def frozen_array(v: tuple[float, ...]) -> np.ndarray:
    """A read-only float64 array of ``v`` (a cached view of an estimate's floats)."""
    a = np.array(v)
    a.setflags(write=False)
    return a


class _FloatVectors:
    """Read-only arrays of a class's float-tuple vectors, each built on its first read."""

    _arrays: list[np.ndarray | None]

    def _array(self, k: int, v: tuple[float, ...]) -> np.ndarray:
        a = self._arrays[k]
        if a is None:
            a = self._arrays[k] = frozen_array(v)
        return a


class CtbrCommand(_FloatVectors):
    """Collective thrust + body rates + gripper, in SI.

    ``thrust`` is mass-normalised collective thrust in m/s^2 along body z;
    ``rates_f`` body rates in rad/s, FLU, as floats (``rates``: the same as a read-only
    array); ``gripper`` normalised width (-1 closed, +1 open).
    """

    thrust: float
    rates_f: Vec3
    gripper: float

    def __init__(self, thrust: float, rates: Sequence[float] | np.ndarray, gripper: float) -> None:
        self.thrust = thrust
        self.rates_f = vec3(rates)
        self.gripper = gripper
        self._arrays = [None]

    @property
    def rates(self) -> np.ndarray:
        return self._array(0, self.rates_f)

    def __repr__(self) -> str:
        return (
            f"CtbrCommand(thrust={self.thrust!r}, rates={self.rates_f!r}, gripper={self.gripper!r})"
        )


class StateEstimate(_FloatVectors):
    """The drone's fused state at time ``t`` (world z-up, body FLU, SI).

    Vectors (as floats in the ``*_f`` attributes, as read-only arrays in the properties
    of the same name without ``_f``): ``position`` m, world; ``velocity`` m/s, world;
    ``quaternion`` ``(w, x, y, z)`` body -> world; ``euler`` roll, pitch, yaw rad (ZYX);
    ``omega`` body rates rad/s, FLU; ``accel`` specific force m/s^2, body FLU (IMU).
    ``mocap_age`` / ``imu_age`` are seconds since the last accepted sample of each source
    (``inf`` before the first one); ``valid`` is False until the first accepted mocap
    pose. The constructor takes each vector as any float sequence or array.
    """

    t: float
    position_f: Vec3
    velocity_f: Vec3
    quaternion_f: Quat
    euler_f: Vec3
    omega_f: Vec3
    accel_f: Vec3
    mocap_age: float
    imu_age: float
    mocap_rate_hz: float
    valid: bool

    def __init__(
        self,
        t: float,
        position: Sequence[float] | np.ndarray,
        velocity: Sequence[float] | np.ndarray,
        quaternion: Sequence[float] | np.ndarray,
        euler: Sequence[float] | np.ndarray,
        omega: Sequence[float] | np.ndarray,
        accel: Sequence[float] | np.ndarray,
        mocap_age: float,
        imu_age: float,
        mocap_rate_hz: float,
        valid: bool,
    ) -> None:
        self.t = t
        self.position_f = vec3(position)
        self.velocity_f = vec3(velocity)
        self.quaternion_f = quat4(quaternion)
        self.euler_f = vec3(euler)
        self.omega_f = vec3(omega)
        self.accel_f = vec3(accel)
        self.mocap_age = mocap_age
        self.imu_age = imu_age
        self.mocap_rate_hz = mocap_rate_hz
        self.valid = valid
        self._arrays = [None, None, None, None, None, None]

    @property
    def position(self) -> np.ndarray:
        return self._array(0, self.position_f)

    @property
    def velocity(self) -> np.ndarray:
        return self._array(1, self.velocity_f)

    @property
    def quaternion(self) -> np.ndarray:
        return self._array(2, self.quaternion_f)

    @property
    def euler(self) -> np.ndarray:
        return self._array(3, self.euler_f)

    @property
    def omega(self) -> np.ndarray:
        return self._array(4, self.omega_f)

    @property
    def accel(self) -> np.ndarray:
        return self._array(5, self.accel_f)

    def __repr__(self) -> str:
        return (
            f"StateEstimate(t={self.t!r}, position={self.position_f!r}, "
            f"velocity={self.velocity_f!r}, quaternion={self.quaternion_f!r}, "
            f"euler={self.euler_f!r}, omega={self.omega_f!r}, accel={self.accel_f!r}, "
            f"mocap_age={self.mocap_age!r}, imu_age={self.imu_age!r}, "
            f"mocap_rate_hz={self.mocap_rate_hz!r}, valid={self.valid!r})"
        )


class ObjectEstimate(_FloatVectors):
    """The target object's pose at time ``t`` (last accepted mocap pose, held).

    ``position`` m, world and ``quaternion`` ``(w, x, y, z)`` as floats (``*_f``) and as
    read-only arrays; ``yaw`` rad; ``tilt`` rad between the object's z axis and world z;
    ``age`` s since the pose was accepted.
    """

    t: float
    position_f: Vec3
    quaternion_f: Quat
    yaw: float
    tilt: float
    age: float
    valid: bool

    def __init__(
        self,
        t: float,
        position: Sequence[float] | np.ndarray,
        quaternion: Sequence[float] | np.ndarray,
        yaw: float,
        tilt: float,
        age: float,
        valid: bool,
    ) -> None:
        self.t = t
        self.position_f = vec3(position)
        self.quaternion_f = quat4(quaternion)
        self.yaw = yaw
        self.tilt = tilt
        self.age = age
        self.valid = valid
        self._arrays = [None, None]

    @property
    def position(self) -> np.ndarray:
        return self._array(0, self.position_f)

    @property
    def quaternion(self) -> np.ndarray:
        return self._array(1, self.quaternion_f)

    def __repr__(self) -> str:
        return (
            f"ObjectEstimate(t={self.t!r}, position={self.position_f!r}, "
            f"quaternion={self.quaternion_f!r}, yaw={self.yaw!r}, tilt={self.tilt!r}, "
            f"age={self.age!r}, valid={self.valid!r})"
        )
