"""One control tick, pure: inputs in, RC channels and gripper width out.

``FlightCore.step`` runs, in this order (the house's one-way data flow):

1. estimation: the tick's mocap and IMU samples, in timestamp order;
2. safety: faults of this tick -> ladder level;
3. mission: phase and desired pose (commands applied);
4. pilot (policy / classical) in APPROACH..LIFT, otherwise the fallback
   controller; a non-finite pilot action is replaced by the fallback and
   reported to safety (latched);
5. actuation: OTE thrust -> throttle, body rates -> RC channels (the one
   module that speaks Betaflight, :mod:`swooper_rt.control.rc`), arm switch.

No I/O, no clock: ``t`` is an argument. The loop (``loop.py``) hands the
result to the drivers and the telemetry.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from swooper_rt.config import Config
from swooper_rt.control.contract import (
    ACT_DIM,
    DESIRED_FRAME,
    GRAVITY,
    HANDOVER_FRAME,
    ActionScaling,
    clip_action_values,
    decode_action,
    encode_action_values,
    observation_values,
)
from swooper_rt.control.fallback import (
    FallbackController,
    Setpoint,
    attitude_error,
    desired_rotation,
    limit_tilt,
)
from swooper_rt.control.mission import (
    FLYING_PHASES,
    CommandReply,
    Mission,
    MissionOutput,
    OperatorCommand,
    Phase,
)
from swooper_rt.control.ote import ThrottleEstimator
from swooper_rt.control.pilots import Pilot, PilotInput
from swooper_rt.control.rc import RcEncoder
from swooper_rt.control.safety import Level, SafetyState, Supervisor, arming_check
from swooper_rt.estimates import frozen_array
from swooper_rt.estimation.estimator import Estimator
from swooper_rt.estimation.rotations import (
    quat_integrate_body_rates,
    quat_to_euler_zyx,
    quat_to_rotmat,
    rotmat_entries,
)
from swooper_rt.geometry import Airspace
from swooper_rt.samples import (
    CtbrCommand,
    FcStatus,
    ImuSample,
    ObjectEstimate,
    PoseSample,
    StateEstimate,
)
from swooper_rt.vecmath import vec3

BIAS_ALPHA_REST: Final = 0.02
"""Per-IMU-sample weight of the accelerometer-bias average at rest on the ground."""
BIAS_ALPHA: Final = 0.002
"""Per-IMU-sample weight of the accelerometer-bias average (~5 s at 100-150 Hz)."""
FC_STATUS_SETTLE_S: Final = 0.3
"""FC status must be this much newer than the arm request to count (s)."""
FRESH_FOR_INERTIAL_S: Final = 0.05
"""Mocap younger than this resets the inertial attitude/velocity to the estimate (s)."""
IMPACT_MPS2: Final = 6.0
"""Upward world acceleration beyond this in blind descent is taken as touchdown (m/s^2)."""
BLIND_BRAKE_GAIN: Final = 2.5
"""1/s: blind-descent horizontal braking, acceleration = -gain * inertial velocity. A
swoop or a carry loses mocap at over 1 m/s, often next to the table."""
BLIND_HOLD_GAIN: Final = 1.0
"""1/s: the same once braked (descending)."""
BLIND_BRAKE_MAX_MPS2: Final = 4.0
"""Largest horizontal braking acceleration commanded in blind descent (m/s^2)."""
BLIND_MAX_TILT_DEG: Final = 25.0
"""Tilt limit of the blind descent's thrust vector (deg)."""
BLIND_BRAKED_MPS: Final = 0.15
"""Blind descent holds its height until the inertial horizontal speed is below this (m/s),
or for at most ``BLIND_BRAKE_MAX_S``."""
BLIND_BRAKE_MAX_S: Final = 1.5


Floats = list[float] | tuple[float, ...]


def _array_of(v: np.ndarray | Floats) -> np.ndarray:
    """``v`` as an array: itself if it is one, else a read-only array of its floats."""
    return v if type(v) is np.ndarray else frozen_array(tuple(v))


class TickResult:
    """Everything one tick decided, for the drivers, telemetry and the flight recorder.

    ``observation``, ``action`` and ``desired_position`` are arrays; the tick hands them over
    as floats where it computed floats, and each array is built on first read (read-only),
    after the RC frame has gone out: in the sinks, not in the tick."""

    t: float
    channels: list[int]
    gripper: float
    phase: Phase
    level: Level
    pilot: str  # "policy", "classical", "fallback", "blind", "off"
    estimate: StateEstimate
    raw_action: np.ndarray
    command: CtbrCommand
    throttle: float
    ote_gain: float
    desired_yaw: float
    reasons: list[str]
    events: list[str]
    armed: bool
    mocap: list[PoseSample]
    imu: list[ImuSample]
    object: ObjectEstimate | None
    gripper_width: float  # measured width the tick saw (-1 closed, +1 open)
    battery_v: float | None
    grasp_point: np.ndarray | None  # mission target, m, world
    terminal: np.ndarray | None  # mission target, m, world
    ote_hover_throttle: float
    ote_valid: bool
    period_s: float  # filled by the loop: since the previous tick start
    compute_s: float  # filled by the loop: this tick's wall compute time
    _observation: np.ndarray | Floats
    _action: np.ndarray | Floats  # clipped action actually applied (normalised)
    _desired_position: np.ndarray | Floats

    def __init__(
        self,
        t: float,
        channels: list[int],
        gripper: float,
        phase: Phase,
        level: Level,
        pilot: str,
        estimate: StateEstimate,
        observation: np.ndarray | Floats,
        raw_action: np.ndarray,
        action: np.ndarray | Floats,
        command: CtbrCommand,
        throttle: float,
        ote_gain: float,
        desired_position: np.ndarray | Floats,
        desired_yaw: float,
        reasons: list[str] | None = None,
        events: list[str] | None = None,
        armed: bool = False,
        mocap: list[PoseSample] | None = None,
        imu: list[ImuSample] | None = None,
        object: ObjectEstimate | None = None,
        gripper_width: float = math.nan,
        battery_v: float | None = None,
        grasp_point: np.ndarray | None = None,
        terminal: np.ndarray | None = None,
        ote_hover_throttle: float = math.nan,
        ote_valid: bool = False,
        period_s: float = math.nan,
        compute_s: float = math.nan,
    ) -> None:
        self.t = t
        self.channels = channels
        self.gripper = gripper
        self.phase = phase
        self.level = level
        self.pilot = pilot
        self.estimate = estimate
        self._observation = observation
        self.raw_action = raw_action
        self._action = action
        self.command = command
        self.throttle = throttle
        self.ote_gain = ote_gain
        self._desired_position = desired_position
        self.desired_yaw = desired_yaw
        self.reasons = [] if reasons is None else reasons
        self.events = [] if events is None else events
        self.armed = armed
        self.mocap = [] if mocap is None else mocap
        self.imu = [] if imu is None else imu
        self.object = object
        self.gripper_width = gripper_width
        self.battery_v = battery_v
        self.grasp_point = grasp_point
        self.terminal = terminal
        self.ote_hover_throttle = ote_hover_throttle
        self.ote_valid = ote_valid
        self.period_s = period_s
        self.compute_s = compute_s

    @property
    def observation(self) -> np.ndarray:
        a = self._observation = _array_of(self._observation)
        return a

    @property
    def action(self) -> np.ndarray:
        a = self._action = _array_of(self._action)
        return a

    @property
    def desired_position(self) -> np.ndarray:
        a = self._desired_position = _array_of(self._desired_position)
        return a

    def retimed(self, t: float) -> TickResult:
        """The same result at time ``t`` (s), e.g. counted from a mission's start."""
        r = TickResult(
            t, self.channels, self.gripper, self.phase, self.level, self.pilot, self.estimate,
            self._observation, self.raw_action, self._action, self.command, self.throttle,
            self.ote_gain, self._desired_position, self.desired_yaw, self.reasons, self.events,
            self.armed, self.mocap, self.imu, self.object, self.gripper_width, self.battery_v,
            self.grasp_point, self.terminal, self.ote_hover_throttle, self.ote_valid,
            self.period_s, self.compute_s,
        )  # fmt: skip
        return r

    def __repr__(self) -> str:
        return (
            f"TickResult(t={self.t!r}, phase={self.phase.name}, level={self.level.name}, "
            f"pilot={self.pilot!r}, armed={self.armed!r}, channels={self.channels!r})"
        )


NO_RATES = (0.0, 0.0, 0.0)
"""Body rates (rad/s) of a command that holds the drone still or idles the motors."""

_NO_RAW: Final = frozen_array((math.nan,) * ACT_DIM)
"""The raw action of a tick the fallback flew (no pilot output): read-only, shared."""


class FlightCore:
    """The whole onboard decision chain for one tick (see module docstring)."""

    def __init__(
        self,
        cfg: Config,
        pilot: Pilot | None,
        scaling: ActionScaling,
        policy_ok: bool,
        auto: bool = False,
    ) -> None:
        self.cfg = cfg
        self.pilot = pilot
        self.scaling = scaling
        self.policy_ok = policy_ok
        period = 1.0 / cfg.control.rate_hz
        self.estimator = Estimator(
            cfg.estimation, cfg.drivers.mocap.drone_body, cfg.drivers.mocap.object_body
        )
        self.mission = Mission(
            cfg.mission, auto=auto, airspace=Airspace.of(cfg.mission, cfg.safety)
        )
        self.supervisor = Supervisor(cfg.safety, cfg.estimation, period)
        self.fallback = FallbackController(cfg.fallback)
        self.ote = ThrottleEstimator(cfg.ote)
        self.encoder = RcEncoder(cfg.rates, cfg.drivers.fc)
        self.prev_action: list[float] = encode_action_values(
            CtbrCommand(0.0, NO_RATES, 1.0), scaling
        )
        """The action applied last tick (normalised floats): ``a_{t-1}`` of the observation."""
        self.last_command = CtbrCommand(0.0, NO_RATES, 1.0)
        self.fc_status: FcStatus | None = None
        self._pilot_active = False
        self.policy_frame_yaw = 0.0
        """Hand-over heading (rad): the observation frame of a ``handover`` policy."""
        self.obs_frame: str = getattr(pilot, "obs_frame", HANDOVER_FRAME)
        """Frame of the observation's ``p - p_d`` and ``v``: the policy file's ``obs_frame``."""
        self._blind_t: float | None = None
        self._blind_start = 0.0
        self._blind_rest = 0.0
        self._blind_iz = 0.0
        self._blind_braked = False
        self._blind_descent_t = 0.0
        self._bias_z = 0.0
        self._ins_q: tuple[float, ...] | np.ndarray = (1.0, 0.0, 0.0, 0.0)
        self._ins_v: tuple[float, ...] | np.ndarray = (0.0, 0.0, 0.0)
        self._ins_t = 0.0
        self._impact = False
        self._events: list[str] = []
        self.nonfinite_actions = 0
        self.step_errors = 0
        self._last_armed = False
        self._last_channels = self.encoder.encode(0.0, np.zeros(3), False)

    # ------------------------------------------------------------------ commands

    def arm_check(self, t: float, est: StateEstimate | None = None) -> tuple[bool, list[str]]:
        """Arming preconditions at ``t`` (see :func:`~swooper_rt.control.safety.arming_check`);
        ``est`` is the estimate at ``t`` when the caller has it."""
        est = est if est is not None else self.estimator.estimate(t)
        return arming_check(
            est,
            self.cfg.safety,
            self.cfg.estimation,
            self.policy_ok or self.pilot is None or self.pilot.name != "policy",
            self.estimator.rate_in_bounds(est.mocap_rate_hz),
            self.fc_status,
        )

    def command(self, cmd: OperatorCommand, t: float) -> CommandReply:
        """An operator command (ground link); answered now, applied on the next tick."""
        ok, why = self.arm_check(t) if cmd.name == "arm" else (True, [])
        if cmd.name == "kill":
            self.supervisor.kill(t, "operator kill")
        return self.mission.command(cmd, ok, "; ".join(why))

    def land_for_stop(self, t: float, reason: str) -> bool:
        """A stop was requested (SIGTERM, SIGINT): in the air, a safety LAND (a drone next to
        the table flies home first); True while a landing is needed, False on the ground."""
        if self.mission.phase not in FLYING_PHASES:
            return False
        self.supervisor.require(Level.LAND, t, reason)
        return True

    # ------------------------------------------------------------------ tick

    def step(
        self,
        t: float,
        mocap: list[PoseSample],
        imu: list[ImuSample],
        fc_status: FcStatus | None,
        gripper_width: float,
        overrun: bool = False,
    ) -> TickResult:
        self._events = []
        if fc_status is not None:
            self.fc_status = fc_status
        imu = self._ingest(mocap, imu)
        est = self.estimator.estimate(t)
        obj = self.estimator.object_estimate(t)
        self._track_inertial(imu, est)

        flying = self.mission.phase in FLYING_PHASES
        arm_ok = self.mission.reads_arming_check and self.arm_check(t, est)[0]
        safety = self.supervisor.assess(t, est, flying, overrun=overrun, fc=self.fc_status)
        self._apply_safety(t, est, safety)
        if self.supervisor.level >= Level.BLIND_DESCENT and self.mission.phase in FLYING_PHASES:
            # without mocap the mission's own checks (touchdown, arrival) cannot be trusted:
            # its phase is frozen and the blind descent decides when to disarm
            out = self.mission._output(t, est)
        else:
            out = self.mission.step(
                t, est, obj, gripper_width, arm_ok=arm_ok, fc_armed=self._fc_armed(t)
            )
        self._events.extend(out.events)
        landed_after_fault = out.phase == Phase.DISARMED and self.supervisor.level != Level.NOMINAL
        if landed_after_fault and (self.supervisor.level < Level.DISARM or not flying):
            self.supervisor.reset(t)

        if not self._pilot_active and math.isfinite(est.euler_f[2]):
            self.policy_frame_yaw = est.euler_f[2]
        frame_yaw = out.yaw if self.obs_frame == DESIRED_FRAME else self.policy_frame_yaw
        obs_f = observation_values(est, out.position_f, out.yaw, self.prev_action, frame_yaw)
        raw, obs, action, cmd, pilot_name = self._decide(t, est, obj, out, obs_f, safety)
        if self.supervisor.level == Level.BLIND_DESCENT and out.phase in FLYING_PHASES:
            cmd, action, pilot_name = self._blind_descent(t, est)
        else:
            self._blind_t = None
        armed = out.armed and self.supervisor.level < Level.DISARM
        if out.phase not in FLYING_PHASES:
            cmd = CtbrCommand(0.0, NO_RATES, out.gripper)  # on the ground: motors at idle
            action = encode_action_values(cmd, self.scaling)
        if not armed:
            cmd = CtbrCommand(0.0, NO_RATES, cmd.gripper)
            action = encode_action_values(cmd, self.scaling)
            pilot_name = "off"

        airborne = est.position_f[2] - float(self.mission.home[2]) > 0.1
        # the thrust model holds only in free flight: not resting on the ground or a table
        in_flight = armed and out.phase in FLYING_PHASES and airborne and cmd.thrust > 0.6 * GRAVITY
        for s in imu:
            self.ote.update(s.t, float(s.accel[2]), in_flight)
        throttle = self.ote.throttle_for(cmd.thrust) if armed else 0.0
        self.ote.record_command(t, throttle)
        channels = self.encoder.encode(throttle, cmd.rates_f, armed)
        self.prev_action = action
        self.last_command = cmd
        self._last_armed = armed
        self._last_channels = channels
        return TickResult(
            t=t,
            channels=channels,
            gripper=cmd.gripper,
            phase=out.phase,
            level=self.supervisor.level,
            pilot=pilot_name,
            estimate=est,
            observation=obs_f if obs is None else obs,
            raw_action=raw,
            action=action,
            command=cmd,
            throttle=throttle,
            ote_gain=float(self.ote.gain),
            desired_position=out.position_f,
            desired_yaw=out.yaw,
            reasons=safety.reasons,
            events=self._events,
            armed=armed,
            mocap=mocap,
            imu=imu,
            object=obj,
            gripper_width=gripper_width,
            battery_v=self.fc_status.battery_v if self.fc_status is not None else None,
            grasp_point=self.mission.targets.grasp_point,
            terminal=self.mission.targets.terminal,
            ote_hover_throttle=float(self.ote.hover_throttle),
            ote_valid=self.ote.valid,
        )

    def _fc_armed(self, t: float) -> bool | None:
        """The FC's armed flag from a status sent after the mission asked to arm, else None."""
        s = self.fc_status
        m = self.mission
        if s is None or m.phase == Phase.IDLE or s.t < m.t_armed + FC_STATUS_SETTLE_S:
            return None
        return s.armed

    def _ingest(self, mocap: list[PoseSample], imu: list[ImuSample]) -> list[ImuSample]:
        """Feed the tick's samples to the estimator merged in time order (each mocap update
        is predicted with the IMU sample current at its time); returns the IMU samples the
        estimator accepted, the only ones OTE and the inertial tracker may use."""
        estimator = self.estimator
        accepted: list[ImuSample] = []
        n_mocap = len(mocap)
        for k in time_order(_pose_times(mocap), _imu_times(imu)):
            if k < n_mocap:
                estimator.add_mocap(mocap[k])
            else:
                sample = imu[k - n_mocap]
                if estimator.add_imu(sample):
                    accepted.append(sample)
        return accepted

    def _apply_safety(self, t: float, est: StateEstimate, safety: SafetyState) -> None:
        self._events.extend(safety.transitions)
        level = self.supervisor.level
        if level == Level.DISARM:
            self.mission.kill(t, "safety: disarm")
        elif level == Level.LAND:
            self.mission.land_now(t, est, "safety: land")
        elif level == Level.HOLD:
            self.mission.abort(t, est, "safety: hold")

    def _decide(
        self,
        t: float,
        est: StateEstimate,
        obj,
        out: MissionOutput,
        obs_f: list[float],
        safety: SafetyState,
    ) -> tuple[np.ndarray, np.ndarray | None, list[float], CtbrCommand, str]:
        """(raw pilot output, the observation array if a pilot needed one, the applied
        action, the command, who flew)."""
        use_pilot = (
            out.use_pilot and self.pilot is not None and self.supervisor.level == Level.NOMINAL
        )
        if use_pilot and self.pilot is not None:
            if not self._pilot_active:
                self.pilot.reset(t, est, self.last_command.thrust)
                self._pilot_active = True
                self._events.append(f"{self.pilot.name} takes over in {out.phase.value}")
            obs = np.array(obs_f)
            raw = self.pilot.act(PilotInput(t, est, obj, out, obs, self.prev_action))
            if type(raw) is not np.ndarray:
                raw = np.asarray(raw)
            if raw.shape == (ACT_DIM,):
                values = raw.tolist()
                if all_finite(values):
                    clipped = clip_action_values(values)
                    return raw, obs, clipped, decode_action(clipped, self.scaling), self.pilot.name
            self.nonfinite_actions += 1
            self._events.extend(
                self.supervisor.assess(t, est, True, action_finite=False).transitions
            )
            self.mission.abort(t, est, "non-finite pilot action")
            self._events.append("pilot action non-finite: fallback latched")
            out = self.mission._output(t, est)
        if self._pilot_active:
            self._pilot_active = False
            self.fallback.reset(self.last_command.thrust, est)
            self._events.append("fallback takes over")
        cmd = self.fallback.compute(
            est,
            Setpoint(out.position_f, out.yaw, out.velocity_f),
            t,
            out.gripper,
        )
        values = encode_action_values(cmd, self.scaling)
        return _NO_RAW, None, values, decode_action(values, self.scaling), "fallback"

    def _track_inertial(self, imu: list[ImuSample], est: StateEstimate) -> None:
        """Keep an attitude and velocity that survive a mocap loss.

        While mocap is fresh they follow the estimate (and the accelerometer's vertical
        bias is learned as the long-run mean of world-z specific force minus g, since
        true vertical acceleration averages to ~0 in tracked flight). Without mocap
        they are propagated with every gyro and accelerometer sample.
        """
        fresh = est.valid and est.mocap_age <= FRESH_FOR_INERTIAL_S
        if fresh:
            self._ins_q = est.quaternion_f
            self._ins_v = est.velocity_f
            self._ins_t = est.t
            # at rest on the ground the vertical specific force is exactly g: calibrate fast
            # there; in tracked flight refine slowly (true vertical accel averages ~0)
            grounded = self.mission.phase not in FLYING_PHASES
            vx, vy, vz = est.velocity_f
            still = math.sqrt(vx * vx + vy * vy + vz * vz) < 0.05
            alpha = BIAS_ALPHA_REST if grounded and still else BIAS_ALPHA
            airborne = est.position_f[2] - float(self.mission.home[2]) > 0.2
            if imu and ((grounded and still) or airborne):
                w, x, y, z = est.quaternion_f
                r20, r21, r22 = rotmat_entries(w, x, y, z)[6:]  # world z row of R
                bias = self._bias_z
                for s in imu:
                    fx, fy, fz = vec3(s.accel)
                    a_z = r20 * fx + r21 * fy + r22 * fz - GRAVITY
                    if abs(a_z) < 5.0:
                        bias += (a_z - bias) * alpha
                self._bias_z = bias
            return
        self._impact = False
        for s in imu:
            if s.t <= self._ins_t:
                continue
            dt = min(s.t - self._ins_t, 0.05)
            self._ins_t = s.t
            self._ins_q = quat_integrate_body_rates(self._ins_q, s.gyro, dt)
            a = quat_to_rotmat(self._ins_q) @ s.accel
            a[2] -= GRAVITY + self._bias_z
            self._ins_v = self._ins_v + a * dt
            if a[2] > IMPACT_MPS2:
                self._impact = True

    def _blind_descent(self, t: float, est: StateEstimate) -> tuple[CtbrCommand, list[float], str]:
        """Level descent without mocap (BLIND_DESCENT), on the inertial attitude and
        velocity of :meth:`_track_inertial`. Horizontal speed is braked to zero first
        while the height is held, then the vertical speed is held at
        ``-blind_descent_mps``; a PI loop on vertical speed (the integral absorbs a thrust
        model still wrong by tens of percent, e.g. OTE not yet converged at take-off); tilt
        limited to ``BLIND_MAX_TILT_DEG``. Touchdown (an impact spike, or resting: not
        moving vertically for 1 s of descent) disarms; ``blind_descent_max_s`` is the
        hard cap."""
        scfg = self.cfg.safety
        dt = 1.0 / self.cfg.control.rate_hz
        if self._blind_t is None:
            self._blind_t = self._blind_start = t
            self._blind_rest = 0.0
            self._blind_iz = 0.0
            self._blind_braked = False
            self._blind_descent_t = t
        self._blind_t = t
        v = self._ins_v
        # brake first, then descend: a drone losing mocap mid-swoop is low and fast next to
        # the table, and sinking while it brakes carried it onto the table's edge
        if not self._blind_braked:
            slow = float(np.hypot(v[0], v[1])) < BLIND_BRAKED_MPS
            self._blind_braked = slow or t - self._blind_start > BLIND_BRAKE_MAX_S
            self._blind_descent_t = t
        v_err = (-scfg.blind_descent_mps if self._blind_braked else 0.0) - float(v[2])
        self._blind_iz = float(np.clip(self._blind_iz + 1.5 * v_err * dt, -4.0, 4.0))
        # firm braking while fast; once braked a soft hold, since the inertial velocity
        # drifts (~0.1-0.2 m/s per s) and a stiff loop would fly that drift
        gain = BLIND_HOLD_GAIN if self._blind_braked else BLIND_BRAKE_GAIN
        acc = np.array([-gain * v[0], -gain * v[1], GRAVITY + 2.0 * v_err + self._blind_iz])
        acc[:2] = np.clip(acc[:2], -BLIND_BRAKE_MAX_MPS2, BLIND_BRAKE_MAX_MPS2)
        acc[2] = float(np.clip(acc[2], 0.4 * GRAVITY, 1.2 * GRAVITY))
        acc = limit_tilt(acc, math.radians(BLIND_MAX_TILT_DEG))
        r = quat_to_rotmat(self._ins_q)
        thrust = float(acc @ r[:, 2])
        _, _, yaw = quat_to_euler_zyx(self._ins_q)
        e_r = attitude_error(r, desired_rotation(acc / np.linalg.norm(acc), yaw))
        rates = np.clip(-6.0 * e_r, -3.0, 3.0)
        rates = np.where(np.isfinite(rates), rates, 0.0)
        descending_s = t - self._blind_descent_t if self._blind_braked else 0.0
        resting = abs(float(v[2])) < 0.08 and descending_s > 1.0
        self._blind_rest = self._blind_rest + dt if resting else 0.0
        touchdown = (self._impact and t - self._blind_start > 0.3) or self._blind_rest > 1.0
        # no early time limit: dead reckoning from a stale estimate cannot tell the height
        # well enough to cut the motors in the air; touchdown detection ends the descent
        timed_out = t - self._blind_start > scfg.blind_descent_max_s
        if touchdown or timed_out:
            why = "touchdown" if touchdown else "time limit"
            self.mission.kill(t, f"blind descent over ({why})")
            self.supervisor.kill(t, f"blind descent over ({why})")
            self._events.append(f"blind descent over ({why})")
        cmd = CtbrCommand(thrust, rates, self.last_command.gripper)
        return cmd, encode_action_values(cmd, self.scaling), "blind"

    def safe_channels(self, t: float) -> list[int]:
        """Channels for a tick whose step raised: if armed, a slow open-loop descent on the
        estimated hover throttle with zero rates; otherwise disarmed. Never raises."""
        self.step_errors += 1
        try:
            if not self._last_armed:
                return self.encoder.encode(0.0, np.zeros(3), False)
            throttle = self.ote.throttle_for(0.95 * GRAVITY)
            return self.encoder.encode(throttle, np.zeros(3), True)
        except Exception:
            return list(self._last_channels)


def time_order(t_a: list[float], t_b: list[float]) -> list[int]:
    """Merge order of two sample lists by time, as positions in ``a + b`` (``k < len(a)``
    is ``a[k]``, else ``b[k - len(a)]``; small ints, so nothing is allocated per sample):
    ties to ``a``, each list's own order kept for equal times (a stable sort of both by
    ``(t, list)``). Each list is normally already in time order: then a linear merge."""
    n_a, n_b = len(t_a), len(t_b)
    if not (_ascending(t_a) and _ascending(t_b)):
        keyed = [(t, k) for k, t in enumerate(t_a)]
        keyed.extend((t, n_a + k) for k, t in enumerate(t_b))
        keyed.sort()
        return [k for _, k in keyed]
    out: list[int] = []
    i = j = 0
    while i < n_a or j < n_b:
        if j >= n_b or (i < n_a and t_a[i] <= t_b[j]):
            out.append(i)
            i += 1
        else:
            out.append(n_a + j)
            j += 1
    return out


def all_finite(values: list[float]) -> bool:
    """Whether every value is a finite number (no NaN, no infinity)."""
    return all(math.isfinite(x) for x in values)


def _ascending(ts: list[float]) -> bool:
    return all(ts[k] >= ts[k - 1] for k in range(1, len(ts)))


def _pose_times(samples: list[PoseSample]) -> list[float]:
    """Sort keys of the poses' times (any field may hold anything until it is gated)."""
    return [_time_key(s.t) for s in samples]


def _imu_times(samples: list[ImuSample]) -> list[float]:
    """Sort keys of the IMU samples' times."""
    return [_time_key(s.t) for s in samples]


def _time_key(t: object) -> float:
    """Sort key of a sample time; malformed times sort last (the estimator rejects them)."""
    if type(t) is float:
        return t if -math.inf < t < math.inf else math.inf
    try:
        f = float(t)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.inf
    return f if math.isfinite(f) else math.inf
