"""One control tick, pure: inputs in, RC channels and gripper width out.

``FlightCore.step`` is one pass down the pipeline (the house's one-way data flow):

1. estimate: the tick's mocap and IMU samples in time order, the drone's state and the
   object's pose at tick time, and the inertial state that survives a mocap loss;
2. assess: the safety supervisor's faults of this tick -> ladder level, which drives the
   mission (HOLD aborts, LAND lands, DISARM kills);
3. mission: commands applied, phase transitions, the desired pose (frozen while mocap is
   lost: its estimate-based checks cannot be trusted then);
4. pick the pilot: the grasp pilot (policy or classical) in APPROACH..LIFT at NOMINAL, the
   blind descent at BLIND_DESCENT, nobody on the ground or disarmed, else the fallback
   controller; a non-finite or mis-shaped pilot action is replaced by the fallback's
   hold where the drone is, and reported to safety (latched HOLD);
5. encode: OTE thrust -> throttle, body rates -> RC channels (the one module that
   speaks Betaflight, :mod:`swooper_rt.betaflight.rc`), arm switch.

No I/O, no clock: ``t`` is an argument. The loop (``loop.py``) hands the result to the
drivers and the telemetry.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from swooper_rt.betaflight.rc import RcEncoder
from swooper_rt.config import Config, GeofenceConfig
from swooper_rt.control.blind import BlindDescent, BlindScene
from swooper_rt.control.commands import Command, CommandReply, OperatorCommand
from swooper_rt.control.contract import (
    ACT_DIM,
    GRAVITY,
    ActionScaling,
    build_observation,
    clip_action,
    decode_action,
    encode_action,
)
from swooper_rt.control.fallback import FallbackController, Setpoint
from swooper_rt.control.mission import Mission, MissionOutput
from swooper_rt.control.ote import ThrottleEstimator
from swooper_rt.control.phases import FLYING_PHASES, Phase
from swooper_rt.control.pilots import Pilot, PilotInput, PilotKind
from swooper_rt.control.safety import Fault, Level, SafetyState, Supervisor, arming_check
from swooper_rt.estimates import Vec3
from swooper_rt.estimation.estimator import Estimator
from swooper_rt.estimation.inertial import InertialTracker
from swooper_rt.geometry import Airspace
from swooper_rt.samples import (
    CtbrCommand,
    FcStatus,
    ImuSample,
    ObjectEstimate,
    PoseSample,
    StateEstimate,
)

FC_STATUS_SETTLE_S: Final = 0.3
"""FC status must be this much newer than the arm request to count (s)."""
AIRBORNE_M: Final = 0.1
"""Height above home from which the drone counts as airborne for OTE (m)."""
FREE_FLIGHT_THRUST: Final = 0.6 * GRAVITY
"""Commanded thrust above which the thrust model holds (m/s^2): not resting on a surface."""


@dataclass(frozen=True, slots=True)
class TickResult:
    """Everything one tick decided, for the drivers, telemetry and the flight recorder.

    ``channels`` (µs, FC order) and ``gripper`` (commanded width) go to the drivers;
    ``observation`` is what a pilot saw (or would have), ``raw_action`` the pilot's output
    (NaN when no pilot flew), ``action`` the normalised action applied (``a_t``),
    ``command`` the same in SI; the desired position (m, world) and yaw (rad) flown toward;
    the mission's grasp point and terminal (m, world); OTE's gain (m/s^2 at full output),
    hover throttle and validity; the safety reasons and the events of the tick; the tick's
    samples. ``period_s`` and ``compute_s`` are the loop's (NaN until it fills them)."""

    t: float
    channels: list[int]
    gripper: float
    phase: Phase
    level: Level
    pilot: PilotKind
    estimate: StateEstimate
    observation: np.ndarray
    raw_action: np.ndarray
    action: list[float]
    command: CtbrCommand
    throttle: float
    ote_gain: float
    desired_position: Vec3
    desired_yaw: float
    reasons: list[str] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    armed: bool = False
    mocap: list[PoseSample] = field(default_factory=list)
    imu: list[ImuSample] = field(default_factory=list)
    object: ObjectEstimate | None = None
    gripper_width: float = math.nan
    """The measured width the tick saw (-1 closed, +1 open)."""
    battery_v: float | None = None
    grasp_point: Vec3 | None = None
    terminal: Vec3 | None = None
    ote_hover_throttle: float = math.nan
    ote_valid: bool = False
    period_s: float = math.nan
    """Since the previous tick's start (s)."""
    compute_s: float = math.nan
    """This tick's compute, step to RC hand-off and gripper (s)."""

    def retimed(self, t: float) -> TickResult:
        """The same result at time ``t`` (s), e.g. counted from a mission's start."""
        return dataclasses.replace(self, t=t)


@dataclass(frozen=True, slots=True)
class CoreStatus:
    """What the flight core says of itself between ticks (the ground link, tools): phase,
    safety level, the grasp pilot it flies (None: none loaded), the FC's last status,
    the estimate at the time asked, OTE's gain (m/s^2 at full output) and hover throttle,
    and the faults counted so far."""

    phase: Phase
    level: Level
    pilot: PilotKind | None
    fc: FcStatus | None
    estimate: StateEstimate
    ote_gain: float
    ote_hover_throttle: float
    fault_counts: dict[Fault, int]


@dataclass(frozen=True, slots=True)
class Flight:
    """What one tick flies: the command (SI), the applied action (normalised floats,
    ``a_t``), the pilot's raw output (NaN when no pilot flew), the observation, who flew,
    and the desired position (m, world) and yaw (rad) flown toward."""

    command: CtbrCommand
    action: list[float]
    raw: np.ndarray
    observation: np.ndarray
    pilot: PilotKind
    position: Vec3
    yaw: float


NO_RATES = (0.0, 0.0, 0.0)
"""Body rates (rad/s) of a command that holds the drone still or idles the motors."""

_NO_RAW: Final = np.full(ACT_DIM, math.nan)
"""The raw action of a tick no pilot flew: read-only, shared."""
_NO_RAW.setflags(write=False)
GRASP_PILOTS: Final = frozenset({PilotKind.POLICY, PilotKind.CLASSICAL})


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
        """The grasp pilot; a tool may wrap it (fault injection) between ticks."""
        self.scaling = scaling
        self.policy_ok = policy_ok
        self.estimator = Estimator(
            cfg.estimation, cfg.drivers.mocap.drone_body, cfg.drivers.mocap.object_body
        )
        self.inertial = InertialTracker(cfg.estimation.rotor_drag_per_s)
        self.mission = Mission(
            cfg.mission, auto=auto, airspace=Airspace.of(cfg.mission, cfg.safety)
        )
        self.supervisor = Supervisor(cfg.safety, cfg.estimation, 1.0 / cfg.control.rate_hz)
        self.fallback = FallbackController(cfg.fallback)
        self.blind = BlindDescent(cfg.safety, cfg.control.rate_hz)
        self.ote = ThrottleEstimator(cfg.ote)
        self.encoder = RcEncoder(cfg.rates, cfg.drivers.fc)
        self.prev_action: list[float] = encode_action(CtbrCommand(0.0, NO_RATES, 1.0), scaling)
        """The action applied last tick (normalised floats): ``a_{t-1}`` of the observation."""
        self.last_command = CtbrCommand(0.0, NO_RATES, 1.0)
        self.fc_status: FcStatus | None = None
        self.nonfinite_actions = 0
        self.step_errors = 0
        self._flown = PilotKind.OFF
        """Who flew the last tick (hand-overs start bumpless)."""
        self._pending_events: list[str] = []
        self._last_armed = False
        self._last_channels = self.encoder.encode(0.0, NO_RATES, False)

    # ------------------------------------------------------------------ between ticks

    def arm_check(self, t: float, est: StateEstimate | None = None) -> tuple[bool, list[str]]:
        """Arming preconditions at ``t`` (see :func:`~swooper_rt.control.safety.arming_check`);
        ``est`` is the estimate at ``t`` when the caller has it."""
        est = est if est is not None else self.estimator.estimate(t)
        return arming_check(
            est,
            self.cfg.safety,
            self.cfg.estimation,
            self.policy_ok or self.pilot is None or self.pilot.name != PilotKind.POLICY,
            self.estimator.rate_in_bounds(est.mocap_rate_hz),
            self.fc_status,
        )

    def command(self, cmd: OperatorCommand, t: float) -> CommandReply:
        """An operator command (ground link); answered now, applied on the next tick."""
        ok, why = self.arm_check(t) if cmd.kind is Command.ARM else (True, [])
        if cmd.kind is Command.KILL:
            self._pending_events += self.supervisor.kill(t, "operator kill")
        return self.mission.command(cmd, ok, "; ".join(why))

    def land_for_stop(self, t: float, reason: str) -> bool:
        """A stop was requested (SIGTERM, SIGINT): in the air, a safety LAND (a drone next to
        the table flies home first); True while a landing is needed, False on the ground."""
        if self.mission.phase not in FLYING_PHASES:
            return False
        self._pending_events += self.supervisor.report(Fault.STOP_REQUESTED, t, reason)
        return True

    def status(self, t: float) -> CoreStatus:
        """The core's state at ``t`` (s) for the ground link and tools."""
        return CoreStatus(
            self.mission.phase,
            self.supervisor.level,
            None if self.pilot is None else self.pilot.name,
            self.fc_status,
            self.estimator.estimate(t),
            float(self.ote.gain),
            float(self.ote.hover_throttle),
            dict(self.supervisor.counts),
        )

    def set_terminal(self, terminal: Sequence[float]) -> None:
        """Override the mission's terminal point (m, world), e.g. a scenario's."""
        self.mission.set_terminal(terminal)

    def set_autopilot(self, on: bool) -> None:
        """Fly the mission without operator commands (arm, take off, grasp, land) or not."""
        self.mission.auto = on

    def set_geofence(self, geofence: GeofenceConfig) -> None:
        """Change the geofence the supervisor checks from the next tick on (m, world)."""
        self.supervisor.cfg = dataclasses.replace(self.supervisor.cfg, geofence=geofence)

    def safe_channels(self, t: float) -> list[int]:
        """Channels for a tick whose step raised: if armed, a slow open-loop descent on the
        estimated hover throttle with zero rates; otherwise disarmed. The error is reported
        to the supervisor (escalation score). Never raises."""
        self.step_errors += 1
        try:
            self._pending_events += self.supervisor.report(Fault.STEP_ERROR, t)
            if not self._last_armed:
                return self.encoder.encode(0.0, NO_RATES, False)
            throttle = self.ote.throttle_for(0.95 * GRAVITY)
            return self.encoder.encode(throttle, NO_RATES, True)
        except Exception:
            return list(self._last_channels)

    def disarmed_channels(self) -> list[int]:
        """A disarmed frame: centred sticks, throttle low, arm switch off."""
        return self.encoder.encode(0.0, NO_RATES, False)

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
        """One tick at ``t`` (s) with the samples delivered since the last one."""
        events, self._pending_events = self._pending_events, []
        if fc_status is not None:
            self.fc_status = fc_status
        # estimate
        imu = self.estimator.ingest(mocap, imu)
        est = self.estimator.estimate(t)
        obj = self.estimator.object_estimate(t)
        flying = self.mission.phase in FLYING_PHASES
        self.inertial.track(imu, est, not flying)
        # assess
        safety = self._assess(t, est, flying, overrun, events)
        # mission
        out = self._mission(t, est, obj, gripper_width, flying, events)
        # pick the pilot
        flight = self._fly(t, est, obj, out, events)
        # encode
        armed = out.armed and self.supervisor.level < Level.DISARM
        throttle, channels = self._encode(t, flight.command, armed, out.phase, est, imu)
        self.prev_action, self.last_command = flight.action, flight.command
        events += self.mission.take_events()
        return self._result(t, out.phase, flight, est, obj, safety, events, armed, channels,
                            throttle, mocap, imu, gripper_width)  # fmt: skip

    def _encode(
        self,
        t: float,
        cmd: CtbrCommand,
        armed: bool,
        phase: Phase,
        est: StateEstimate,
        imu: list[ImuSample],
    ) -> tuple[float, list[int]]:
        """Thrust -> throttle by OTE (which learns from this tick's IMU samples in free
        flight), body rates -> sticks: the mixer throttle and the RC channels (µs)."""
        airborne = est.position[2] - self.mission.home[2] > AIRBORNE_M
        # the thrust model holds only in free flight: not resting on the ground or a table
        in_flight = armed and phase in FLYING_PHASES and airborne
        in_flight = in_flight and cmd.thrust > FREE_FLIGHT_THRUST
        for s in imu:
            self.ote.update(s.t, float(s.accel[2]), in_flight)
        throttle = self.ote.throttle_for(cmd.thrust) if armed else 0.0
        self.ote.record_command(t, throttle)
        channels = self.encoder.encode(throttle, cmd.rates, armed)
        self._last_armed, self._last_channels = armed, channels
        return throttle, channels

    def _assess(
        self, t: float, est: StateEstimate, flying: bool, overrun: bool, events: list[str]
    ) -> SafetyState:
        """This tick's faults, and what their level asks of the mission (``flying``: the
        mission was in a flying phase as the tick began)."""
        safety = self.supervisor.assess(t, est, flying, overrun=overrun, fc=self.fc_status)
        events += safety.transitions
        level = self.supervisor.level
        if level == Level.DISARM:
            self.mission.kill(t, "safety: disarm")
        elif level == Level.LAND:
            self.mission.land_now(t, est, "safety: land")
        elif level == Level.HOLD:
            self.mission.abort(t, est, "safety: hold")
        return safety

    def _mission(
        self,
        t: float,
        est: StateEstimate,
        obj: ObjectEstimate,
        gripper_width: float,
        was_flying: bool,
        events: list[str],
    ) -> MissionOutput:
        """The mission's step, or its frozen output while mocap is lost in flight; the
        supervisor starts over once the mission has disarmed on the ground after a fault
        (not when the fault itself disarmed it in the air this tick)."""
        if self.supervisor.level >= Level.BLIND_DESCENT and self.mission.phase in FLYING_PHASES:
            # without mocap the mission's own checks (touchdown, arrival) cannot be trusted:
            # its phase is frozen and the blind descent decides when to disarm
            return self.mission.frozen_output(t, est)
        arm_ok = self.mission.reads_arming_check and self.arm_check(t, est)[0]
        out = self.mission.step(
            t, est, obj, gripper_width, arm_ok=arm_ok, fc_armed=self._fc_armed(t)
        )
        events += self.mission.take_events()
        level = self.supervisor.level
        after_fault = out.phase == Phase.DISARMED and level != Level.NOMINAL
        if after_fault and (level < Level.DISARM or not was_flying):
            self.supervisor.reset()
        return out

    def _fly(
        self,
        t: float,
        est: StateEstimate,
        obj: ObjectEstimate,
        out: MissionOutput,
        events: list[str],
    ) -> Flight:
        """Who flies this tick, and what they command (see module docstring, step 4)."""
        obs = self._observation(est, out)
        level = self.supervisor.level
        if out.phase not in FLYING_PHASES:
            # on the ground: motors at idle (Betaflight refuses to arm with throttle up)
            self.blind.reset()
            return self._idle(out, obs, out.gripper)
        if level == Level.BLIND_DESCENT:
            flight = self._blind_descent(t, obj, out, obs, events)
            if self.supervisor.level == Level.DISARM:  # touched down: motors off now
                return self._idle(out, obs, flight.command.gripper)
            return flight
        self.blind.reset()
        if out.use_pilot and self.pilot is not None and level == Level.NOMINAL:
            flight = self._pilot_flight(t, est, obj, out, obs, events)
            if flight is not None:
                return flight
            hold = Setpoint(est.position, est.euler[2])  # the abort's hover where it is
            return self._fallback_flight(t, est, hold, out.gripper, obs, events)
        setpoint = Setpoint(out.position, out.yaw, out.velocity)
        return self._fallback_flight(t, est, setpoint, out.gripper, obs, events)

    def _observation(self, est: StateEstimate, out: MissionOutput) -> np.ndarray:
        """The policy's observation this tick (recorded every tick, read by a policy)."""
        return build_observation(est, out.position, out.yaw, self.prev_action)

    def _pilot_flight(
        self,
        t: float,
        est: StateEstimate,
        obj: ObjectEstimate,
        out: MissionOutput,
        obs: np.ndarray,
        events: list[str],
    ) -> Flight | None:
        """The grasp pilot's flight; None when its action is not 5 finite numbers: then the
        fault is reported (HOLD, latched) and the mission aborts."""
        pilot = self.pilot
        assert pilot is not None
        if self._flown not in GRASP_PILOTS:
            pilot.reset(t, est, self.last_command.thrust)
            self._flown = pilot.name
            events.append(f"{pilot.name} takes over in {out.phase.value}")
        raw = pilot.act(PilotInput(t, est, obj, out, obs, self.prev_action))
        if type(raw) is not np.ndarray:
            raw = np.asarray(raw)
        if raw.shape == (ACT_DIM,):
            values = raw.tolist()
            if all(math.isfinite(x) for x in values):
                action = clip_action(values)
                cmd = decode_action(action, self.scaling)
                return Flight(cmd, action, raw, obs, pilot.name, out.position, out.yaw)
        self.nonfinite_actions += 1
        events += self.supervisor.report(Fault.NONFINITE_ACTION, t)
        self.mission.abort(t, est, "non-finite pilot action")
        events.append("pilot action non-finite: fallback latched")
        return None

    def _fallback_flight(
        self,
        t: float,
        est: StateEstimate,
        setpoint: Setpoint,
        gripper: float,
        obs: np.ndarray,
        events: list[str],
    ) -> Flight:
        """The fallback controller toward ``setpoint``; it starts without a thrust step when
        it takes the flight over from a pilot or the blind descent."""
        if self._flown in GRASP_PILOTS or self._flown == PilotKind.BLIND:
            self.fallback.reset(self.last_command.thrust, est)
            events.append("fallback takes over")
        self._flown = PilotKind.FALLBACK
        cmd = self.scaling.limit(self.fallback.compute(est, setpoint, t, gripper))
        action = encode_action(cmd, self.scaling)
        return Flight(cmd, action, _NO_RAW, obs, PilotKind.FALLBACK, setpoint.position,
                      setpoint.yaw)  # fmt: skip

    def _blind_descent(
        self,
        t: float,
        obj: ObjectEstimate,
        out: MissionOutput,
        obs: np.ndarray,
        events: list[str],
    ) -> Flight:
        """The blind descent's flight; when it is over, the mission and the ladder disarm.
        The table stands under the object's place when the grasp run began (the object
        may be in the gripper now), else under its last tracked pose; the object itself may
        have fallen from its last tracked pose."""
        last = obj.position if math.isfinite(obj.age) else None
        table = self.mission.targets.table or last
        scene = BlindScene(self.mission.home, table, last, self.supervisor.cfg.geofence)
        step = self.blind.step(t, self.inertial, self.last_command.gripper, scene)
        if step.over is not None:
            why = f"blind descent over ({step.over})"
            self.mission.kill(t, why)
            events += self.supervisor.report(Fault.DESCENT_OVER, t, why)
            events.append(why)
        self._flown = PilotKind.BLIND
        action = encode_action(step.command, self.scaling)
        return Flight(step.command, action, _NO_RAW, obs, PilotKind.BLIND, out.position,
                      out.yaw)  # fmt: skip

    def _idle(self, out: MissionOutput, obs: np.ndarray, gripper: float) -> Flight:
        """Motors at idle, zero rates: on the ground or disarmed."""
        self._flown = PilotKind.OFF
        cmd = CtbrCommand(0.0, NO_RATES, gripper)
        action = encode_action(cmd, self.scaling)
        return Flight(cmd, action, _NO_RAW, obs, PilotKind.OFF, out.position, out.yaw)

    def _fc_armed(self, t: float) -> bool | None:
        """The FC's armed flag from a status sent after the mission asked to arm, else None."""
        s = self.fc_status
        m = self.mission
        if s is None or m.phase == Phase.IDLE or s.t < m.t_armed + FC_STATUS_SETTLE_S:
            return None
        return s.armed

    def _result(
        self,
        t: float,
        phase: Phase,
        flight: Flight,
        est: StateEstimate,
        obj: ObjectEstimate,
        safety: SafetyState,
        events: list[str],
        armed: bool,
        channels: list[int],
        throttle: float,
        mocap: list[PoseSample],
        imu: list[ImuSample],
        gripper_width: float,
    ) -> TickResult:
        cmd, fc = flight.command, self.fc_status
        targets = self.mission.targets
        return TickResult(
            t=t,
            channels=channels,
            gripper=cmd.gripper,
            phase=phase,
            level=self.supervisor.level,
            pilot=flight.pilot,
            estimate=est,
            observation=flight.observation,
            raw_action=flight.raw,
            action=flight.action,
            command=cmd,
            throttle=throttle,
            ote_gain=float(self.ote.gain),
            desired_position=flight.position,
            desired_yaw=flight.yaw,
            reasons=safety.reasons,
            events=events,
            armed=armed,
            mocap=mocap,
            imu=imu,
            object=obj,
            gripper_width=gripper_width,
            battery_v=fc.battery_v if fc is not None else None,
            grasp_point=targets.grasp_point,
            terminal=targets.terminal,
            ote_hover_throttle=float(self.ote.hover_throttle),
            ote_valid=self.ote.valid,
        )
