"""The HIL twin facade: pybullet world + simulated Betaflight + sensors + events, one object.

``Twin(cfg, scenario, seed)`` builds the scene of a scenario (drone disarmed
on the ground under the hover pose, object on its table), and
:meth:`Twin.step_to` advances the physics on its fixed grid (``1 /
hil.physics_hz``) up to a simulated time. Inputs are RC frames
(:meth:`push_rc`, µs in FC channel order) and the gripper target
(:meth:`set_gripper_target`, normalised width). Outputs are the truth
(:meth:`truth`), sensor samples (:meth:`mocap_sample`, :meth:`imu_sample`)
and the contact events (:attr:`events`). It is a
:class:`~swooper_rt.drivers.plant.Plant`: the ``plant`` drivers
(:mod:`swooper_rt.drivers.plant`) sit on top of these.

Per physics step the twin queries pybullet only for the drone's and the
object's state; contact points are read only while the drone is near the
ground, the table or the object.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swooper_rt.config import CONFIG_DIR, Config
from swooper_rt.frames import GRAVITY
from swooper_rt.hil.airframe import Airframe, load_airframe
from swooper_rt.hil.events import Event, EventMonitor, finger_touches
from swooper_rt.hil.objects import RELEASE_MARGIN_M
from swooper_rt.hil.scenario import Scenario
from swooper_rt.hil.sensors import ImuModel, MocapModel
from swooper_rt.hil.simfc import SimFc, betaflight_rc_decoding
from swooper_rt.hil.world import World
from swooper_rt.rotations import quat_to_euler_zyx
from swooper_rt.samples import FcStatus

TWIN_API_VERSION = "1.47"
TWIN_FIRMWARE = "4.6.0"
"""What the twin's simulated FC says it is (the SITL the project is measured against)."""
HISTORY_S = 1.0
"""How far back :meth:`Twin.pose_at` can look (s)."""
NEAR_MARGIN_M = 0.15


@dataclass(frozen=True, slots=True)
class Truth:
    """The twin's true state at time ``t`` (world z up, body FLU, SI)."""

    t: float
    position: np.ndarray  # (3,) m
    quaternion: np.ndarray  # (4,) w, x, y, z, body -> world
    velocity: np.ndarray  # (3,) m/s, world
    omega: np.ndarray  # (3,) rad/s, body
    object_position: np.ndarray  # (3,) m
    object_quaternion: np.ndarray  # (4,) w, x, y, z
    gripper_width: float  # normalised, -1 closed, +1 open
    gripper_opening_m: float
    object_attached: bool
    armed: bool


def rotmat_xyzw(q: Sequence[float]) -> tuple[float, ...]:
    """Row-major body -> world rotation matrix of a pybullet (x, y, z, w) quaternion."""
    x, y, z, w = q
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def to_body(r: tuple[float, ...], v: Sequence[float]) -> tuple[float, float, float]:
    """R^T v: a world vector in body coordinates."""
    return (
        r[0] * v[0] + r[3] * v[1] + r[6] * v[2],
        r[1] * v[0] + r[4] * v[1] + r[7] * v[2],
        r[2] * v[0] + r[5] * v[1] + r[8] * v[2],
    )


def wxyz(q_xyzw: Sequence[float]) -> np.ndarray:
    return np.array([q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]])


def resolve_airframe_path(cfg: Config) -> Path:
    """The airframe file named by ``hil.airframe``, relative to the config file or config/."""
    p = cfg.resolve(cfg.hil.airframe)
    return p if p.is_file() or p.is_absolute() else CONFIG_DIR / cfg.hil.airframe


class Twin:
    """Simulated Swooper, gripper, object and table for one run (deterministic per seed)."""

    def __init__(
        self,
        cfg: Config,
        scenario: Scenario,
        seed: int,
        gui: bool = False,
        *,
        start_time: float = 0.0,
    ) -> None:
        """``start_time`` is the runtime clock's time at the twin's t = 0 (a WallClock's
        ``now()`` in realtime mode); every time the twin takes or reports is on that clock."""
        scenario.check(cfg.mission, cfg.safety)
        self.start_time = start_time
        self.cfg = cfg
        self.scenario = scenario
        self.seed = seed
        hil, pert = cfg.hil, scenario.spec.perturbations
        self.airframe: Airframe = load_airframe(resolve_airframe_path(cfg))
        self.dt = 1.0 / hil.physics_hz
        self.layout = scenario.layout(cfg.mission)
        self.mass_kg = self.airframe.mass_kg * pert.mass_factor

        def pick(override: float | None, default: float) -> float:
            return default if override is None else override

        self.fc = SimFc(
            self.airframe,
            betaflight_rc_decoding(cfg.rates, cfg.drivers.fc),
            latency_s=pick(pert.command_latency_s, hil.command_latency_s),
            battery_sag_per_min=pick(pert.battery_sag_per_min, hil.battery_sag_per_min),
            thrust_gain=pert.thrust_gain_factor,
        )
        mocap_rng, imu_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2)
        )
        self.mocap = MocapModel(
            mocap_rng,
            hil.mocap_rate_hz,
            pick(pert.mocap_noise_m, hil.mocap_noise_m),
            hil.mocap_rot_noise_rad,
            pick(pert.mocap_latency_s, hil.mocap_latency_s),
            tuple(pert.mocap_dropouts),
            start_time,
        )
        self.imu = ImuModel(
            imu_rng, hil.imu_gyro_noise, hil.imu_accel_noise, hil.imu_gyro_bias, hil.imu_accel_bias
        )
        self.world = World(  # after the parts that can reject the config: no leaked client
            self.airframe,
            scenario.obj,
            self.layout,
            hil.physics_hz,
            mass_factor=pert.mass_factor,
            gui=gui,
        )
        g = cfg.safety.geofence
        self.table_top_z = self.layout.table_top_z(scenario.obj)
        w = self.world
        self.monitor = EventMonitor(
            ground_id=w.ground,
            table_id=w.table,
            obj_id=w.obj,
            geofence_min=g.min,
            geofence_max=g.max,
            crash_speed_mps=hil.crash_speed_mps,
            knocked_over_deg=hil.knocked_over_deg,
            table_top_z=self.table_top_z,
            rest_height_m=self.airframe.skid_depth_m,
        )
        gr = self.airframe.gripper
        self._servo_rate = 2.0 / gr.close_time_s
        self._max_opening = gr.max_opening_m
        self.gripper_target = cfg.drivers.gripper.initial_width
        self.gripper_width = self.gripper_target
        w.reset_finger_opening(self.opening_m(self.gripper_width))
        self._attach_opening = 0.0
        self._finger_depth = gr.mount_offset_m + gr.finger_length_m
        o = scenario.obj
        self._obj_reach = 0.5 * math.sqrt(sum(s * s for s in o.size_m)) + NEAR_MARGIN_M
        self._tx, self._ty = self.layout.object_position[0], self.layout.object_position[1]
        self._table_reach = 0.5 * max(self.layout.table_size_xy) + self.airframe.arm_length_m
        self._drag = self.airframe.drag_n_per_mps
        self.steps = 0
        self.t = start_time
        self._history: deque[tuple] = deque(maxlen=int(HISTORY_S * hil.physics_hz) + 2)
        self._read_state()
        self._v_prev = self._vel
        self._imu_v, self._imu_t = self._vel, self.physics_time
        self._record()

    def rebase(self, start_time: float) -> None:
        """Move the twin's t = 0 to ``start_time`` on the runtime clock; only before the
        first physics step (realtime: ``twin.rebase(clock.now())`` once the loop runs,
        then ``twin.step_to(clock.now())``)."""
        if self.steps:
            raise RuntimeError("rebase() after the twin has stepped")
        self.start_time = self.t = start_time
        self.mocap.start_time = start_time
        self.fc.rebase(start_time)
        self._history.clear()
        self._record()

    # ------------------------------------------------------------------ inputs

    def push_rc(self, channels_us: Sequence[int], t: float | None = None) -> None:
        """An RC frame (µs, FC channel order) arriving at ``t`` (default: the twin's time)."""
        self.fc.push_rc(self.t if t is None else t, channels_us)

    def set_gripper_target(self, width: float) -> None:
        """Servo target, normalised width (-1 closed, +1 open); the servo slews to it."""
        if math.isfinite(width):
            self.gripper_target = min(1.0, max(-1.0, float(width)))

    def place_drone(self, position: Sequence[float], yaw: float = 0.0) -> None:
        """Teleport the drone to ``position`` (m, world) and ``yaw`` (rad), level and at rest
        (scripted tests, kinematic holds)."""
        q = (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))
        self.world.set_drone_pose((float(position[0]), float(position[1]), float(position[2])), q)
        self._read_state()
        self._v_prev = self._vel
        self._imu_v, self._imu_t = self._vel, self.physics_time

    def opening_m(self, width: float) -> float:
        """Finger opening (m) for a normalised width."""
        return self._max_opening * (width + 1.0) / 2.0

    # ------------------------------------------------------------------ stepping

    @property
    def physics_time(self) -> float:
        """Time of the current physics state on the runtime clock (s)."""
        return self.start_time + self.steps * self.dt

    def step_to(self, t: float) -> None:
        """Advance the physics to the last grid point at or before ``t`` (s)."""
        n = math.floor((t - self.start_time) / self.dt + 1e-9)
        while self.steps < n:
            self._step()
        self.t = max(self.t, t)

    def _read_state(self) -> None:
        pos, orn, vel, omega = self.world.drone_state()
        self._pos, self._orn, self._vel = pos, orn, vel
        r = rotmat_xyzw(orn)
        self._r = r
        self._gyro = to_body(r, omega)
        self._tilt = math.acos(max(-1.0, min(1.0, r[8])))
        self._opos, self._oorn = self.world.object_pose()

    def _record(self) -> None:
        self._history.append((self.physics_time, self._pos, self._orn, self._opos, self._oorn))

    def _step(self) -> None:
        dt, t0 = self.dt, self.physics_time
        self._servo(dt)
        thrusts = self.fc.step(t0, dt, self._gyro, self._tilt)
        vb = to_body(self._r, self._vel)
        d = self._drag
        drag = (-d[0] * vb[0], -d[1] * vb[1], -d[2] * vb[2])
        self._v_prev = self._vel
        self.world.apply_and_step(thrusts, self.fc.yaw_torque(thrusts), drag)
        self.steps += 1
        self._read_state()
        self._record()
        self._monitor(self.physics_time)

    def _servo(self, dt: float) -> None:
        err = self.gripper_target - self.gripper_width
        if err == 0.0:
            return
        step = self._servo_rate * dt
        self.gripper_width = (
            self.gripper_target
            if abs(err) <= step
            else self.gripper_width + math.copysign(step, err)
        )
        self.world.set_finger_opening(self.opening_m(self.gripper_width))
        w = self.world
        if (
            w.object_attached
            and self.opening_m(self.gripper_width) > self._attach_opening + RELEASE_MARGIN_M
        ):
            w.release_object()
            self.monitor.add(
                self.physics_time, "release", position=[round(v, 4) for v in self._opos]
            )

    def _near_something(self) -> bool:
        x, y, z = self._pos
        low = z - self.airframe.skid_depth_m
        if low < NEAR_MARGIN_M:
            return True
        r = self._r
        gx = x - r[2] * self._finger_depth - self._opos[0]
        gy = y - r[5] * self._finger_depth - self._opos[1]
        gz = z - r[8] * self._finger_depth - self._opos[2]
        if gx * gx + gy * gy + gz * gz < self._obj_reach * self._obj_reach:
            return True
        return (
            abs(x - self._tx) < self._table_reach
            and abs(y - self._ty) < self._table_reach
            and low < self.table_top_z + NEAR_MARGIN_M
        )

    def _monitor(self, t: float) -> None:
        m, w = self.monitor, self.world
        vx, vy, vz = self._v_prev
        speed_before = math.sqrt(vx * vx + vy * vy + vz * vz)
        contacts = w.drone_contacts() if self._near_something() else ()
        m.contacts(t, contacts, speed_before)
        if contacts and not w.object_attached and self.gripper_target < self.gripper_width + 1e-9:
            r = self._r
            left, right = finger_touches(contacts, w.obj, (r[1], r[4], r[7]))
            if left and right:
                w.attach_object()
                self._attach_opening = w.finger_opening()
                m.add(
                    t,
                    "grasp",
                    speed_mps=round(speed_before, 4),
                    drone_position=[round(v, 4) for v in self._pos],
                    object_position=[round(v, 4) for v in self._opos],
                    gripper_width=round(self.gripper_width, 4),
                )
        vx, vy, vz = self._vel
        m.state(t, self._pos, math.sqrt(vx * vx + vy * vy + vz * vz))
        qx, qy = self._oorn[0], self._oorn[1]
        m.object_state(t, self._opos[2], 1.0 - 2.0 * (qx * qx + qy * qy), w.object_attached)

    # ------------------------------------------------------------------ outputs

    @property
    def events(self) -> list[Event]:
        return self.monitor.events

    @property
    def grasped(self) -> bool:
        """Whether a grasp event has happened in this run."""
        return any(e.kind == "grasp" for e in self.monitor.events)

    @property
    def object_attached(self) -> bool:
        return self.world.object_attached

    @property
    def crashed(self) -> bool:
        return self.monitor.crashed

    def hover_throttle(self) -> float:
        """Mixer throttle holding this drone (its mass and thrust factors) in hover."""
        return self.airframe.hover_throttle(
            self.mass_kg, self.fc.thrust_gain * self.fc.battery_gain
        )

    def battery_voltage(self) -> float:
        """Pack voltage (V): 4.1 V per cell, falling with the thrust gain."""
        return self.airframe.battery_cells * 4.1 * math.sqrt(self.fc.battery_gain)

    def fc_status(self, t: float) -> FcStatus:
        """The simulated FC's state as its MSP link would report it at ``t``."""
        return FcStatus(
            t=t,
            armed=self.fc.armed,
            arming_disable_flags=self.fc.arming_disable_flags,
            battery_v=self.battery_voltage(),
            failsafe=False,
            link_ok=True,
            attitude=quat_to_euler_zyx(wxyz(self._orn)),
        )

    def fc_info(self) -> dict[str, object]:
        """What the MSP link learns in its handshake with the simulated FC."""
        return {
            "api_version": TWIN_API_VERSION,
            "variant": "BTFL",
            "version": TWIN_FIRMWARE,
            "target": "SWOOPER_TWIN",
            "hover_throttle": self.hover_throttle(),
        }

    @property
    def rc_rejected(self) -> int:
        """RC frames the simulated FC refused (a channel outside 885..2115 µs)."""
        return self.fc.rc_rejected

    def truth(self) -> Truth:
        return Truth(
            t=self.physics_time,
            position=np.array(self._pos),
            quaternion=wxyz(self._orn),
            velocity=np.array(self._vel),
            omega=np.array(self._gyro),
            object_position=np.array(self._opos),
            object_quaternion=wxyz(self._oorn),
            gripper_width=self.gripper_width,
            gripper_opening_m=self.opening_m(self.gripper_width),
            object_attached=self.world.object_attached,
            armed=self.fc.armed,
        )

    def specific_force(self) -> np.ndarray:
        """True specific force (m/s^2, body FLU) over the last physics step."""
        a = [(v1 - v0) / self.dt for v1, v0 in zip(self._vel, self._v_prev, strict=True)]
        return np.array(to_body(self._r, (a[0], a[1], a[2] + GRAVITY)))

    def imu_sample(self) -> tuple[np.ndarray, np.ndarray]:
        """(gyro rad/s, specific force m/s^2), body FLU, with the IMU's bias and noise. The
        specific force is the mean since the previous sample, as a flight controller's
        filtered and decimated accelerometer reports it (Betaflight low-passes it and MSP
        polls it): a touchdown's stop, one physics step long, shows in the next sample."""
        dt = self.physics_time - self._imu_t
        if dt < 0.5 * self.dt:
            force = self.specific_force()
        else:
            a = [(v1 - v0) / dt for v1, v0 in zip(self._vel, self._imu_v, strict=True)]
            force = np.array(to_body(self._r, (a[0], a[1], a[2] + GRAVITY)))
        self._imu_v, self._imu_t = self._vel, self.physics_time
        return self.imu.measure(np.array(self._gyro), force)

    def pose_at(self, body: str, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """True pose (position m, quaternion w, x, y, z) of ``drone`` or ``object`` at ``t``,
        interpolated between physics steps (held at the newest step beyond it)."""
        h = self._history
        i_pos, i_orn = (1, 2) if body == "drone" else (3, 4)
        k = (h[-1][0] - t) / self.dt
        if k <= 0.0:
            s = h[-1]
            x, y, z, w = s[i_orn]
            return tuple(s[i_pos]), (w, x, y, z)
        j = min(len(h) - 1, math.ceil(k - 1e-9))
        a, b = h[-1 - j], h[-j] if j > 0 else h[-1]
        f = 0.0 if b[0] == a[0] else min(1.0, max(0.0, (t - a[0]) / (b[0] - a[0])))
        pa, pb = a[i_pos], b[i_pos]
        pos = tuple(u + f * (v - u) for u, v in zip(pa, pb, strict=True))
        qa, qb = a[i_orn], b[i_orn]
        sign = -1.0 if sum(u * v for u, v in zip(qa, qb, strict=True)) < 0.0 else 1.0
        x, y, z, w = (u + f * (sign * v - u) for u, v in zip(qa, qb, strict=True))
        n = math.sqrt(w * w + x * x + y * y + z * z)
        return pos, (w / n, x / n, y / n, z / n)

    def mocap_sample(self, body: str, k: int) -> tuple[float, np.ndarray, np.ndarray] | None:
        """Mocap sample ``k`` of ``drone`` or ``object``: (t_source, position, quaternion)
        with noise, or None during a dropout."""
        t_k = self.mocap.sample_time(k)
        if self.mocap.dropped(body, t_k):
            return None
        pos, quat = self.pose_at(body, t_k)
        pos, quat = self.mocap.measure(pos, quat)
        return t_k, pos, quat

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> Twin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
