"""Mission phases and the desired pose the pilots fly (pure).

IDLE -> ARMED -> TAKEOFF -> HOVER -> APPROACH -> GRASP -> LIFT -> TERMINAL -> LAND -> DISARMED,
plus ABORT (fallback hover, then land) (:mod:`swooper_rt.control.phases`). The paper's three
grasp phases map onto the policy's desired pose: APPROACH and GRASP fly to the grasp point
(above the object, at the object's yaw or yaw + pi, whichever is nearer the heading when
the approach starts); once the grasp is detected the desired pose switches to the terminal
point (LIFT). The learned or classical pilot flies APPROACH..LIFT; the fallback controller
flies everything else.

Operator commands (ground link or the HIL autopilot) are accepted or refused by the one
table of :mod:`swooper_rt.control.commands` and applied on the next step. Landings are
:class:`~swooper_rt.control.landing.Landing`; grasp detection and the hand-over envelope
are in :mod:`swooper_rt.control.grasping`. Positions are m, world; yaw rad; times s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from swooper_rt.config import MissionConfig, SafetyConfig
from swooper_rt.control.commands import (
    Command,
    CommandReply,
    OperatorCommand,
    acts_in,
    finite_target,
    table_reply,
)
from swooper_rt.control.contract import choose_grasp_yaw
from swooper_rt.control.grasping import GraspDetector, HoverEnvelope
from swooper_rt.control.landing import Landing
from swooper_rt.control.phases import FLYING_PHASES, PILOT_PHASES, Phase
from swooper_rt.estimates import Vec3
from swooper_rt.geometry import Airspace, grasp_plan, grasp_problem
from swooper_rt.rotations import wrap_angle
from swooper_rt.samples import ObjectEstimate, StateEstimate
from swooper_rt.vecmath import dist3, vec3

RELEASE_BEFORE_TOUCHDOWN_M: Final = 0.35
"""Height above home below which a landing drone opens the gripper (m)."""
ABORT_HOVER_S: Final = 2.0
"""How long an abort hovers where it began before it lands at home (s)."""
STILL: Final[Vec3] = (0.0, 0.0, 0.0)
"""The feed-forward velocity of a setpoint held still (m/s)."""


@dataclass(frozen=True, slots=True)
class MissionOutput:
    """What the mission asks of the pilots this tick.

    ``position`` desired body position (m, world), ``yaw`` (rad), ``velocity`` feed-forward
    velocity for the fallback controller (m/s, world); ``use_pilot``: the policy/classical
    pilot flies (else the fallback); ``armed``: arm switch requested; ``gripper``: width when
    the fallback flies (-1 closed, +1 open); the object's position (m, world) and yaw (rad)
    and the terminal point (m, world) once a grasp has begun."""

    phase: Phase
    position: Vec3
    yaw: float
    velocity: Vec3
    use_pilot: bool
    armed: bool
    gripper: float
    object_position: Vec3 | None = None
    object_yaw: float = 0.0
    terminal: Vec3 | None = None


@dataclass(slots=True)
class Targets:
    """The grasp in progress (m, world; rad): what the approach flies to and where to."""

    grasp_point: Vec3 | None = None
    grasp_yaw: float = 0.0
    table: Vec3 | None = None
    """Where the object stood when the grasp run began: the table is under it."""
    object_position: Vec3 | None = None
    object_yaw: float = 0.0
    terminal: Vec3 | None = None
    override: bool = False
    """The object's pose came with the command, not from mocap."""


def _plus(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


class Mission:
    """The mission state machine. ``auto`` runs arm -> ... -> land without commands (HIL)."""

    def __init__(
        self, cfg: MissionConfig, auto: bool = False, airspace: Airspace | None = None
    ) -> None:
        self.cfg = cfg
        self.auto = auto
        self.airspace = airspace if airspace is not None else Airspace.of(cfg, SafetyConfig())
        """Floor, geofence and reach every grasp is checked against (swooper_rt/geometry.py)."""
        self.phase = Phase.IDLE
        self.t_phase = 0.0
        self.reason = ""
        """Why the mission entered its current phase."""
        self.hold_position: Vec3 = STILL
        self.hold_yaw = 0.0
        self.home: Vec3 = STILL
        """Where the drone armed (m, world): the landing point after a grasp run."""
        self.targets = Targets()
        self.grasped = False
        self.lift_done = False
        self.t_armed = -math.inf
        self._pending: list[OperatorCommand] = []
        self._events: list[str] = []
        self._landing: Landing | None = None
        self._grasp = GraspDetector(cfg)
        self._envelope = HoverEnvelope(cfg)
        self._terminal_override: Vec3 | None = None
        self._fc_armed: bool | None = None
        self._lost_since: float | None = None
        self._grasp_offset = vec3(cfg.grasp_offset_m)
        self._terminal_offset = vec3(cfg.terminal_offset_m)

    # ------------------------------------------------------------------ commands

    def command(
        self, cmd: OperatorCommand, arm_ok: bool = True, arm_reason: str = ""
    ) -> CommandReply:
        """Accept or refuse an operator command given the phase (applied on the next step).
        ``arm_ok``/``arm_reason``: the arming preconditions, read for an arm command."""
        ok, reason = table_reply(cmd, self.phase)
        if ok and acts_in(cmd, self.phase):
            ok, reason = self._preconditions(cmd, arm_ok, arm_reason, reason)
        if ok:
            self._pending.append(cmd)
        return CommandReply(ok, reason, self.phase.value)

    def _preconditions(
        self, cmd: OperatorCommand, arm_ok: bool, arm_reason: str, accepted: str
    ) -> tuple[bool, str]:
        """The command's own checks where the table lets it act."""
        if cmd.kind is Command.ARM and not arm_ok:
            return False, f"arming preconditions not met: {arm_reason}"
        if cmd.kind is Command.TAKEOFF and self._fc_armed is False:
            return False, "flight controller not armed (yet)"
        if cmd.kind is Command.GRASP and cmd.target is not None:
            if not finite_target(cmd):
                return False, "target must be finite"
            why = self.grasp_problem(cmd.target[:3])
            if why:
                return False, f"target refused: {why}"
        return True, accepted

    def _apply_commands(self, t: float, est: StateEstimate, obj: ObjectEstimate) -> None:
        pending, self._pending = self._pending, []
        for cmd in pending:
            if not acts_in(cmd, self.phase):
                continue  # done already, or the phase moved since it was accepted
            kind = cmd.kind
            if kind is Command.KILL:
                self.kill(t, "operator kill")
            elif kind is Command.ARM:
                self._arm(t, est)
            elif kind is Command.DISARM:
                self._enter(Phase.DISARMED, t, "operator disarm")
            elif kind is Command.TAKEOFF:
                self._start_takeoff(t, est)
            elif kind is Command.GRASP:
                self._start_approach(t, est, obj, cmd.target)
            elif kind is Command.LAND:
                self._start_land(t, est, "operator land")
            elif kind is Command.ABORT:
                self.abort(t, est, "operator abort")

    # ------------------------------------------------------------------ from outside

    def abort(self, t: float, est: StateEstimate, reason: str) -> None:
        """Enter ABORT (safety HOLD, a bad pilot action): hover where we are, then land."""
        if self.phase in FLYING_PHASES and self.phase not in (Phase.ABORT, Phase.LAND):
            self.hold_position = est.position
            self.hold_yaw = est.euler[2]
            self._enter(Phase.ABORT, t, reason)

    def land_now(self, t: float, est: StateEstimate, reason: str) -> None:
        """Land from any flying phase (safety LAND). Once the grasp run has begun the
        drone is next to the table and the object: it lands back at home (climbing to
        hover height first), never straight down onto them; so does an abort begun then."""
        if self.phase in FLYING_PHASES and self.phase != Phase.LAND:
            near_table = (
                self.phase in PILOT_PHASES
                or self.phase == Phase.TERMINAL
                # a grasp point exists once the grasp run has begun
                or (self.phase == Phase.ABORT and self.targets.grasp_point is not None)
            )
            self._start_land(t, est, reason, self.home[:2] if near_table else None)

    def kill(self, t: float, reason: str) -> None:
        """Disarm now."""
        if self.phase != Phase.DISARMED:
            self._enter(Phase.DISARMED, t, reason)

    def set_terminal(self, terminal: Sequence[float] | np.ndarray) -> None:
        """Override the terminal point (m, world), e.g. from a HIL scenario."""
        self._terminal_override = vec3(terminal)
        self.targets.terminal = self._terminal_override

    def grasp_problem(self, object_position: Sequence[float] | np.ndarray) -> str | None:
        """Why a grasp of an object at ``object_position`` (m, world) cannot be flown from
        the hover point (floor, geofence, reach), or None."""
        plan = grasp_plan(object_position, self.cfg, self._terminal_override)
        return grasp_problem(self.airspace, plan, self.hold_position)

    def take_events(self) -> list[str]:
        """The phase changes and refusals since the last call, for the log."""
        events, self._events = self._events, []
        return events

    @property
    def reads_arming_check(self) -> bool:
        """Whether :meth:`step`'s ``arm_ok`` is read this tick (IDLE only: where the automatic
        mission may arm), so a caller can skip computing it otherwise."""
        return self.phase == Phase.IDLE

    # ------------------------------------------------------------------ step

    def step(
        self,
        t: float,
        est: StateEstimate,
        obj: ObjectEstimate,
        gripper_width: float,
        arm_ok: bool = True,
        fc_armed: bool | None = None,
    ) -> MissionOutput:
        """Advance the state machine at time ``t`` and return the desired pose.

        ``arm_ok``: the arming preconditions hold (read in IDLE only, where the automatic
        mission arms). ``fc_armed`` is the flight controller's own armed state from a
        status newer than the arm request (None when the driver reports none): take-off
        waits for it, and an FC that disarms itself in flight ends the mission.
        """
        self._fc_armed = fc_armed
        if not self._fc_check(t):
            if self.auto:
                self._autopilot(t, est, arm_ok)
            self._apply_commands(t, est, obj)
            self._transitions(t, est, obj, gripper_width)
        return self.frozen_output(t, est)

    def frozen_output(self, t: float, est: StateEstimate) -> MissionOutput:
        """The desired pose of the current phase at ``t``, without advancing the mission (a
        mocap loss: its estimate-based checks cannot be trusted then)."""
        p, cfg, g = self.phase, self.cfg, self.targets
        armed = p in FLYING_PHASES or p == Phase.ARMED
        gripper = -1.0 if self.grasped and not self.lift_done else 1.0
        if p == Phase.TERMINAL:
            # release the object at the terminal point, half-way through the hold
            gripper = 1.0 if t - self.t_phase > 0.5 * cfg.terminal_hold_s else -1.0
        elif p == Phase.LAND and est.position[2] - self.home[2] < RELEASE_BEFORE_TOUCHDOWN_M:
            gripper = 1.0  # a held object hangs below the skids: let it go before touchdown
        yaw = self.hold_yaw
        velocity = STILL
        use_pilot = False
        if p == Phase.TAKEOFF:
            # climb along a ramp so the fallback does not jump to full thrust
            hx, hy, hz = self.hold_position
            z = min(self.home[2] + cfg.takeoff_speed_mps * (t - self.t_phase), hz)
            position: Vec3 = (hx, hy, z)
            velocity = (0.0, 0.0, cfg.takeoff_speed_mps if z < hz else 0.0)
        elif p in (Phase.HOVER, Phase.TERMINAL, Phase.ABORT):
            position = self.hold_position
        elif p == Phase.LAND:
            assert self._landing is not None
            position, velocity = self._landing.setpoint(t, est)
        elif p in PILOT_PHASES:
            assert g.grasp_point is not None and g.terminal is not None
            use_pilot = True
            if p == Phase.LIFT:
                position, yaw = g.terminal, math.radians(cfg.terminal_yaw_deg)
            else:
                position, yaw = g.grasp_point, g.grasp_yaw
        else:  # IDLE, ARMED, DISARMED
            position, yaw, gripper = est.position, est.euler[2], 1.0
        return MissionOutput(
            p, position, yaw, velocity, use_pilot, armed, gripper,
            g.object_position, g.object_yaw, g.terminal,
        )  # fmt: skip

    def _enter(self, phase: Phase, t: float, reason: str) -> None:
        if phase != self.phase:
            self._events.append(f"phase {self.phase.value} -> {phase.value}: {reason}")
            self.phase = phase
            self.t_phase = t
            self.reason = reason

    def _fc_check(self, t: float) -> bool:
        """React to the FC's own armed state; True when the mission ended here."""
        if self._fc_armed is not False:
            return False
        if self.phase == Phase.ARMED and t - self.t_phase > self.cfg.fc_arm_timeout_s:
            self._enter(Phase.DISARMED, t, "flight controller did not arm")
            return True
        if self.phase in FLYING_PHASES:
            self._enter(Phase.DISARMED, t, "flight controller disarmed itself")
            return True
        return False

    def _autopilot(self, t: float, est: StateEstimate, arm_ok: bool) -> None:
        p = self.phase
        if p == Phase.IDLE and arm_ok and not self._pending:
            self.command(OperatorCommand(Command.ARM), arm_ok)
        elif p == Phase.ARMED and t - self.t_phase >= 0.5 and self._fc_armed is not False:
            self.command(OperatorCommand(Command.TAKEOFF))
        elif p == Phase.HOVER and self._envelope.settled(t, est, self.hold_position):
            self.command(OperatorCommand(Command.GRASP))

    def _arm(self, t: float, est: StateEstimate) -> None:
        self.home = est.position
        self.hold_yaw = est.euler[2]
        self.grasped = self.lift_done = False
        self.t_armed = t
        self._enter(Phase.ARMED, t, "operator arm")

    def _start_takeoff(self, t: float, est: StateEstimate) -> None:
        self.home = est.position
        x, y, _ = est.position
        self.hold_position = (
            x, y, max(self.cfg.ground_height_m + self.cfg.hover_height_m, self.home[2] + 0.2)
        )  # fmt: skip
        self.hold_yaw = est.euler[2]
        self._envelope.restart()
        self._enter(Phase.TAKEOFF, t, "take off")

    def _start_approach(
        self,
        t: float,
        est: StateEstimate,
        obj: ObjectEstimate,
        target: tuple[float, float, float, float] | None,
    ) -> None:
        if target is not None:
            pos, yaw = vec3(target[:3]), float(target[3])
            self.targets.override = True
        elif obj.valid:
            pos, yaw = obj.position, obj.yaw
            self.targets.override = False
        else:
            self._events.append("grasp refused: object not tracked")
            return
        why = self.grasp_problem(pos)
        if why:
            self._events.append(f"grasp refused: {why}")
            return
        g = self.targets
        g.table = g.object_position = pos
        g.object_yaw = yaw
        g.grasp_yaw = choose_grasp_yaw(yaw, est.euler[2])
        g.grasp_point = _plus(pos, self._grasp_offset)
        if self._terminal_override is not None:
            g.terminal = self._terminal_override
        else:
            g.terminal = _plus(pos, self._terminal_offset)
        self._grasp.reset()
        self._enter(Phase.APPROACH, t, "policy active: approach")

    def _start_land(
        self, t: float, est: StateEstimate, reason: str, xy: Sequence[float] | None = None
    ) -> None:
        """Land: first fly level to ``xy`` (m, world; default: straight down), then descend."""
        target = None if xy is None else (float(xy[0]), float(xy[1]))
        self._landing = Landing(self.cfg, est.position, self.home, target)
        self.hold_yaw = est.euler[2]
        self._enter(Phase.LAND, t, reason)

    def _transitions(
        self, t: float, est: StateEstimate, obj: ObjectEstimate, gripper_width: float
    ) -> None:
        p, cfg = self.phase, self.cfg
        if p == Phase.TAKEOFF:
            if abs(est.position[2] - self.hold_position[2]) < 0.1:
                self._enter(Phase.HOVER, t, "reached hover height")
        elif p in (Phase.APPROACH, Phase.GRASP):
            self._grasp_run(t, est, obj, gripper_width)
        elif p == Phase.LIFT:
            self._lift(t, est, obj)
        elif p == Phase.TERMINAL:
            if t - self.t_phase >= cfg.terminal_hold_s:
                # the object was released over the terminal point: land clear of it, at home
                self._start_land(t, est, "terminal hold done, landing at home", self.home[:2])
        elif p == Phase.HOVER and self.auto and t - self.t_phase > cfg.hover_timeout_s:
            self._start_land(t, est, "hover timeout: no grasp started", self.home[:2])
        elif p == Phase.ABORT:
            if t - self.t_phase >= ABORT_HOVER_S:
                self._start_land(t, est, "abort: hover done, landing at home", self.home[:2])
        elif p == Phase.LAND:
            assert self._landing is not None
            if self._landing.progress(t, est):
                self._enter(Phase.DISARMED, t, "touchdown")

    def _grasp_run(
        self, t: float, est: StateEstimate, obj: ObjectEstimate, gripper_width: float
    ) -> None:
        """APPROACH and GRASP: follow the object, approach done, grasp detected, timeouts."""
        p, cfg, g = self.phase, self.cfg, self.targets
        assert g.grasp_point is not None
        if obj.valid and not g.override:
            why = self.grasp_problem(obj.position)
            if why and not self.grasped:
                self.abort(t, est, f"object moved out of reach: {why}")
                return
            g.object_position = obj.position
            g.grasp_point = _plus(g.object_position, self._grasp_offset)
            if math.degrees(obj.tilt) > cfg.object_tilt_abort_deg and not self.grasped:
                self.abort(t, est, "object knocked over")
                return
        if t - self.t_phase > cfg.approach_timeout_s and p == Phase.APPROACH:
            self.abort(t, est, "approach timeout")
            return
        dist = dist3(est.position, g.grasp_point)
        yaw_err = abs(wrap_angle(est.euler[2] - g.grasp_yaw))
        if p == Phase.APPROACH and dist < cfg.d_dist_m and yaw_err < math.radians(cfg.d_yaw_deg):
            self._enter(Phase.GRASP, t, f"approach done ({dist:.3f} m)")
        if self._grasp.held(t, est, obj, gripper_width, g.grasp_point):
            self.grasped = True
            self._enter(Phase.LIFT, t, "grasp detected")
        elif self.phase == Phase.GRASP and t - self.t_phase > cfg.grasp_timeout_s:
            self.abort(t, est, "grasp timeout")

    def _lift(self, t: float, est: StateEstimate, obj: ObjectEstimate) -> None:
        """LIFT: carry to the terminal point; a tracked object left behind aborts."""
        cfg, g = self.cfg, self.targets
        assert g.terminal is not None
        dist = dist3(est.position, g.terminal)
        yaw_err = abs(wrap_angle(est.euler[2] - math.radians(cfg.terminal_yaw_deg)))
        obj_ok = (not obj.valid) or dist3(obj.position, est.position) < cfg.d_obj_m
        if not obj_ok and cfg.grasp_detection == "tracked":
            if self._lost_since is None:
                self._lost_since = t
            if t - self._lost_since > cfg.grasp_lost_s:
                self.grasped = False
                self.abort(t, est, "grasp lost: object not with the drone")
                return
        else:
            self._lost_since = None
        if dist < cfg.d_dist_m and yaw_err < math.radians(cfg.d_yaw_deg) and obj_ok:
            self.lift_done = True
            self.hold_position = g.terminal
            self.hold_yaw = math.radians(cfg.terminal_yaw_deg)
            self._enter(Phase.TERMINAL, t, "at terminal point")
        elif t - self.t_phase > cfg.lift_timeout_s:
            self.abort(t, est, "lift timeout")
