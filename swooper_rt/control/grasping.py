"""When the grasp has happened, and when the hover is steady enough to start one (pure).

Grasp detection is "held, not pushed": the tracked object must stay within
``grasp_hold_tolerance_m`` of its place between the closed fingers for ``grasp_confirm_s``;
an object swept along by closing fingers moves relative to the gripper and is not a
grasp. Without a tracked object the grasp is timed: fingers closed at the grasp point.
"""

from __future__ import annotations

import math

from swooper_rt.config import MissionConfig
from swooper_rt.estimates import Vec3
from swooper_rt.rotations import rotmat_entries
from swooper_rt.samples import ObjectEstimate, StateEstimate
from swooper_rt.vecmath import dist3, norm3

SPEED_SMOOTHING_S = 0.3
"""Time constant of the speed average used by the hand-over envelope (s)."""


def object_in_body(est: StateEstimate, obj: ObjectEstimate) -> Vec3:
    """The object's position relative to the drone, in body axes (m): ``R^T (p_o - p)``."""
    w, x, y, z = est.quaternion
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotmat_entries(w, x, y, z)
    ox, oy, oz = obj.position
    px, py, pz = est.position
    dx, dy, dz = ox - px, oy - py, oz - pz
    return (
        r00 * dx + r10 * dy + r20 * dz,
        r01 * dx + r11 * dy + r21 * dz,
        r02 * dx + r12 * dy + r22 * dz,
    )


class GraspDetector:
    """Decides, tick by tick, whether the object is held (see module docstring)."""

    def __init__(self, cfg: MissionConfig) -> None:
        self.cfg = cfg
        gx, gy, gz = cfg.grasp_offset_m
        self._held_rel: Vec3 = (-float(gx), -float(gy), -float(gz))
        """Where a grasped object sits relative to the drone, body axes (m)."""
        self._confirm_since: float | None = None
        self._confirm_rel: Vec3 = (0.0, 0.0, 0.0)
        self._close_since: float | None = None

    def reset(self) -> None:
        self._confirm_since = self._close_since = None

    def held(
        self,
        t: float,
        est: StateEstimate,
        obj: ObjectEstimate,
        gripper_width: float,
        grasp_point: Vec3,
    ) -> bool:
        """Whether the grasp is confirmed at ``t``; ``gripper_width`` is the measured width
        (-1 closed, +1 open), ``grasp_point`` the mission's (m, world)."""
        cfg = self.cfg
        closed = gripper_width <= cfg.grasp_closed_width
        if cfg.grasp_detection == "tracked" and obj.valid:
            rel = object_in_body(est, obj)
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
        at_point = dist3(est.position, grasp_point) < cfg.d_dist_m * 2
        if at_point and closed:
            if self._close_since is None:
                self._close_since = t
            return t - self._close_since >= cfg.timed_grasp_s
        self._close_since = None
        return False


class HoverEnvelope:
    """The stable hover a pilot may start from: position error and a smoothed speed (EMA,
    ``SPEED_SMOOTHING_S``) within the mission's activation bounds for ``hover_settle_s``, so
    that estimate noise alone cannot keep the drone out."""

    def __init__(self, cfg: MissionConfig) -> None:
        self.cfg = cfg
        self._speed_ema = 0.0
        self._speed_t: float | None = None
        self._settled_since: float | None = None

    def restart(self) -> None:
        """Forget how long the drone has been inside (a new hover begins)."""
        self._settled_since = None

    def settled(self, t: float, est: StateEstimate, hold: Vec3) -> bool:
        """Whether the drone at ``t`` has been inside the envelope around ``hold`` (m,
        world) for ``hover_settle_s``."""
        cfg = self.cfg
        err = dist3(est.position, hold)
        dt = 0.0 if self._speed_t is None else min(max(t - self._speed_t, 0.0), 0.5)
        self._speed_t = t
        alpha = 1.0 - math.exp(-dt / SPEED_SMOOTHING_S) if dt > 0 else 1.0
        self._speed_ema += alpha * (norm3(est.velocity) - self._speed_ema)
        inside = (
            err < cfg.activation_max_pos_err_m and self._speed_ema < cfg.activation_max_speed_mps
        )
        if not inside:
            self._settled_since = None
            return False
        if self._settled_since is None:
            self._settled_since = t
        return t - self._settled_since >= cfg.hover_settle_s
