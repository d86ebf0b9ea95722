"""Typed configuration loaded from YAML, validated with file and key path.

A config file is a mapping whose keys are the fields of :class:`Config`. It may
name a ``base:`` file (relative to itself) whose values it overrides, key by
key. Every error is a :class:`ConfigError` naming the file, the key path and
what was expected, e.g.::

    hil.yaml: safety.geofence.max[2]: expected a number, got 'high'

Unknown keys are errors: a typo must never fall back silently to a default.
The CLI turns a :class:`ConfigError` into exit code 2 before anything starts.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import yaml

from swooper_rt.betaflight.channels import PWM_RANGE_MAX_US, RC_VALID_MIN_US
from swooper_rt.drivers.registry import PARTS, kinds
from swooper_rt.files import FileRefused, read_text
from swooper_rt.yamlfile import MAX_YAML_BYTES, YamlRefused, load_yaml

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


class ConfigError(ValueError):
    """A configuration problem, located by file and key path."""

    def __init__(self, file: str, key: str, message: str) -> None:
        self.file = file
        self.key = key
        self.message = message
        where = f"{file}: {key}: " if key else f"{file}: "
        super().__init__(where + message)


def rng(default: Any, lo: float | None = None, hi: float | None = None, **kw: Any) -> Any:
    """A dataclass field with an inclusive numeric range checked on load."""
    if isinstance(default, list):
        default = tuple(default)
    return field(default=default, metadata={"lo": lo, "hi": hi, **kw})


Vec3 = tuple[float, float, float]

# --------------------------------------------------------------------------- schema


@dataclass(frozen=True)
class ControlConfig:
    rate_hz: float = rng(30.0, 1.0, 500.0)
    overrun_fraction: float = rng(0.5, 0.05, 10.0)
    """A tick whose compute exceeds this fraction of the period counts as an overrun."""
    controller: Literal["policy", "classical"] = "classical"
    policy_file: str = "bundled"
    """``bundled`` (the policy shipped in the package) or a path relative to this file."""


@dataclass(frozen=True)
class MocapDriverConfig:
    kind: str = "zmq"
    """The driver (``drivers/registry.py``): ``zmq`` (the mocap relay), ``plant`` (HIL)."""
    endpoint: str = "tcp://127.0.0.1:5560"
    drone_body: str = "drone"
    object_body: str = "object"
    latency_s: float = rng(0.005, 0.0, 0.5)
    """Transport latency subtracted from the receive time to date a pose."""
    rcvhwm: int = rng(100, 1, 100000)
    rate_window_s: float = rng(1.0, 0.05, 60.0)
    """Sliding window of the per-body receive-rate statistics."""


@dataclass(frozen=True)
class FcDriverConfig:
    kind: str = "msp"
    """The driver (``drivers/registry.py``): ``msp`` (Betaflight over MSP), ``plant`` (HIL)."""
    port: str = "/dev/serial0"
    """Serial device path or ``socket://host:port`` (Betaflight SITL: socket://127.0.0.1:5761)."""
    baudrate: int = rng(115200, 9600, 2000000)
    receiver: Literal["msp", "msp_override"] = "msp"
    rc_rate_hz: float = rng(50.0, 25.0, 100.0)
    imu_rate_hz: float = rng(100.0, 10.0, 1000.0)
    attitude_rate_hz: float = rng(10.0, 0.0, 100.0)
    analog_rate_hz: float = rng(2.0, 0.0, 50.0)
    status_rate_hz: float = rng(5.0, 0.0, 50.0)
    request_timeout_s: float = rng(0.1, 0.005, 5.0)
    retries: int = rng(3, 0, 20)
    channel_map: str = "AETR"
    """First four RC channels: A(ileron)=roll, E(levator)=pitch, T(hrottle), R(udder)=yaw."""
    n_channels: int = rng(8, 5, 18)
    arm_channel: int = rng(4, 4, 17)
    """0-based channel index of the ARM switch (4 = AUX1)."""
    arm_us: int = rng(1900, 885, 2115)
    disarm_us: int = rng(1000, 885, 2115)
    acc_1g_lsb: float = rng(2048.0, 1.0, 100000.0)
    gyro_lsb_per_dps: float = rng(16.384, 0.1, 1000.0)


@dataclass(frozen=True)
class GripperDriverConfig:
    kind: str = "gpiozero"
    """The driver (``drivers/registry.py``): ``gpiozero`` (the servo), ``plant`` (HIL)."""
    pin: int = rng(18, 0, 53)
    pin_factory: Literal["pigpio", "lgpio", "rpigpio", "native", "mock"] = "pigpio"
    closed_pulse_s: float = rng(0.0010, 0.0005, 0.0025)
    open_pulse_s: float = rng(0.0020, 0.0005, 0.0025)
    frame_s: float = rng(0.020, 0.0025, 0.05)
    close_time_s: float = rng(0.1, 0.0, 5.0)
    """Full open -> closed travel time; the command slew limit."""
    failsafe: Literal["hold", "open", "closed"] = "hold"
    initial_width: float = rng(1.0, -1.0, 1.0)
    """Normalised width commanded when the driver starts (-1 closed, +1 open)."""


@dataclass(frozen=True)
class DriversConfig:
    mocap: MocapDriverConfig = field(default_factory=MocapDriverConfig)
    fc: FcDriverConfig = field(default_factory=FcDriverConfig)
    gripper: GripperDriverConfig = field(default_factory=GripperDriverConfig)


@dataclass(frozen=True)
class RateProfileConfig:
    """The flight controller's rate profile (Betaflight RC_TUNING), per axis roll, pitch, yaw.

    On the drone the link driver reads it from the FC at start and refuses to
    fly when it disagrees with this one; the HIL twin flies this one.
    """

    rates_type: Literal["BETAFLIGHT", "RACEFLIGHT", "KISS", "ACTUAL", "QUICK"] = "ACTUAL"
    rc_rate: Vec3 = rng([7, 7, 7], 0, 255)
    expo: Vec3 = rng([0, 0, 0], 0, 100)
    super_rate: Vec3 = rng([67, 67, 67], 0, 255)
    rate_limit: Vec3 = rng([1998, 1998, 1998], 200, 1998)
    deadband_us: int = rng(0, 0, 32)
    """Betaflight ``deadband`` (roll and pitch), its CLI range 0..32."""
    yaw_deadband_us: int = rng(0, 0, 100)
    """Betaflight ``yaw_deadband``, its CLI range 0..100."""
    yaw_reversed: bool = True
    """Betaflight reverses yaw stick sense by default (stick right = yaw rate negative in FLU)."""
    quick_rates_rc_expo: bool = False
    """Betaflight ``quickrates_rc_expo``: QUICK rates apply expo to the stick."""
    thr_mid: int = rng(50, 0, 100)
    thr_expo: int = rng(0, 0, 100)
    thr_hover: int = rng(50, 0, 100)
    min_check_us: int = rng(1050, 750, 2250)
    """Betaflight ``min_check`` (CLI range 750..2250; flown only within 886..1999, see
    :mod:`swooper_rt.betaflight.throttle`)."""


@dataclass(frozen=True)
class EstimationConfig:
    mocap_rate_min_hz: float = rng(80.0, 1.0, 1000.0)
    mocap_rate_max_hz: float = rng(250.0, 1.0, 2000.0)
    mocap_timeout_s: float = rng(0.1, 0.005, 5.0)
    object_timeout_s: float = rng(0.5, 0.005, 60.0)
    imu_timeout_s: float = rng(0.1, 0.005, 5.0)
    max_position_jump_m: float = rng(0.25, 0.001, 10.0)
    max_speed_mps: float = rng(8.0, 0.1, 50.0)
    position_noise_m: float = rng(0.002, 1e-5, 1.0)
    initial_velocity_std_mps: float = rng(1.0, 0.001, 50.0)
    """Kalman prior on velocity at (re-)initialisation (1 sigma, m/s)."""
    quaternion_norm_tolerance: float = rng(0.01, 1e-6, 0.5)
    """Mocap quaternions whose norm differs from 1 by more than this are rejected."""
    reinit_after_rejections: int = rng(15, 2, 10000)
    """Consecutive jump/speed rejections of a self-consistent position that re-initialise."""
    rate_window_s: float = rng(1.0, 0.05, 30.0)
    """Sliding window (runtime clock, s) over which the mocap rate is measured."""
    propagate_attitude_with_gyro: bool = True
    """Rotate the last mocap attitude forward with the latest gyro up to the estimate time."""
    aided_accel_noise_mps2: float = rng(0.5, 1e-3, 200.0)
    """Kalman process noise, white acceleration spectral density (m/s^2 / sqrt(Hz)), around
    the prediction driven by the IMU's specific force (rotated to world, minus g):
    accelerometer noise, bias and attitude error. Without a fresh IMU sample the prediction
    is constant velocity with the same noise."""
    max_gyro_radps: float = rng(40.0, 1.0, 200.0)
    """IMU samples with a gyro axis beyond this magnitude are rejected (rad/s)."""
    max_accel_mps2: float = rng(320.0, 10.0, 2000.0)
    """IMU samples with a specific-force axis beyond this magnitude are rejected (m/s^2)."""
    late_pose_s: float = rng(0.002, 0.0, 1.0)
    """A drone pose that arrives more than this later than the fastest recent ones (its
    receive time minus its source time, against their running minimum) is dated by its
    source time plus that minimum instead of by arrival. After a stall of the process or a
    Wi-Fi hiccup the queued poses arrive within a millisecond; dated by arrival, poses a few
    cm apart would be fused microseconds apart: tens of m/s of velocity."""
    rotor_drag_per_s: float = rng(0.25, 0.0, 5.0)
    """Rotor drag over mass on body x/y (1/s; the Swooper airframe: 0.15 N s/m / 0.598 kg):
    the inertial tracker's drag velocity through a mocap loss until flight has taught it the
    drag (estimation/drag.py); 0: none until learned."""
    clock_offset_drift: float = rng(0.001, 0.0, 0.1)
    """How fast (s per s of source time) that running minimum may rise: room for the drift
    between the mocap clock and the runtime's (ppm), far too slow to absorb a backlog."""


@dataclass(frozen=True)
class MissionConfig:
    hover_height_m: float = rng(1.0, 0.2, 5.0)
    takeoff_speed_mps: float = rng(0.5, 0.05, 3.0)
    land_speed_mps: float = rng(0.4, 0.05, 3.0)
    travel_speed_mps: float = rng(0.6, 0.1, 3.0)
    """Level travel speed of return flights (to the landing point)."""
    hover_settle_s: float = rng(1.5, 0.0, 30.0)
    fc_arm_timeout_s: float = rng(2.0, 0.1, 30.0)
    """Give up (DISARMED) when the FC has not reported armed this long after arming."""
    hover_timeout_s: float = rng(10.0, 1.0, 600.0)
    """Autopilot (HIL): land when no grasp could start this long after reaching hover."""
    activation_max_pos_err_m: float = rng(0.15, 0.01, 2.0)
    activation_max_speed_mps: float = rng(0.2, 0.01, 2.0)
    grasp_offset_m: Vec3 = rng([0.0, 0.0, 0.16], -1.0, 1.0)
    """Body origin relative to the object centre at the grasp point (world, m)."""
    d_dist_m: float = rng(0.1, 0.005, 1.0)
    d_yaw_deg: float = rng(15.0, 0.5, 180.0)
    d_obj_m: float = rng(0.25, 0.01, 2.0)
    terminal_offset_m: Vec3 = rng([0.8, 0.0, 0.3], -20.0, 20.0)
    """Terminal point relative to the object's initial position (world, m)."""
    terminal_yaw_deg: float = rng(0.0, -180.0, 180.0)
    terminal_hold_s: float = rng(1.0, 0.0, 30.0)
    approach_timeout_s: float = rng(8.0, 0.5, 120.0)
    grasp_timeout_s: float = rng(2.0, 0.1, 60.0)
    """Abort when no grasp is detected this long after the approach is done."""
    object_tilt_abort_deg: float = rng(45.0, 1.0, 180.0)
    """Abort the approach when the tracked object tilts beyond this (knocked over)."""
    lift_timeout_s: float = rng(10.0, 0.5, 120.0)
    grasp_detection: Literal["tracked", "timed"] = "tracked"
    grasp_max_offset_m: float = rng(0.05, 0.001, 0.5)
    """Tracked detection: object within this distance of the grasp point in the gripper frame."""
    grasp_closed_width: float = rng(-0.2, -1.0, 1.0)
    """Tracked detection: gripper at or below this normalised width."""
    grasp_confirm_s: float = rng(0.15, 0.0, 5.0)
    grasp_hold_tolerance_m: float = rng(0.015, 0.001, 0.2)
    """Tracked detection: the object must stay this still relative to the gripper (held,
    not pushed) for ``grasp_confirm_s``."""
    grasp_lost_s: float = rng(0.5, 0.05, 10.0)
    """LIFT: abort when the tracked object is farther than ``d_obj_m`` this long."""
    timed_grasp_s: float = rng(0.3, 0.0, 10.0)
    """Timed fallback: grasp assumed this long after closing at the grasp point."""
    land_touchdown_height_m: float = rng(0.05, 0.0, 1.0)
    ground_height_m: float = rng(0.0, -10.0, 10.0)
    max_reach_m: float = rng(3.0, 0.1, 50.0)
    """Longest horizontal leg of a grasp (hover -> grasp point, grasp point -> terminal, m);
    a farther target is refused (swooper_rt/geometry.py)."""


@dataclass(frozen=True)
class GeofenceConfig:
    min: Vec3 = rng([-3.0, -3.0, -0.1], -1000, 1000)
    max: Vec3 = rng([3.0, 3.0, 3.0], -1000, 1000)


@dataclass(frozen=True)
class SafetyConfig:
    geofence: GeofenceConfig = field(default_factory=GeofenceConfig)
    max_tilt_deg: float = rng(60.0, 5.0, 89.0)
    max_speed_mps: float = rng(4.0, 0.1, 30.0)
    arm_max_tilt_deg: float = rng(10.0, 0.5, 45.0)
    arm_max_speed_mps: float = rng(0.1, 0.01, 2.0)
    min_battery_v: float = rng(0.0, 0.0, 60.0)
    """0 disables the battery precondition."""
    escalate_score: float = rng(3.0, 0.5, 100.0)
    """Score at which the supervisor escalates one rung."""
    score_decay_per_s: float = rng(1.0, 0.0, 100.0)
    mocap_lost_s: float = rng(0.3, 0.01, 10.0)
    """Mocap silent this long in flight -> blind level descent."""
    blind_descent_mps: float = rng(0.3, 0.05, 2.0)
    blind_descent_max_s: float = rng(15.0, 0.5, 120.0)
    blind_clearance_m: float = rng(0.75, 0.0, 5.0)
    """The blind descent sinks no nearer than this, horizontally, to where the object stood
    (m): the table is under it. Half the table's diagonal (0.28 for 0.4 m), the drone's half
    span with props (0.17) and the dead-reckoning drift of a descent (0.3)."""
    overrun_burst: int = rng(5, 1, 1000)
    """Overruns within one second that count as a fault."""
    stop_land_timeout_s: float = rng(30.0, 1.0, 600.0)
    """A stop (SIGTERM, SIGINT) in the air lands first; still flying this long after the
    request (runtime clock, s), the daemon stops and the FC's failsafe takes over. The
    systemd unit's ``TimeoutStopSec`` must exceed it plus the shutdown. The longest landing
    in the default 6 x 6 x 2.5 m geofence: climb to hover height (~2 s), fly the 8.5 m
    diagonal home at 0.6 m/s (14 s), descend 2.5 m at 0.4 m/s (6 s): 22 s."""


@dataclass(frozen=True)
class OteConfig:
    hover_throttle: float = rng(0.30, 0.02, 0.95)
    """Initial mixer throttle (0..1) that holds hover; k0 = g / hover_throttle."""
    delay_s: float = rng(0.04, 0.0, 0.5)
    """Command-to-acceleration delay used to pair commands with measurements."""
    gain_min_frac: float = rng(0.6, 0.1, 1.0)
    gain_max_frac: float = rng(1.6, 1.0, 10.0)
    """Bounds of the estimated gain as fractions of the initial gain."""
    outlier_mps2: float = rng(4.0, 0.1, 100.0)
    min_throttle_update: float = rng(0.1, 0.0, 1.0)
    forgetting_time_s: float = rng(1.0, 0.01, 60.0)
    """The estimator's memory as a time constant T (s): rho = exp(-dt / T) per update."""
    thrust_curve_quadratic: float = rng(0.0, 0.0, 1.0)
    """Model a = k * ((1-q) m + q m^2), m = idle + (1-idle) u; q = 0 affine, q = 1 thrust ~ m^2."""
    motor_idle: float = rng(0.055, 0.0, 0.5)
    """Betaflight ``motor_idle`` as a fraction (motor output at zero mixer throttle)."""
    accel_noise_mps2: float = rng(1.0, 0.01, 50.0)
    """Standard deviation of the body-z specific force measurement (vibration included)."""
    initial_gain_std_frac: float = rng(0.1, 0.001, 10.0)
    """Prior standard deviation of the gain as a fraction of the initial gain."""
    recovery_s: float = rng(0.5, 0.0, 10.0)
    """Outliers of one sign for this long mean the model changed: reopen the estimate (0: never)."""
    min_valid_updates: int = rng(30, 1, 100000)
    """Accepted updates needed before the estimate is reported valid."""
    max_command_age_s: float = rng(0.25, 0.01, 5.0)
    """A measurement whose paired command is older than this is not used."""


@dataclass(frozen=True)
class FallbackConfig:
    kp_pos: Vec3 = rng([4.0, 4.0, 6.0], 0.0, 100.0)
    kd_vel: Vec3 = rng([3.0, 3.0, 4.0], 0.0, 100.0)
    ki_pos_z: float = rng(1.0, 0.0, 50.0)
    kp_att: float = rng(8.0, 0.0, 100.0)
    kp_yaw: float = rng(3.0, 0.0, 100.0)
    max_tilt_deg: float = rng(35.0, 1.0, 80.0)
    max_rate: Vec3 = rng([6.0, 6.0, 3.0], 0.1, 35.0)
    max_accel_mps2: float = rng(8.0, 0.5, 50.0)
    max_thrust_mps2: float = rng(25.0, 1.0, 100.0)


@dataclass(frozen=True)
class TelemetryConfig:
    rerun: Literal["off", "spawn", "connect", "save"] = "off"
    rerun_url: str = "rerun+http://127.0.0.1:9876/proxy"
    rerun_file: str = ""
    queue_size: int = rng(256, 1, 100000)
    log_dir: str = ""
    """Flight recorder directory (empty: no recording)."""
    log_queue_size: int = rng(4096, 1, 1000000)
    """Flight recorder queue (ticks); beyond it ticks are dropped and counted."""
    log_flush_s: float = rng(0.5, 0.05, 1.0)
    """Flight recorder chunk period (wall s): at most this much is lost on a hard kill."""
    object_size_m: Vec3 = rng([0.06, 0.06, 0.12], 0.0, 5.0)
    """Rerun scene: the object's box (m)."""
    table_footprint_m: tuple[float, float] = rng([0.4, 0.4], 0.0, 10.0)
    """Rerun scene: the table (x, y size, m) reaching from the ground to the object's first pose."""
    gripper_span_m: float = rng(0.12, 0.0, 1.0)
    """Rerun scene: finger separation at full opening (m)."""
    gripper_offset_m: Vec3 = rng([0.0, 0.0, -0.1], -1.0, 1.0)
    """Rerun scene: gripper centre in the body frame (m, FLU)."""


@dataclass(frozen=True)
class RealtimeConfig:
    """Host requests while the loop runs on a wall clock (swooper_rt/realtime.py)."""

    cpu_latency_us: int | None = rng(None, 0, 100000)
    """Keep the CPUs' wake-up latency at or below this (us; PM QoS, /dev/cpu_dma_latency),
    so the tick after the loop's sleep does not start in a deep idle state; None: leave
    the idle states alone. Refused (and reported) without write access to the device."""
    lock_memory: bool = False
    """``mlockall``: no page of the daemon is swapped out (needs root or
    ``LimitMEMLOCK=infinity``)."""


@dataclass(frozen=True)
class GroundConfig:
    enabled: bool = False
    command_bind: str = "tcp://127.0.0.1:5570"
    status_bind: str = "tcp://127.0.0.1:5571"
    status_rate_hz: float = rng(10.0, 0.1, 100.0)
    server_secret_key: str = ""
    """Path (relative to this file) of the drone's CURVE secret key file; empty: no CURVE."""
    authorized_keys: list[str] = field(default_factory=list)
    """Ground-station CURVE public keys (z85) or key-file paths allowed to command."""


@dataclass(frozen=True)
class HilConfig:
    airframe: str = "airframe/swooper.yaml"
    """Airframe file of the twin, relative to this file."""
    physics_hz: float = rng(240.0, 60.0, 2000.0)
    mocap_rate_hz: float = rng(150.0, 10.0, 1000.0)
    mocap_noise_m: float = rng(0.001, 0.0, 0.1)
    mocap_latency_s: float = rng(0.005, 0.0, 0.5)
    imu_gyro_noise: float = rng(0.01, 0.0, 1.0)
    imu_accel_noise: float = rng(0.1, 0.0, 10.0)
    command_latency_s: float = rng(0.01, 0.0, 0.5)
    battery_sag_per_min: float = rng(0.02, 0.0, 0.5)
    """Fractional thrust-gain loss per minute of flight."""
    max_mission_s: float = rng(60.0, 1.0, 3600.0)
    imu_gyro_bias: float = rng(0.005, 0.0, 1.0)
    """Standard deviation of the per-run constant gyro bias (rad/s)."""
    imu_accel_bias: float = rng(0.05, 0.0, 10.0)
    """Standard deviation of the per-run constant accelerometer bias (m/s^2)."""
    mocap_rot_noise_rad: float = rng(0.002, 0.0, 0.5)
    """Mocap orientation noise, standard deviation per axis (rad)."""
    crash_speed_mps: float = rng(1.0, 0.1, 20.0)
    """Ground contact or geofence exit above this speed is a crash event."""
    knocked_over_deg: float = rng(45.0, 1.0, 90.0)
    """An unheld object tilted beyond this counts as knocked over."""
    serial_update_rate_hz: float = rng(100.0, 100.0, 2000.0)
    """Wire-level HIL: the simulated FC's serial task rate (one MSP command per run)."""
    wire_ready_timeout_s: float = rng(60.0, 1.0, 600.0)
    """Wire-level HIL and SITL: how long to wait for the twin process / firmware to come up."""


@dataclass(frozen=True)
class Config:
    control: ControlConfig = field(default_factory=ControlConfig)
    drivers: DriversConfig = field(default_factory=DriversConfig)
    rates: RateProfileConfig = field(default_factory=RateProfileConfig)
    estimation: EstimationConfig = field(default_factory=EstimationConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    ote: OteConfig = field(default_factory=OteConfig)
    fallback: FallbackConfig = field(default_factory=FallbackConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    hil: HilConfig = field(default_factory=HilConfig)
    source: str = field(default="", metadata={"internal": True})
    """Path of the file this config was loaded from (set by the loader)."""
    search_dirs: tuple[str, ...] = field(default=(), metadata={"internal": True})
    """Folders of the file and its ``base`` chain, nearest first (set by the loader)."""

    def resolve(self, relative: str) -> Path:
        """A path named in the config: absolute, or relative to the folder of the config
        file (or of one of its base files) where it exists, nearest first."""
        p = Path(relative).expanduser()
        if p.is_absolute() or not self.source:
            return p
        dirs = self.search_dirs or (str(Path(self.source).parent),)
        for d in dirs:
            if (Path(d) / p).exists():
                return Path(d) / p
        return Path(dirs[0]) / p


# --------------------------------------------------------------------------- loading


def _describe(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return repr(value)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def convert(value: Any, tp: Any, file: str, path: str, meta: dict | None = None) -> Any:
    """Check ``value`` against the type ``tp`` and build it; raise ConfigError on mismatch."""
    meta = meta or {}
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build_dataclass(tp, value, file, path)
    if origin is Literal:
        options = get_args(tp)
        if value not in options:
            opts = ", ".join(repr(o) for o in options)
            raise ConfigError(file, path, f"expected one of {opts}, got {_describe(value)}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return convert(value, inner[0], file, path, meta)
    if origin is tuple and get_args(tp)[-1:] == (Ellipsis,):
        (arg, _) = get_args(tp)
        if not isinstance(value, list | tuple) or not value:
            raise ConfigError(file, path, f"expected a non-empty list, got {_describe(value)}")
        return tuple(convert(v, arg, file, f"{path}[{i}]", meta) for i, v in enumerate(value))
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(
                file, path, f"expected a list of {len(args)} numbers, got {_describe(value)}"
            )
        if len(value) != len(args):
            raise ConfigError(
                file, path, f"expected a list of {len(args)} values, got {len(value)}"
            )
        return tuple(
            convert(v, a, file, f"{path}[{i}]", meta)
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if origin is list:
        (arg,) = get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(file, path, f"expected a list, got {_describe(value)}")
        return [convert(v, arg, file, f"{path}[{i}]", meta) for i, v in enumerate(value)]
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, path, f"expected true or false, got {_describe(value)}")
        return value
    if tp is int:
        if isinstance(value, float) and value.is_integer() and abs(value) < 2**53:
            value = int(value)  # 1e6 written for 1000000
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, path, f"expected an integer, got {_describe(value)}")
        _check_range(value, meta, file, path)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(file, path, f"expected a number, got {_describe(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise ConfigError(file, path, f"number out of range: {str(value)[:30]}...") from None
        if not math.isfinite(value):
            raise ConfigError(file, path, f"expected a finite number, got {value}")
        _check_range(value, meta, file, path)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(file, path, f"expected a string, got {_describe(value)}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {path}")  # schema bug, not user error


def _check_range(value: float, meta: dict, file: str, path: str) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(file, path, f"expected a value in [{lo}, {hi}], got {value}")


def _build_dataclass(cls: Any, value: Any, file: str, path: str) -> Any:
    if not isinstance(value, dict):
        raise ConfigError(
            file, path or "(top level)", f"expected a mapping, got {_describe(value)}"
        )
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}
    kwargs = {}
    for key, item in value.items():
        if not isinstance(key, str):
            raise ConfigError(file, _join(path, str(key)), "keys must be strings")
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(file, _join(path, key), f"unknown key (known keys: {known})")
        kwargs[key] = convert(item, hints[key], file, _join(path, key), dict(fields[key].metadata))
    return cls(**kwargs)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def read_yaml(path: Path, display: str) -> dict:
    """The top-level mapping of a YAML file, read bounded and strictly (swooper_rt/yamlfile.py:
    size, nesting, repeated keys, YAML 1.2 numbers)."""
    try:
        text = read_text(path, MAX_YAML_BYTES, "config")
    except FileRefused as exc:
        raise ConfigError(display, "", str(exc).split(": ", 1)[-1]) from None
    try:
        raw = load_yaml(text)
    except YamlRefused as exc:
        raise ConfigError(display, exc.key, str(exc)) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(display, "", f"invalid YAML{where}: {problem}") from None
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(display, "(top level)", f"expected a mapping, got {_describe(raw)}")
    return raw


def _load_raw(path: Path, seen: tuple[Path, ...] = ()) -> tuple[dict, tuple[str, ...]]:
    """The merged raw mapping of ``path`` and its base chain, and the chain's folders."""
    display = path.name
    if path.resolve() in seen:
        raise ConfigError(display, "base", "circular base files")
    raw = read_yaml(path, display)
    base_name = raw.pop("base", None)
    convert(raw, Config, display, "")  # validate this file on its own
    _check_kinds(raw, display)
    here = (str(path.resolve().parent),)
    if base_name is None:
        return raw, here
    if not isinstance(base_name, str):
        raise ConfigError(display, "base", f"expected a file name, got {_describe(base_name)}")
    base, dirs = _load_raw(path.parent / base_name, (*seen, path.resolve()))
    return _merge(base, raw), here + tuple(d for d in dirs if d not in here)


def _check_kinds(raw: dict, file: str) -> None:
    """Every ``drivers.<part>.kind`` a file sets names a kind the registry has."""
    drivers = raw.get("drivers") or {}
    for part in PARTS:
        kind = (drivers.get(part) or {}).get("kind")
        if kind is not None and kind not in kinds(part):
            known = ", ".join(kinds(part))
            raise ConfigError(
                file, f"drivers.{part}.kind", f"unknown kind {kind!r} (kinds: {known})"
            )


def _cross_check(cfg: Config, file: str) -> None:
    g = cfg.safety.geofence
    for i in range(3):
        if g.min[i] >= g.max[i]:
            raise ConfigError(
                file, f"safety.geofence.min[{i}]", f"must be below geofence.max[{i}] ({g.max[i]})"
            )
    e = cfg.estimation
    if e.mocap_rate_min_hz >= e.mocap_rate_max_hz:
        raise ConfigError(file, "estimation.mocap_rate_min_hz", "must be below mocap_rate_max_hz")
    fc = cfg.drivers.fc
    if sorted(fc.channel_map) != sorted("AETR"):
        raise ConfigError(
            file,
            "drivers.fc.channel_map",
            f"expected a permutation of 'AETR', got {fc.channel_map!r}",
        )
    if fc.arm_channel >= fc.n_channels:
        raise ConfigError(
            file, "drivers.fc.arm_channel", f"must be below n_channels ({fc.n_channels})"
        )
    from swooper_rt.betaflight.rates import profile_problems

    for key, message in profile_problems(cfg.rates):
        raise ConfigError(file, key, message)
    min_check = cfg.rates.min_check_us
    if min_check <= RC_VALID_MIN_US:
        raise ConfigError(
            file,
            "rates.min_check_us",
            f"{min_check}: Betaflight takes it, but no valid channel value (885..2115 us) is"
            " below it, so the FC never sees throttle low and never arms (use 886 or more)",
        )
    if min_check >= PWM_RANGE_MAX_US:
        raise ConfigError(
            file,
            "rates.min_check_us",
            f"{min_check}: Betaflight takes it, but its throttle then never leaves 0"
            " (use 1999 or less)",
        )
    if fc.rc_rate_hz < cfg.control.rate_hz:
        raise ConfigError(
            file,
            "drivers.fc.rc_rate_hz",
            f"must be at least control.rate_hz ({cfg.control.rate_hz})",
        )
    from swooper_rt.geometry import config_problems

    problems = config_problems(cfg)
    if problems:
        key, message = problems[0]
        raise ConfigError(file, key, message)


def load_config(path: str | Path) -> Config:
    """Load and validate a config file (and its ``base`` chain)."""
    path = Path(path)
    raw, dirs = _load_raw(path)
    cfg = convert(raw, Config, path.name, "")
    _cross_check(cfg, path.name)
    return dataclasses.replace(cfg, source=str(path.resolve()), search_dirs=dirs)


def find_config(name_or_path: str) -> Path:
    """A config given by path, or by name in the shipped ``config/`` folder."""
    p = Path(name_or_path)
    if p.exists():
        return p
    for candidate in (CONFIG_DIR / name_or_path, CONFIG_DIR / f"{name_or_path}.yaml"):
        if candidate.exists():
            return candidate
    return p


def default_config_path(hil: bool = False) -> Path:
    return CONFIG_DIR / ("hil.yaml" if hil else "drone.yaml")
