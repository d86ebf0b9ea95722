"""The paper's rewards (FACTS 1), vectorised over N environments.

Stage 1, Learning-to-fly::

    r_fly = -l1 |p - p_d| + (1 - exp(l2 (yaw - yaw_d)^2)) - l3 |omega|^2
            - l4 |a_fly - a_fly_prev|            (-10 and end on a safety violation)
            + w_p exp(-|p - p_d|^2 / sigma_p^2)  (precision terms, not in the paper;
            + w_y exp(-(yaw - yaw_d)^2 / sigma_y^2)   weight 0 = off)

Stage 2, Learning-to-grasp: ``l5^i`` on the first completion of phase i
(1 approach, 2 grasp, 3 lift), gripper instruction
``l6 a_gp (0.5 - I{approach done})``, gripper smoothness
``-l7 |a_gp - a_gp_prev|``, -10 on a crash; optionally (not in the paper)
``grasp_speed_w min(|v|, grasp_speed_cap_mps)`` at the grasp event and the swoop-velocity
term ``-swoop_w min(|v - v_s u|, v_s) / v_s`` before it. Norms are Euclidean; yaw errors
are wrapped to [-pi, pi).
"""

from __future__ import annotations

import math

import numpy as np

from swooper_rt.control.contract import wrap_angle_batch
from swooper_rt.training.config import RewardConfig


def fly_reward(
    pos_err: np.ndarray,
    yaw_err: np.ndarray,
    omega: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    w: RewardConfig,
) -> np.ndarray:
    """r_fly (N,) without the crash term, with the optional precision term: ``pos_err``
    (N, 3) m, ``yaw_err`` (N,) rad, ``omega`` (N, 3) rad/s body, actions (N, 5)
    normalised (CTBR = first four)."""
    dist = np.linalg.norm(pos_err, axis=1)
    e = wrap_angle_batch(yaw_err)
    smooth = np.linalg.norm(action[:, :4] - prev_action[:, :4], axis=1)
    r = (
        -w.l1 * dist
        + (1.0 - np.exp(w.l2 * e * e))
        - w.l3 * np.sum(omega * omega, axis=1)
        - w.l4 * smooth
    )
    if w.precision_w > 0.0:
        r = r + w.precision_w * np.exp(-(dist * dist) / (w.precision_sigma_m**2))
    if w.yaw_precision_w > 0.0:
        sigma = math.radians(w.yaw_precision_sigma_deg)
        r = r + w.yaw_precision_w * np.exp(-(e * e) / (sigma * sigma))
    return r


def phase_reward(newly_done: np.ndarray, phase_index: int, w: RewardConfig) -> np.ndarray:
    """``l5 ** phase_index`` where phase ``phase_index`` (1, 2, 3) completed this step (0
    everywhere with ``phase_rewards`` false: the r_phase ablation)."""
    if not w.phase_rewards:
        return np.zeros(np.shape(newly_done))
    return np.where(newly_done, w.l5**phase_index, 0.0)


def gripper_reward(
    gripper: np.ndarray, prev_gripper: np.ndarray, approach_done: np.ndarray, w: RewardConfig
) -> np.ndarray:
    """Gripper instruction plus smoothness (N,): ``gripper`` in [-1, 1] (-1 closed)."""
    instruction = w.l6 * gripper * (0.5 - approach_done.astype(float))
    if w.instruction_penalty_only:
        instruction = instruction - 0.5 * w.l6
    if not w.close_instruction:
        instruction = np.where(approach_done, 0.0, instruction)
    return instruction - w.l7 * np.abs(gripper - prev_gripper)


def grasp_speed_reward(newly_grasped: np.ndarray, speed: np.ndarray, w: RewardConfig) -> np.ndarray:
    """``grasp_speed_w min(speed, grasp_speed_cap_mps)`` (N,) where the grasp happened this
    step, else 0: ``speed`` (N,) m/s, the drone's speed at the grasp event (NaN elsewhere)."""
    if w.grasp_speed_w == 0.0:
        return np.zeros(len(newly_grasped))
    capped = np.minimum(np.nan_to_num(speed, nan=0.0), w.grasp_speed_cap_mps)
    return np.where(newly_grasped, w.grasp_speed_w * capped, 0.0)


def swoop_velocity_reward(
    to_grasp: np.ndarray, velocity: np.ndarray, approaching: np.ndarray, w: RewardConfig
) -> np.ndarray:
    """``-swoop_w min(|v - v_s u|, v_s) / v_s`` (N,) where ``approaching``, else 0:
    ``to_grasp`` (N, 3) m from the drone to the grasp point, ``velocity`` (N, 3) m/s (both
    world), u = to_grasp / |to_grasp|, v_s = ``swoop_speed_mps`` (0: off, 0 everywhere)."""
    vs = w.swoop_speed_mps
    if vs == 0.0:
        return np.zeros(len(approaching))
    dist = np.linalg.norm(to_grasp, axis=1, keepdims=True)
    ref = vs * to_grasp / np.maximum(dist, 1e-9)
    miss = np.minimum(np.linalg.norm(velocity - ref, axis=1), vs) / vs
    return np.where(approaching, -w.swoop_w * miss, 0.0)
