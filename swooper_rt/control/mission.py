"""Mission phases and the desired pose the pilots fly (pure).

IDLE -> ARMED -> TAKEOFF -> HOVER -> APPROACH -> GRASP -> LIFT -> TERMINAL -> LAND -> DISARMED,
plus ABORT (fallback hover, then land). The paper's three grasp phases map onto
the policy's desired pose: APPROACH and GRASP fly to the grasp point (above the
object, at the object's yaw or yaw + pi, whichever is nearer the heading when
the approach starts); once the grasp is detected the desired pose switches to
the terminal point (LIFT). The learned or classical pilot flies
APPROACH..LIFT; the fallback controller flies everything else.

Operator commands (ground link or HIL autopilot): ``arm``, ``takeoff``,
``grasp`` (optional target override), ``abort``, ``land``, ``disarm``, ``kill``.
Each is accepted or rejected with a reason given the current phase.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Final

import numpy as np

from swooper_rt.config import MissionConfig, SafetyConfig
from swooper_rt.control.contract import choose_grasp_yaw
from swooper_rt.control.fallback import ZERO3_F
from swooper_rt.estimates import Vec3, _FloatVectors
from swooper_rt.estimation.rotations import rotmat_entries, wrap_angle
from swooper_rt.geometry import Airspace, grasp_plan, grasp_problem
from swooper_rt.samples import ObjectEstimate, StateEstimate
from swooper_rt.vecmath import dist2, dist3, norm3, vec3

RELEASE_BEFORE_TOUCHDOWN_M: Final = 0.35
"""Height above home below which a landing drone opens the gripper (m)."""
CARROT_M: Final = 0.2
"""How far ahead of the drone the travel setpoint runs on return flights (m)."""
SPEED_SMOOTHING_S: Final = 0.3
"""Time constant of the speed average used by the hand-over envelope (s)."""


class Phase(Enum):
    IDLE = "IDLE"
    ARMED = "ARMED"
    TAKEOFF = "TAKEOFF"
    HOVER = "HOVER"
    APPROACH = "APPROACH"
    GRASP = "GRASP"
    LIFT = "LIFT"
    TERMINAL = "TERMINAL"
    LAND = "LAND"
    DISARMED = "DISARMED"
    ABORT = "ABORT"


# tuples, not sets: a membership test compares the members by identity, where a set would
# hash the phase through Enum.__hash__ (a Python function, several times a tick)
PILOT_PHASES: Final = (Phase.APPROACH, Phase.GRASP, Phase.LIFT)
FLYING_PHASES: Final = (
    Phase.TAKEOFF, Phase.HOVER, Phase.APPROACH, Phase.GRASP, Phase.LIFT, Phase.TERMINAL,
    Phase.LAND, Phase.ABORT,
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    name: str
    target: tuple[float, float, float, float] | None = None
    """For ``grasp``: object position override (m, world) and yaw (rad)."""


@dataclass(frozen=True, slots=True)
class CommandReply:
    accepted: bool
    reason: str
    phase: str


class MissionOutput(_FloatVectors):
    """What the mission asks of the pilots this tick.

    ``position_f``: desired body position (m, world) and ``velocity_f``: feed-forward
    velocity for the fallback controller (m/s, world), as floats; ``position`` and
    ``velocity`` are the same as read-only arrays, built on first read (the constructor
    takes any 3-sequence or array). ``use_pilot``: the policy/classical pilot flies (else
    the fallback); ``armed``: arm switch requested; ``gripper``: width when the fallback
    flies (-1 closed, +1 open)."""

    phase: Phase
    position_f: Vec3
    yaw: float  # desired yaw, rad
    velocity_f: Vec3
    use_pilot: bool
    armed: bool
    gripper: float
    object_position: np.ndarray | None
    object_yaw: float
    terminal: np.ndarray | None
    events: list[str]

    def __init__(
        self,
        phase: Phase,
        position: Sequence[float] | np.ndarray,
        yaw: float,
        velocity: Sequence[float] | np.ndarray,
        use_pilot: bool,
        armed: bool,
        gripper: float,
        object_position: np.ndarray | None = None,
        object_yaw: float = 0.0,
        terminal: np.ndarray | None = None,
        events: list[str] | None = None,
    ) -> None:
        self.phase = phase
        self.position_f = vec3(position)
        self.yaw = yaw
        self.velocity_f = vec3(velocity)
        self.use_pilot = use_pilot
        self.armed = armed
        self.gripper = gripper
        self.object_position = object_position
        self.object_yaw = object_yaw
        self.terminal = terminal
        self.events = [] if events is None else events
        self._arrays = [None, None]

    @property
    def position(self) -> np.ndarray:
        return self._array(0, self.position_f)

    @property
    def velocity(self) -> np.ndarray:
        return self._array(1, self.velocity_f)


@dataclass(slots=True)
class _Targets:
    grasp_point: np.ndarray | None = None
    grasp_yaw: float = 0.0
    object_position: np.ndarray | None = None
    object_yaw: float = 0.0
    terminal: np.ndarray | None = None
    override: bool = False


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
        self.hold_position = np.zeros(3)
        self.hold_yaw = 0.0
        self.home = np.zeros(3)
        self.targets = _Targets()
        self.grasped = False
        self.lift_done = False
        self.t_grasp: float | None = None
        self.reason = ""
        self._pending: list[OperatorCommand] = []
        self._confirm_since: float | None = None
        self._settled_since: float | None = None
        self._close_since: float | None = None
        self._events: list[str] = []
        self._land_from = np.zeros(3)
        self._climb_xy: np.ndarray | None = None
        self._descent_t0: float | None = None
        self._still_since: float | None = None
        self._gripper = 1.0
        self._terminal_override: np.ndarray | None = None
        self._speed_ema = 0.0
        self._speed_t: float | None = None
        self._fc_armed: bool | None = None
        self._confirm_rel: Vec3 = ZERO3_F
        self._lost_since: float | None = None
        self.t_armed = -math.inf
        self._grasp_offset = np.asarray(cfg.grasp_offset_m, dtype=float)
        gx, gy, gz = cfg.grasp_offset_m
        self._held_rel = (-float(gx), -float(gy), -float(gz))
        """Where a grasped object sits relative to the drone, body axes (m): minus the offset."""

    # ------------------------------------------------------------------ commands

    def command(
        self, cmd: OperatorCommand, arm_ok: bool = True, arm_reason: str = ""
    ) -> CommandReply:
        """Accept or reject an operator command given the phase (applied on the next step)."""
        ok, reason = self._check(cmd, arm_ok, arm_reason)
        if ok:
            self._pending.append(cmd)
        return CommandReply(ok, reason, self.phase.value)

    def _check(self, cmd: OperatorCommand, arm_ok: bool, arm_reason: str) -> tuple[bool, str]:
        p = self.phase
        if cmd.name == "kill":
            return True, "kill: disarm now"
        if cmd.name == "arm":
            if p == Phase.ARMED:
                return True, "already armed"
            if p not in (Phase.IDLE, Phase.DISARMED):
                return False, f"cannot arm in {p.value}"
            if not arm_ok:
                return False, f"arming preconditions not met: {arm_reason}"
            return True, "arming"
        if cmd.name == "disarm":
            if p in (Phase.IDLE, Phase.DISARMED):
                return True, "already disarmed"
            if p != Phase.ARMED:
                return False, f"refusing to disarm in flight ({p.value}); use land or kill"
            return True, "disarming"
        if cmd.name == "takeoff":
            if p in (Phase.TAKEOFF, Phase.HOVER):
                return True, f"already {p.value}"
            if p != Phase.ARMED:
                return False, f"takeoff needs ARMED, phase is {p.value}"
            if self._fc_armed is False:
                return False, "flight controller not armed (yet)"
            return True, "taking off"
        if cmd.name == "grasp":
            if p in (Phase.APPROACH, Phase.GRASP) and cmd.target is None:
                return True, f"already {p.value}"
            if p != Phase.HOVER:
                return False, f"grasp needs HOVER, phase is {p.value}"
            if cmd.target is not None and not all(math.isfinite(v) for v in cmd.target):
                return False, "target must be finite"
            if cmd.target is not None:
                why = self.grasp_problem(cmd.target[:3])
                if why:
                    return False, f"target refused: {why}"
            return True, "grasp requested"
        if cmd.name == "land":
            if p == Phase.LAND:
                return True, "already landing"
            if p not in FLYING_PHASES:
                return False, f"not flying ({p.value})"
            return True, "landing"
        if cmd.name == "abort":
            if p == Phase.ABORT:
                return True, "already aborting"
            if p not in FLYING_PHASES or p == Phase.LAND:
                return False, f"nothing to abort in {p.value}"
            return True, "aborting"
        return False, f"unknown command {cmd.name!r}"

    # ------------------------------------------------------------------ step

    def _enter(self, phase: Phase, t: float, reason: str) -> None:
        if phase != self.phase:
            self._events.append(f"phase {self.phase.value} -> {phase.value}: {reason}")
            self.phase = phase
            self.t_phase = t
            self.reason = reason

    def abort(self, t: float, est: StateEstimate, reason: str) -> None:
        """Enter ABORT from outside (safety supervisor): hover where we are, then land."""
        if self.phase in FLYING_PHASES and self.phase not in (Phase.ABORT, Phase.LAND):
            self.hold_position = np.array(est.position_f)
            self.hold_yaw = est.euler_f[2]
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
        if self.phase != Phase.DISARMED:
            self._enter(Phase.DISARMED, t, reason)

    def _start_land(
        self, t: float, est: StateEstimate, reason: str, xy: np.ndarray | None = None
    ) -> None:
        """Land: first fly level to ``xy`` (default: straight down), then descend."""
        self._land_from = np.array(est.position_f)
        self._climb_xy = None
        if xy is not None and dist2(est.position_f, xy) > 0.15:
            # travel to the landing point at hover height at least: low, it would sweep
            # through whatever is near (the table, the object)
            self._land_from[:2] = xy
            safe_z = self.cfg.ground_height_m + self.cfg.hover_height_m
            self._land_from[2] = max(est.position_f[2], safe_z)
            self._climb_xy = np.array(est.position_f[:2])
        self._descent_t0 = None
        self._still_since = None
        self.hold_yaw = est.euler_f[2]
        self._enter(Phase.LAND, t, reason)

    def _land_z(self, t: float) -> float:
        if self._descent_t0 is None:
            return float(self._land_from[2])
        return max(
            float(self._land_from[2]) - self.cfg.land_speed_mps * (t - self._descent_t0),
            float(self.home[2]) - 0.2,  # aim below the ground so the descent finishes
        )

    def _land_progress(self, t: float, est: StateEstimate) -> None:
        """Start the descent over the landing point; detect touchdown (on any surface)."""
        cfg = self.cfg
        if self._descent_t0 is None:
            if self._climb_xy is not None and est.position_f[2] >= self._land_from[2] - 0.1:
                self._climb_xy = None  # high enough: now travel
            if dist2(est.position_f, self._land_from) < 0.15:
                self._descent_t0 = t
            return
        z_des = self._land_z(t)
        on_ground = est.position_f[2] <= self.home[2] + cfg.land_touchdown_height_m
        blocked = z_des < est.position_f[2] - 0.15  # commanded well below, not moving: resting
        if (on_ground or blocked) and abs(est.velocity_f[2]) < 0.1:
            if self._still_since is None:
                self._still_since = t
            if on_ground or t - self._still_since >= 0.5:
                self._enter(Phase.DISARMED, t, "touchdown")
        else:
            self._still_since = None

    def _apply_commands(self, t: float, est: StateEstimate, obj: ObjectEstimate) -> None:
        pending, self._pending = self._pending, []
        for cmd in pending:
            p = self.phase
            if cmd.name == "kill":
                self.kill(t, "operator kill")
            elif cmd.name == "arm" and p in (Phase.IDLE, Phase.DISARMED):
                self.home = np.array(est.position_f)
                self.hold_yaw = est.euler_f[2]
                self.grasped = self.lift_done = False
                self.t_grasp = None
                self.t_armed = t
                self._enter(Phase.ARMED, t, "operator arm")
            elif cmd.name == "disarm" and p == Phase.ARMED:
                self._enter(Phase.DISARMED, t, "operator disarm")
            elif cmd.name == "takeoff" and p == Phase.ARMED:
                self._start_takeoff(t, est)
            elif cmd.name == "grasp" and p == Phase.HOVER:
                self._start_approach(t, est, obj, cmd.target)
            elif cmd.name == "land" and p in FLYING_PHASES and p != Phase.LAND:
                self._start_land(t, est, "operator land")
            elif cmd.name == "abort" and p in FLYING_PHASES and p not in (Phase.ABORT, Phase.LAND):
                self.abort(t, est, "operator abort")

    def _start_takeoff(self, t: float, est: StateEstimate) -> None:
        self.home = np.array(est.position_f)
        x, y, _ = est.position_f
        self.hold_position = np.array([x, y, self.cfg.ground_height_m + self.cfg.hover_height_m])
        if self.hold_position[2] < self.home[2] + 0.2:
            self.hold_position[2] = self.home[2] + 0.2
        self.hold_yaw = est.euler_f[2]
        self._settled_since = None
        self._enter(Phase.TAKEOFF, t, "take off")

    def _start_approach(
        self,
        t: float,
        est: StateEstimate,
        obj: ObjectEstimate,
        target: tuple[float, float, float, float] | None,
    ) -> bool:
        if target is not None:
            pos, yaw = np.array(target[:3], dtype=float), float(target[3])
            self.targets.override = True
        elif obj.valid:
            pos, yaw = np.array(obj.position_f), obj.yaw
            self.targets.override = False
        else:
            self._events.append("grasp refused: object not tracked")
            return False
        why = self.grasp_problem(pos)
        if why:
            self._events.append(f"grasp refused: {why}")
            return False
        g = self.targets
        g.object_position = pos
        g.object_yaw = yaw
        g.grasp_yaw = choose_grasp_yaw(yaw, est.euler_f[2])
        g.grasp_point = pos + np.asarray(self.cfg.grasp_offset_m)
        if self._terminal_override is not None:
            g.terminal = self._terminal_override.copy()
        else:
            g.terminal = pos + np.asarray(self.cfg.terminal_offset_m)
        self._confirm_since = self._close_since = None
        self._enter(Phase.APPROACH, t, "policy active: approach")
        return True

    def grasp_problem(self, object_position: Sequence[float] | np.ndarray) -> str | None:
        """Why a grasp of an object at ``object_position`` (m, world) cannot be flown from
        the hover point (floor, geofence, reach), or None."""
        terminal = self._terminal_override
        plan = grasp_plan(object_position, self.cfg, None if terminal is None else terminal)
        return grasp_problem(self.airspace, plan, vec3(self.hold_position))

    def set_terminal(self, terminal: np.ndarray) -> None:
        """Override the terminal point (world, m), e.g. from a HIL scenario."""
        self._terminal_override = np.asarray(terminal, dtype=float).copy()
        self.targets.terminal = self._terminal_override.copy()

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
        self._events = []
        self._fc_armed = fc_armed
        if self._fc_check(t):
            return self._output(t, est)
        if self.auto:
            self._autopilot(t, est, obj, arm_ok)
        self._apply_commands(t, est, obj)
        self._transitions(t, est, obj, gripper_width)
        return self._output(t, est)

    @property
    def reads_arming_check(self) -> bool:
        """Whether :meth:`step`'s ``arm_ok`` is read this tick (IDLE only: where the automatic
        mission may arm), so a caller can skip computing it otherwise."""
        return self.phase == Phase.IDLE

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

    def _autopilot(self, t: float, est: StateEstimate, obj: ObjectEstimate, arm_ok: bool) -> None:
        p = self.phase
        if p == Phase.IDLE and arm_ok and not self._pending:
            self.command(OperatorCommand("arm"), arm_ok)
        elif p == Phase.ARMED and t - self.t_phase >= 0.5 and self._fc_armed is not False:
            self.command(OperatorCommand("takeoff"))
        elif p == Phase.HOVER and self._settled(t, est):
            self.command(OperatorCommand("grasp"))

    def _settled(self, t: float, est: StateEstimate) -> bool:
        """In the hand-over envelope for ``hover_settle_s``: position error and a smoothed
        speed (EMA, 0.3 s) within bounds, so estimate noise alone cannot keep it out."""
        err = dist3(est.position_f, self.hold_position)
        dt = 0.0 if self._speed_t is None else min(max(t - self._speed_t, 0.0), 0.5)
        self._speed_t = t
        alpha = 1.0 - math.exp(-dt / SPEED_SMOOTHING_S) if dt > 0 else 1.0
        self._speed_ema += alpha * (norm3(est.velocity_f) - self._speed_ema)
        speed = self._speed_ema
        inside = (
            err < self.cfg.activation_max_pos_err_m and speed < self.cfg.activation_max_speed_mps
        )
        if not inside:
            self._settled_since = None
            return False
        if self._settled_since is None:
            self._settled_since = t
        return t - self._settled_since >= self.cfg.hover_settle_s

    def activation_ok(self, t: float, est: StateEstimate) -> bool:
        """True while the drone is in the stable-hover envelope the pilot may start from."""
        return self._settled(t, est)

    def _transitions(
        self, t: float, est: StateEstimate, obj: ObjectEstimate, gripper_width: float
    ) -> None:
        p, cfg, g = self.phase, self.cfg, self.targets
        if p == Phase.TAKEOFF:
            if abs(est.position_f[2] - self.hold_position[2]) < 0.1:
                self._enter(Phase.HOVER, t, "reached hover height")
        elif p in (Phase.APPROACH, Phase.GRASP):
            assert g.grasp_point is not None
            if obj.valid and not g.override:
                why = self.grasp_problem(obj.position_f)
                if why and not self.grasped:
                    self.abort(t, est, f"object moved out of reach: {why}")
                    return
                g.object_position = np.array(obj.position_f)
                g.grasp_point = g.object_position + self._grasp_offset
                if math.degrees(obj.tilt) > cfg.object_tilt_abort_deg and not self.grasped:
                    self.abort(t, est, "object knocked over")
                    return
            if t - self.t_phase > cfg.approach_timeout_s and p == Phase.APPROACH:
                self.abort(t, est, "approach timeout")
                return
            dist = dist3(est.position_f, g.grasp_point)
            yaw_err = abs(wrap_angle(est.euler_f[2] - g.grasp_yaw))
            if (
                p == Phase.APPROACH
                and dist < cfg.d_dist_m
                and yaw_err < math.radians(cfg.d_yaw_deg)
            ):
                self._enter(Phase.GRASP, t, f"approach done ({dist:.3f} m)")
            if self._grasp_detected(t, est, obj, gripper_width):
                self.grasped = True
                self.t_grasp = t
                self._enter(Phase.LIFT, t, "grasp detected")
            elif self.phase == Phase.GRASP and t - self.t_phase > cfg.grasp_timeout_s:
                self.abort(t, est, "grasp timeout")
        elif p == Phase.LIFT:
            assert g.terminal is not None
            dist = dist3(est.position_f, g.terminal)
            yaw_err = abs(wrap_angle(est.euler_f[2] - math.radians(cfg.terminal_yaw_deg)))
            obj_ok = (not obj.valid) or dist3(obj.position_f, est.position_f) < cfg.d_obj_m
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
                self.hold_position = g.terminal.copy()
                self.hold_yaw = math.radians(cfg.terminal_yaw_deg)
                self._enter(Phase.TERMINAL, t, "at terminal point")
            elif t - self.t_phase > cfg.lift_timeout_s:
                self.abort(t, est, "lift timeout")
        elif p == Phase.TERMINAL:
            if t - self.t_phase >= cfg.terminal_hold_s:
                # the object was released over the terminal point: land clear of it, at home
                self._start_land(t, est, "terminal hold done, landing at home", self.home[:2])
        elif p == Phase.HOVER and self.auto and t - self.t_phase > cfg.hover_timeout_s:
            self._start_land(t, est, "hover timeout: no grasp started", self.home[:2])
        elif p == Phase.ABORT:
            if t - self.t_phase >= 2.0:
                self._start_land(t, est, "abort: hover done, landing at home", self.home[:2])
        elif p == Phase.LAND:
            self._land_progress(t, est)

    def _grasp_detected(
        self, t: float, est: StateEstimate, obj: ObjectEstimate, gripper_width: float
    ) -> bool:
        cfg = self.cfg
        closed = gripper_width <= cfg.grasp_closed_width
        assert self.targets.grasp_point is not None
        if cfg.grasp_detection == "tracked" and obj.valid:
            rel = self._object_in_body(est, obj)
            near = dist3(rel, self._held_rel) < cfg.grasp_max_offset_m
            upright = math.degrees(obj.tilt) < cfg.object_tilt_abort_deg
            if near and closed and upright:
                if self._confirm_since is None:
                    self._confirm_since = t
                    self._confirm_rel = rel
                # held, not pushed: the object keeps its place between the fingers
                if dist3(rel, self._confirm_rel) > cfg.grasp_hold_tolerance_m:
                    self._confirm_since, self._confirm_rel = t, rel
                return t - self._confirm_since >= cfg.grasp_confirm_s
            self._confirm_since = None
            return False
        # timed fallback: object not tracked
        at_point = dist3(est.position_f, self.targets.grasp_point) < cfg.d_dist_m * 2
        if at_point and closed:
            if self._close_since is None:
                self._close_since = t
            return t - self._close_since >= cfg.timed_grasp_s
        self._close_since = None
        return False

    def _carrot(self, est: StateEstimate, gx: float, gy: float) -> tuple[float, ...]:
        """A setpoint at most ``CARROT_M`` ahead of the drone toward ``(gx, gy)`` with a
        feed-forward of ``travel_speed_mps``, as ``(x, y, vx, vy)`` (m, m/s, world): return
        flights stay slow and predictable."""
        px, py, _ = est.position_f
        dx, dy = gx - px, gy - py
        n = float(np.hypot(dx, dy))
        if n <= CARROT_M:
            return gx, gy, 0.0, 0.0
        ux, uy = dx / n, dy / n
        speed = self.cfg.travel_speed_mps
        return px + CARROT_M * ux, py + CARROT_M * uy, speed * ux, speed * uy

    @staticmethod
    def _object_in_body(est: StateEstimate, obj: ObjectEstimate) -> Vec3:
        """The object's position relative to the drone, in body axes (m): ``R^T (p_o - p)``."""
        w, x, y, z = est.quaternion_f
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotmat_entries(w, x, y, z)
        ox, oy, oz = obj.position_f
        px, py, pz = est.position_f
        dx, dy, dz = ox - px, oy - py, oz - pz
        return (
            r00 * dx + r10 * dy + r20 * dz,
            r01 * dx + r11 * dy + r21 * dz,
            r02 * dx + r12 * dy + r22 * dz,
        )

    def _output(self, t: float, est: StateEstimate) -> MissionOutput:
        p, cfg, g = self.phase, self.cfg, self.targets
        zero = ZERO3_F  # a setpoint held still: no feed-forward velocity
        armed = p in FLYING_PHASES or p == Phase.ARMED
        gripper = -1.0 if self.grasped and not self.lift_done else 1.0
        if p == Phase.TERMINAL and t - self.t_phase > 0.5 * cfg.terminal_hold_s:
            gripper = 1.0  # release the object at the terminal point
        elif p == Phase.TERMINAL:
            gripper = -1.0
        elif p == Phase.LAND and est.position_f[2] - self.home[2] < RELEASE_BEFORE_TOUCHDOWN_M:
            gripper = 1.0  # a held object hangs below the skids: let it go before touchdown
        if p == Phase.TAKEOFF:
            # climb along a ramp so the fallback does not jump to full thrust
            hx, hy, hz = vec3(self.hold_position)
            climb = cfg.takeoff_speed_mps * (t - self.t_phase)
            z = min(float(self.home[2]) + climb, hz)
            vz = cfg.takeoff_speed_mps if z < hz else 0.0
            out = MissionOutput(
                p, (hx, hy, z), self.hold_yaw, (0.0, 0.0, vz), False, armed, gripper
            )
        elif p in (Phase.HOVER, Phase.TERMINAL, Phase.ABORT):
            out = MissionOutput(p, self.hold_position, self.hold_yaw, zero, False, armed, gripper)
        elif p == Phase.LAND:
            z = self._land_z(t)
            if self._climb_xy is not None:
                x, y = float(self._climb_xy[0]), float(self._climb_xy[1])
                vx = vy = 0.0
            else:
                x, y, vx, vy = self._carrot(
                    est, float(self._land_from[0]), float(self._land_from[1])
                )
            descending = self._descent_t0 is not None and z > self.home[2] - 0.2
            vz = -cfg.land_speed_mps if descending else 0.0
            out = MissionOutput(p, (x, y, z), self.hold_yaw, (vx, vy, vz), False, armed, gripper)
        elif p in PILOT_PHASES:
            assert g.grasp_point is not None and g.terminal is not None
            if p == Phase.LIFT:
                out = MissionOutput(
                    p, g.terminal, math.radians(cfg.terminal_yaw_deg), zero, True, armed, gripper
                )
            else:
                out = MissionOutput(p, g.grasp_point, g.grasp_yaw, zero, True, armed, gripper)
        else:  # IDLE, ARMED, DISARMED
            out = MissionOutput(p, est.position_f, est.euler_f[2], zero, False, armed, 1.0)
        out.object_position = g.object_position
        out.object_yaw = g.object_yaw
        out.terminal = g.terminal
        out.events = self._events
        return out
