# ruff: noqa: RUF009 -- rng() builds range-checked dataclass fields, as in config.py
"""The twin's airframe: mass, inertia, motors, drag, rate-loop gains and gripper geometry.

Loaded from ``config/airframe/*.yaml`` into frozen dataclasses, validated with
the same machinery as :mod:`swooper_rt.config` (errors name file + key path).
Body frame FLU, SI units; how the shipped values were derived is in docs/hil.md.

Motor layout (Betaflight QUADX, props-in): motor 1 rear-right, 2 front-right,
3 rear-left, 4 front-left; motors 1 and 4 spin clockwise seen from above, so
their drag torque on the body is +z (FLU yaw left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from swooper_rt.config import ConfigError, Vec3, convert, read_yaml, rng
from swooper_rt.frames import GRAVITY

MOTOR_POS_SIGNS: tuple[tuple[float, float], ...] = ((-1, -1), (1, -1), (-1, 1), (1, 1))
"""(sign x, sign y) of motors 1..4 in body FLU (rear-right, front-right, rear-left, front-left)."""
MOTOR_SPIN_YAW: tuple[float, ...] = (1.0, -1.0, -1.0, 1.0)
"""Sign of each motor's drag torque on the body about body z (+1 = clockwise prop)."""


@dataclass(frozen=True)
class RatePidConfig:
    """Rate-loop gains in SI: output is a fraction of the motor range per axis.

    ``kp`` per rad/s of rate error, ``ki`` per rad of integrated error,
    ``kd`` per rad/s^2 (derivative on the gyro). Betaflight's P/I/D numbers map
    to these by ``P * 0.032029 * 180/pi / 1000``, ``I * 0.244381 * 180/pi / 1000``
    and ``D * 0.000529 * 180/pi / 1000``.
    """

    kp: Vec3 = rng([0.0826, 0.0863, 0.0826], 0.0, 10.0)
    ki: Vec3 = rng([1.12, 1.18, 1.12], 0.0, 100.0)
    kd: Vec3 = rng([0.00121, 0.00139, 0.0], 0.0, 1.0)
    iterm_limit: float = rng(0.4, 0.0, 1.0)
    pid_sum_limit: Vec3 = rng([0.5, 0.5, 0.4], 0.0, 1.0)
    airmode: bool = True
    airmode_latch_throttle: float = rng(0.25, 0.0, 1.0)
    """Airmode becomes active once the mixer throttle passes this (and stays on while armed)."""


@dataclass(frozen=True)
class GripperGeometry:
    """Two-finger parallel gripper hanging under the body; fingers close along body y."""

    max_opening_m: float = rng(0.12, 0.01, 0.5)
    finger_length_m: float = rng(0.10, 0.01, 0.5)
    """Vertical length of each finger (m)."""
    finger_width_m: float = rng(0.03, 0.002, 0.2)
    """Finger extent along body x (m)."""
    finger_thickness_m: float = rng(0.006, 0.001, 0.05)
    mount_offset_m: float = rng(0.035, 0.0, 0.5)
    """Distance from the body origin down to the top of the fingers (m)."""
    finger_mass_kg: float = rng(0.005, 0.0005, 0.2)
    close_time_s: float = rng(0.1, 0.01, 5.0)
    """Full open -> closed travel time of the servo (s)."""
    grip_force_n: float = rng(8.0, 0.1, 200.0)
    """Maximum force each finger's drive applies (N)."""
    friction: float = rng(1.0, 0.0, 5.0)


@dataclass(frozen=True)
class Airframe:
    """The Swooper quadrotor as the twin flies it (body FLU, SI)."""

    mass_kg: float = rng(0.598, 0.01, 20.0)
    """Take-off mass including the gripper (kg)."""
    thrust_to_weight: float = rng(2.8, 1.1, 20.0)
    prop_diameter_in: float = rng(3.5, 1.0, 30.0)
    arm_length_m: float = rng(0.075, 0.01, 2.0)
    """Body centre to each motor axis (m)."""
    inertia_kgm2: Vec3 = rng([7.0e-4, 9.0e-4, 1.2e-3], 1e-7, 10.0)
    torque_per_thrust_m: float = rng(0.015, 0.0, 0.2)
    """Rotor drag torque per newton of thrust (m): yaw torque constant / thrust constant."""
    max_motor_rpm: float = rng(30000.0, 1000.0, 200000.0)
    """Rotor speed at full output; only used to express the thrust constant k_f."""
    thrust_curve_quadratic: float = rng(0.0, 0.0, 1.0)
    """Thrust = T_max * ((1 - q) u + q u^2) for motor output u in [0, 1]."""
    motor_time_constant_s: float = rng(0.035, 0.001, 0.5)
    motor_idle: float = rng(0.055, 0.0, 0.3)
    """Betaflight motor_idle: armed minimum motor output (fraction)."""
    drag_n_per_mps: Vec3 = rng([0.15, 0.15, 0.06], 0.0, 10.0)
    """Linear drag per body axis, F_body = -drag * v_body (N per m/s)."""
    body_size_m: Vec3 = rng([0.12, 0.08, 0.04], 0.005, 2.0)
    skid_depth_m: float = rng(0.15, 0.0, 1.0)
    """Landing skids reach this far below the body origin (m)."""
    skid_spacing_m: float = rng(0.15, 0.01, 2.0)
    """Distance between the two skids along body y (m)."""
    battery_cells: int = rng(4, 1, 14)
    pid: RatePidConfig = field(default_factory=RatePidConfig)
    gripper: GripperGeometry = field(default_factory=GripperGeometry)
    source: str = field(default="", metadata={"internal": True})

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY

    @property
    def max_thrust_per_motor_n(self) -> float:
        """Static thrust of one motor at full output (N)."""
        return self.thrust_to_weight * self.weight_n / 4.0

    @property
    def thrust_constant(self) -> float:
        """k_f in N/(rad/s)^2 implied by max thrust and max rotor speed."""
        w = self.max_motor_rpm * 2.0 * math.pi / 60.0
        return self.max_thrust_per_motor_n / (w * w)

    @property
    def motor_offset_m(self) -> float:
        """x and y distance of each motor from the body centre (QUADX: arm / sqrt 2)."""
        return self.arm_length_m / math.sqrt(2.0)

    def thrust_fraction(self, u: float) -> float:
        """Thrust as a fraction of full thrust for motor output ``u`` in [0, 1]."""
        q = self.thrust_curve_quadratic
        return (1.0 - q) * u + q * u * u

    def motor_output_for_fraction(self, f: float) -> float:
        """Inverse of :meth:`thrust_fraction` for ``f`` in [0, 1]."""
        q = self.thrust_curve_quadratic
        if q < 1e-12:
            return f
        return (-(1.0 - q) + math.sqrt((1.0 - q) ** 2 + 4.0 * q * f)) / (2.0 * q)

    def hover_throttle(self, mass_kg: float | None = None, thrust_gain: float = 1.0) -> float:
        """Mixer throttle in [0, 1] (after idle mapping) that makes total thrust = weight."""
        m = self.mass_kg if mass_kg is None else mass_kg
        f = m * GRAVITY / (4.0 * self.max_thrust_per_motor_n * thrust_gain)
        if not 0.0 < f <= 1.0:
            raise ValueError(f"no hover throttle: needs {f:.2f} of full thrust")
        u = self.motor_output_for_fraction(f)
        return max(0.0, (u - self.motor_idle) / (1.0 - self.motor_idle))


def _cross_check(a: Airframe, file: str) -> None:
    g = a.gripper
    if a.skid_depth_m < g.mount_offset_m + g.finger_length_m:
        raise ConfigError(
            file, "skid_depth_m", "must reach below the finger tips (mount_offset + finger_length)"
        )
    if a.skid_spacing_m / 2.0 <= g.max_opening_m / 2.0 + g.finger_thickness_m:
        raise ConfigError(file, "skid_spacing_m", "skids must sit outside the open fingers")
    if 2.0 * g.finger_mass_kg >= a.mass_kg:
        raise ConfigError(file, "gripper.finger_mass_kg", "fingers heavier than the airframe")


def load_airframe(path: str | Path) -> Airframe:
    """Load and validate an airframe file."""
    path = Path(path)
    raw = read_yaml(path, path.name)
    af = convert(raw, Airframe, path.name, "")
    _cross_check(af, path.name)
    return Airframe(**{**af.__dict__, "source": str(path.resolve())})
