"""The runtime mission's APPROACH -> GRASP -> LIFT -> TERMINAL logic, vectorised.

A line-by-line batched copy of :meth:`swooper_rt.control.mission.Mission._transitions`
and ``_grasp_detected`` (tracked object) for the pilot phases, with the same
thresholds read from :class:`~swooper_rt.config.MissionConfig` and the grasp yaw
from :func:`~swooper_rt.control.contract.choose_grasp_yaw`.
``tests/test_training_phases.py`` runs both on the same inputs.
"""

from __future__ import annotations

import math

import numpy as np

from swooper_rt.config import MissionConfig
from swooper_rt.control.contract import choose_grasp_yaw, wrap_angle_batch

APPROACH, GRASP, LIFT, TERMINAL, ABORT = 0, 1, 2, 3, 4


class BatchMission:
    """Phases and desired poses of N grasp episodes (times in s, world frame)."""

    def __init__(self, cfg: MissionConfig, n: int) -> None:
        self.cfg = cfg
        self.n = n
        self.phase = np.zeros(n, dtype=np.int64)
        self.t_phase = np.zeros(n)
        self.confirm_since = np.full(n, np.nan)
        self.confirm_rel = np.zeros((n, 3))
        self.grasp_point = np.zeros((n, 3))
        self.grasp_yaw = np.zeros(n)
        self.terminal = np.zeros((n, 3))
        self.offset = np.asarray(cfg.grasp_offset_m, dtype=float)
        self.terminal_yaw = np.full(n, math.radians(cfg.terminal_yaw_deg))
        """Desired yaw (rad, world) at the terminal point, per episode."""
        self.abort_reason = np.zeros(n, dtype=np.int64)

    def start(
        self,
        idx: np.ndarray,
        t: float,
        object_position: np.ndarray,
        object_yaw: np.ndarray,
        current_yaw: np.ndarray,
        terminal: np.ndarray | None = None,
        terminal_yaw: np.ndarray | None = None,
    ) -> None:
        """Approach starts for episodes ``idx`` (Mission._start_approach); ``terminal``
        (k, 3) m and ``terminal_yaw`` (k,) rad override the config's terminal pose."""
        self.phase[idx] = APPROACH
        self.t_phase[idx] = t
        self.confirm_since[idx] = np.nan
        self.grasp_point[idx] = object_position + self.offset
        self.grasp_yaw[idx] = [
            choose_grasp_yaw(float(o), float(c))
            for o, c in zip(object_yaw, current_yaw, strict=True)
        ]
        off = np.asarray(self.cfg.terminal_offset_m, dtype=float)
        self.terminal[idx] = object_position + off if terminal is None else terminal
        default_yaw = math.radians(self.cfg.terminal_yaw_deg)
        self.terminal_yaw[idx] = default_yaw if terminal_yaw is None else terminal_yaw
        self.abort_reason[idx] = 0

    def desired(self) -> tuple[np.ndarray, np.ndarray]:
        """Desired position (N, 3) and yaw (N,): grasp point until LIFT, then the terminal."""
        lift = self.phase >= LIFT
        pos = np.where(lift[:, None], self.terminal, self.grasp_point)
        yaw = np.where(lift, self.terminal_yaw, self.grasp_yaw)
        return pos, yaw

    def grasp_detected(
        self, t: np.ndarray, pos: np.ndarray, rot: np.ndarray, obj: np.ndarray, width: np.ndarray
    ) -> np.ndarray:
        """Mission._grasp_detected (tracked, upright object), updating the confirmation
        timers: closed, near the grasp point in the body frame, and held there (within
        ``grasp_hold_tolerance_m`` of where it was when the confirmation began)."""
        cfg = self.cfg
        closed = width <= cfg.grasp_closed_width
        rel = np.einsum("nji,nj->ni", rot, obj - pos)
        near = np.linalg.norm(rel + self.offset, axis=1) < cfg.grasp_max_offset_m
        hold = near & closed
        start = hold & np.isnan(self.confirm_since)
        moved = np.linalg.norm(rel - self.confirm_rel, axis=1) > cfg.grasp_hold_tolerance_m
        restart = start | (hold & moved)
        self.confirm_since = np.where(restart, t, self.confirm_since)
        self.confirm_rel = np.where(restart[:, None], rel, self.confirm_rel)
        self.confirm_since = np.where(hold, self.confirm_since, np.nan)
        return hold & (t - self.confirm_since >= cfg.grasp_confirm_s)

    def step(
        self,
        t: np.ndarray,
        pos: np.ndarray,
        yaw: np.ndarray,
        rot: np.ndarray,
        obj: np.ndarray,
        width: np.ndarray,
        active: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """One mission tick for the ``active`` episodes; returns the transitions that happened
        (``approach_done``, ``grasp_detected``, ``lift_done``, ``aborted``; (N,) bool)."""
        cfg = self.cfg
        d_yaw = math.radians(cfg.d_yaw_deg)
        ag = active & ((self.phase == APPROACH) | (self.phase == GRASP))
        self.grasp_point = np.where(ag[:, None], obj + self.offset, self.grasp_point)
        timeout = ag & (self.phase == APPROACH) & (t - self.t_phase > cfg.approach_timeout_s)
        ag = ag & ~timeout
        dist = np.linalg.norm(pos - self.grasp_point, axis=1)
        yaw_err = np.abs(wrap_angle_batch(yaw - self.grasp_yaw))
        approach = ag & (self.phase == APPROACH) & (dist < cfg.d_dist_m) & (yaw_err < d_yaw)
        self.phase = np.where(approach, GRASP, self.phase)
        self.t_phase = np.where(approach, t, self.t_phase)
        detected = self.grasp_detected(t, pos, rot, obj, width)
        detected = ag & detected
        self.confirm_since = np.where(ag, self.confirm_since, np.nan)
        self.phase = np.where(detected, LIFT, self.phase)
        self.t_phase = np.where(detected, t, self.t_phase)
        grasp_timeout = ag & ~detected & (self.phase == GRASP)
        grasp_timeout &= t - self.t_phase > cfg.grasp_timeout_s
        lift = active & (self.phase == LIFT) & ~detected
        dist_t = np.linalg.norm(pos - self.terminal, axis=1)
        yaw_t = np.abs(wrap_angle_batch(yaw - self.terminal_yaw))
        obj_ok = np.linalg.norm(obj - pos, axis=1) < cfg.d_obj_m
        lift_done = lift & (dist_t < cfg.d_dist_m) & (yaw_t < d_yaw) & obj_ok
        lift_timeout = lift & ~lift_done & (t - self.t_phase > cfg.lift_timeout_s)
        self.phase = np.where(lift_done, TERMINAL, self.phase)
        aborted = timeout | grasp_timeout | lift_timeout
        self.phase = np.where(aborted, ABORT, self.phase)
        self.abort_reason = np.where(timeout, 1, self.abort_reason)
        self.abort_reason = np.where(grasp_timeout, 2, self.abort_reason)
        self.abort_reason = np.where(lift_timeout, 3, self.abort_reason)
        return {
            "approach_done": approach,
            "grasp_detected": detected,
            "lift_done": lift_done,
            "aborted": aborted,
        }
