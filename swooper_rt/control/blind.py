"""The blind descent: down to the ground without mocap, on the IMU alone (pure).

Flown at BLIND_DESCENT on the dead-reckoned attitude, velocity and position of
:class:`~swooper_rt.estimation.inertial.InertialTracker`, in three stages:

1. **brake**: height held, the horizontal speed braked at ``BRAKE_GAIN`` (tilt up to
   ``MAX_TILT_DEG``) until it is below ``BRAKED_MPS`` (at most ``BRAKE_MAX_S``): a drone
   losing mocap mid-swoop is low and fast next to the table, and sinking while it braked
   put it on the table's edge;
2. **clear**: at that height, level, to the nearest spot clear of the table (it stands
   under the object's last known place: within ``safety.blind_clearance_m`` of it
   horizontally the drone would come down on it) and, when the gripper held something, of
   where it let go (``DROP_CLEARANCE_M``: the object falls below the drone);
3. **sink** over that spot, a soft hold on it (the dead-reckoned position drifts): at
   twice ``safety.blind_descent_mps`` while the dead-reckoned height above home is over
   ``FAST_SINK_ABOVE_M``, then at that speed (the dead reckoning drifts by a few cm per
   second, so the shorter the descent, the nearer the spot it lands).

A held object is let go once braked: hanging below the skids it touches the ground first,
and a touchdown read from it cut the motors a body height up. The vertical loop is a PI
on vertical speed (the integral absorbs a thrust model still wrong by tens of percent,
e.g. OTE not yet converged at take-off). It is over on touchdown (an impact spike once
the dead-reckoned height is within ``TOUCHDOWN_HEIGHT_M`` of home, or resting: not moving
vertically for 1 s of sinking) or at ``safety.blind_descent_max_s``. Positions m, world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Final

from swooper_rt.config import GeofenceConfig, SafetyConfig
from swooper_rt.control.fallback import attitude_error, desired_axes, limit_tilt
from swooper_rt.estimates import Vec3
from swooper_rt.estimation.inertial import InertialTracker
from swooper_rt.frames import GRAVITY
from swooper_rt.rotations import rotmat_entries
from swooper_rt.samples import CtbrCommand
from swooper_rt.vecmath import clamp

BRAKE_GAIN: Final = 2.5
"""1/s: horizontal braking, acceleration = -gain * inertial velocity."""
BRAKE_MAX_MPS2: Final = 4.0
"""Largest horizontal acceleration commanded (m/s^2)."""
MAX_TILT_DEG: Final = 25.0
"""Tilt limit of the thrust vector (deg)."""
BRAKED_MPS: Final = 0.15
"""Braking ends below this horizontal inertial speed (m/s), or after ``BRAKE_MAX_S``."""
BRAKE_MAX_S: Final = 1.5
CLEAR_SPEED_MPS: Final = 0.5
"""Speed of the level move to the clear spot (m/s)."""
CLEAR_GAIN: Final = 1.5
"""1/s: position gain of the move to the clear spot (and, softened, of the hold there)."""
VELOCITY_GAIN: Final = 2.5
"""1/s: horizontal velocity gain while moving or holding."""
HOLD_POSITION_GAIN: Final = 0.5
"""1/s: position gain of the hold over the spot while sinking."""
CLEARED_M: Final = 0.05
"""The move ends this close to the spot (m) and slower than ``BRAKED_MPS``."""
CLEAR_MAX_S: Final = 4.0
"""Longest level move (s): the dead-reckoned position drifts, sinking is the aim."""
DROP_CLEARANCE_M: Final = 0.3
"""Horizontal distance kept from where a held object was let go (m)."""
TOUCHDOWN_HEIGHT_M: Final = 0.4
"""An impact counts as touchdown only this close above home (dead-reckoned, m); higher
it is a hit (the table, the object), and resting on what was hit ends the descent."""
FAST_SINK_ABOVE_M: Final = 0.6
"""Above this dead-reckoned height over home the descent sinks at twice its speed (m)."""
REST_S: Final = 1.0
"""Not moving vertically this long while sinking is a touchdown (s)."""
VERTICAL_I_GAIN: Final = 1.5
"""1/s: integral gain of the vertical-speed loop."""
VERTICAL_P_GAIN: Final = 2.0
"""1/s: proportional gain of the vertical-speed loop."""
HEIGHT_GAIN: Final = 1.0
"""1/s: vertical speed per metre below the held height while braking and moving."""
ATTITUDE_GAIN: Final = 6.0
"""1/s: body rate per radian of attitude error."""
MAX_RATE_RADPS: Final = 3.0
FENCE_MARGIN_M: Final = 0.3
"""The clear spot stays this far inside the geofence (m)."""


class Stage(Enum):
    BRAKE = "brake"
    CLEAR = "clear"
    SINK = "sink"


@dataclass(frozen=True, slots=True)
class BlindScene:
    """What the descent knows of the room (m, world; None: not known): home (where it took
    off, clear), where the object stood on its table, the object's last tracked place (it
    may have fallen from there) and the geofence."""

    home: Vec3
    table: Vec3 | None
    last_object: Vec3 | None
    geofence: GeofenceConfig


@dataclass(frozen=True, slots=True)
class BlindStep:
    """One tick of the descent: the command, the stage, and why the descent is over (None:
    going on)."""

    command: CtbrCommand
    stage: Stage
    over: str | None = None


class BlindDescent:
    """See module docstring. :meth:`step` each tick of BLIND_DESCENT; :meth:`reset` once
    the descent is not flown (the next step starts a new one)."""

    def __init__(self, cfg: SafetyConfig, rate_hz: float) -> None:
        self.cfg = cfg
        self.dt = 1.0 / rate_hz
        self._start: float | None = None
        self.stage = Stage.BRAKE
        self._stage_t = 0.0
        self._hold_z = 0.0
        self._spot: tuple[float, float] = (0.0, 0.0)
        self._iz = 0.0
        self._rest = 0.0
        self._gripper = 1.0

    @property
    def active(self) -> bool:
        return self._start is not None

    @property
    def spot(self) -> tuple[float, float]:
        """Where the descent comes down (m, world x, y), once braked."""
        return self._spot

    def reset(self) -> None:
        self._start = None

    def step(self, t: float, ins: InertialTracker, gripper: float, scene: BlindScene) -> BlindStep:
        """The command at ``t`` (s) from the inertial state ``ins``; ``gripper`` is the width
        last commanded (-1 closed, +1 open)."""
        px, py, _ = ins.position
        vx, vy, vz = ins.velocity
        if self._start is None:
            self._start = self._stage_t = t
            self.stage = Stage.BRAKE
            self._hold_z = ins.height_above(scene.home[2])
            self._iz = 0.0
            self._rest = 0.0
            self._gripper = gripper
        if self.stage == Stage.BRAKE:
            braked = math.hypot(vx, vy) < BRAKED_MPS or t - self._start > BRAKE_MAX_S
            if braked:
                holding = self._gripper < 0.0
                self._gripper = 1.0  # let a held object go before anything touches down
                self._spot = clear_spot((px, py), scene, self.cfg.blind_clearance_m, holding)
                self._enter(Stage.CLEAR, t)
        if self.stage == Stage.CLEAR:
            near = math.hypot(self._spot[0] - px, self._spot[1] - py) < CLEARED_M
            if (near and math.hypot(vx, vy) < BRAKED_MPS) or t - self._stage_t > CLEAR_MAX_S:
                self._enter(Stage.SINK, t)
        ax, ay, vz_want = self._guidance(px, py, ins.height_above(scene.home[2]), vx, vy)
        cmd = self._command(ins, ax, ay, vz_want - vz)
        return BlindStep(cmd, self.stage, self._over(t, ins, scene, vz))

    def _enter(self, stage: Stage, t: float) -> None:
        self.stage = stage
        self._stage_t = t

    def _guidance(
        self, px: float, py: float, height: float, vx: float, vy: float
    ) -> tuple[float, float, float]:
        """Horizontal acceleration (m/s^2) and vertical speed wanted (m/s) by the stage, at
        the dead-reckoned ``height`` above home (m)."""
        if self.stage == Stage.BRAKE:
            ax, ay = -BRAKE_GAIN * vx, -BRAKE_GAIN * vy
        else:
            gain = CLEAR_GAIN if self.stage == Stage.CLEAR else HOLD_POSITION_GAIN
            wx, wy = gain * (self._spot[0] - px), gain * (self._spot[1] - py)
            n = math.hypot(wx, wy)
            if n > CLEAR_SPEED_MPS:
                wx, wy = wx * CLEAR_SPEED_MPS / n, wy * CLEAR_SPEED_MPS / n
            ax, ay = VELOCITY_GAIN * (wx - vx), VELOCITY_GAIN * (wy - vy)
        n = math.hypot(ax, ay)
        if n > BRAKE_MAX_MPS2:
            ax, ay = ax * BRAKE_MAX_MPS2 / n, ay * BRAKE_MAX_MPS2 / n
        if self.stage == Stage.SINK:
            fast = height > FAST_SINK_ABOVE_M
            vz_want = -self.cfg.blind_descent_mps * (2.0 if fast else 1.0)
        else:
            vz_want = clamp(HEIGHT_GAIN * (self._hold_z - height), -0.3, 0.3)
        return ax, ay, vz_want

    def _command(self, ins: InertialTracker, ax: float, ay: float, vz_err: float) -> CtbrCommand:
        """Collective thrust and body rates for the horizontal acceleration ``(ax, ay)`` and
        the vertical-speed error (m/s), on the inertial attitude."""
        self._iz = clamp(self._iz + VERTICAL_I_GAIN * vz_err * self.dt, -4.0, 4.0)
        az = clamp(GRAVITY + VERTICAL_P_GAIN * vz_err + self._iz, 0.4 * GRAVITY, 1.2 * GRAVITY)
        ax, ay, az = limit_tilt(ax, ay, az, math.tan(math.radians(MAX_TILT_DEG)))
        w, x, y, z = ins.quaternion
        r = rotmat_entries(w, x, y, z)
        thrust = ax * r[2] + ay * r[5] + az * r[8]
        inv = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
        yaw = math.atan2(r[3], r[0])
        xx, xy, xz, yx, yy, yz = desired_axes(ax * inv, ay * inv, az * inv, yaw)
        zx, zy, zz = ax * inv, ay * inv, az * inv
        e = attitude_error(r, (xx, yx, zx, xy, yy, zy, xz, yz, zz))
        rates = tuple(
            clamp(-ATTITUDE_GAIN * v, -MAX_RATE_RADPS, MAX_RATE_RADPS) if math.isfinite(v) else 0.0
            for v in e
        )
        return CtbrCommand(thrust, rates, self._gripper)

    def _over(self, t: float, ins: InertialTracker, scene: BlindScene, vz: float) -> str | None:
        """Why the descent ends at ``t``, or None."""
        sinking = self.stage == Stage.SINK
        resting = sinking and abs(vz) < 0.08 and t - self._stage_t > REST_S
        self._rest = self._rest + self.dt if resting else 0.0
        assert self._start is not None
        low = ins.height_above(scene.home[2]) < TOUCHDOWN_HEIGHT_M
        if (sinking and ins.impact and low) or self._rest > REST_S:
            return "touchdown"
        # no time limit from the dead-reckoned height: it cannot tell the height well enough
        # to cut the motors in the air; touchdown detection ends the descent
        if t - self._start > self.cfg.blind_descent_max_s:
            return "time limit"
        return None


def clear_spot(
    at: tuple[float, float], scene: BlindScene, clearance: float, dropped: bool
) -> tuple[float, float]:
    """The spot (m, world x, y) near ``at`` to come down on: ``clearance`` from the table
    (under where the object stood), ``DROP_CLEARANCE_M`` from the object's last tracked place
    and, when an object was ``dropped`` at ``at``, from there too; each circle the spot lies
    in pushes it out radially (from a circle's centre: away from the table, or toward home),
    and the geofence holds it."""
    keep_out: list[tuple[float, float, float]] = []
    if scene.table is not None:
        keep_out.append((scene.table[0], scene.table[1], clearance))
    if scene.last_object is not None:
        keep_out.append((scene.last_object[0], scene.last_object[1], DROP_CLEARANCE_M))
    if dropped:
        keep_out.append((at[0], at[1], DROP_CLEARANCE_M))
    x, y = at
    lo, hi = scene.geofence.min, scene.geofence.max
    for _ in range(3):  # a push out of one circle may land in another
        for cx, cy, r in keep_out:
            dx, dy = x - cx, y - cy
            d = math.hypot(dx, dy)
            if d >= r:
                continue
            if d < 1e-3:  # on the centre: away from the table, or toward home (clear)
                dx, dy = _away(cx, cy, scene)
                d = 1.0
            x, y = cx + r * dx / d, cy + r * dy / d
        x = clamp(x, lo[0] + FENCE_MARGIN_M, hi[0] - FENCE_MARGIN_M)
        y = clamp(y, lo[1] + FENCE_MARGIN_M, hi[1] - FENCE_MARGIN_M)
    return (x, y)


def _away(x: float, y: float, scene: BlindScene) -> tuple[float, float]:
    """A unit direction (x, y) from ``(x, y)``: away from the table's middle, or toward home
    when on it or when no table is known, else +x."""
    for (ax, ay), sign in (((scene.table or (x, y))[:2], 1.0), (scene.home[:2], -1.0)):
        dx, dy = sign * (x - ax), sign * (y - ay)
        d = math.hypot(dx, dy)
        if d >= 1e-3:
            return dx / d, dy / d
    return 1.0, 0.0
