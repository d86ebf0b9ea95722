"""Batched training environment: N Swoopers stepped at once in NumPy, as an SB3 ``VecEnv``.

One policy step (``1 / control_hz``) is ``physics_hz / control_hz`` physics
steps. The action goes through the runtime's own path: clip ->
:func:`~swooper_rt.control.contract.decode_action_batch` -> OTE thrust ->
throttle (the true gain times a hand-over error) -> RC channels (µs, same
rate-curve inverse and throttle curve as the runtime's encoder) -> command
latency (+ jitter) -> the FC's decode -> rate PID -> mixer -> motor lag ->
thrust and torque -> rigid body (:mod:`swooper_rt.training.dynamics`).

Tasks: ``fly`` (stage 1, set-point flight, r_fly, yaw curriculum) and
``grasp`` (stage 2 and the from-scratch run: the runtime mission's phases,
geometric gripper, r_grasp). Episodes start in a hover as the runtime hands
over. Safety violations (tilt, speed, geofence, ground, table, knocking the
object) end the episode with the crash penalty (table and object: unless
``grasp.contact_ends_episode`` is false, then they cost a penalty and the episode goes on).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from swooper_rt.config import CONFIG_DIR, Config, load_config
from swooper_rt.control.contract import (
    ACT_DIM,
    GRAVITY,
    OBS_DIM,
    ActionScaling,
    build_observation_batch,
    decode_action_batch,
    wrap_angle_batch,
)
from swooper_rt.hil.airframe import Airframe, load_airframe
from swooper_rt.hil.objects import ObjectSpec, load_object
from swooper_rt.training.batchfc import BatchFc, RcTables
from swooper_rt.training.config import TrainingConfig, action_scaling
from swooper_rt.training.curriculum import YawCurriculum
from swooper_rt.training.dynamics import (
    RigidBodies,
    euler_zyx_batch,
    rotmat_batch,
    rotmat_from_euler_batch,
    yaw_quat_batch,
)
from swooper_rt.training.grasp import GripperBoxes
from swooper_rt.training.phases import ABORT, GRASP, LIFT, TERMINAL, BatchMission
from swooper_rt.training.rclink import RcLink
from swooper_rt.training.rewards import (
    fly_reward,
    grasp_speed_reward,
    gripper_reward,
    phase_reward,
    swoop_velocity_reward,
)
from swooper_rt.training.scene import GraspScene

Task = Literal["fly", "grasp"]
ABORT_REASONS = ("", "approach timeout", "grasp timeout", "lift timeout")


def runtime_config(cfg: TrainingConfig) -> Config:
    """The runtime config the environment mirrors (mission, safety, rates, airframe)."""
    return load_config(CONFIG_DIR / cfg.config)


def airframe_of(rt: Config) -> Airframe:
    p = rt.resolve(rt.hil.airframe)
    return load_airframe(p if p.is_file() else CONFIG_DIR / rt.hil.airframe)


class SwoopVecEnv(VecEnv):
    """N drones of one task (see module doc). Infos of finished episodes carry
    ``episode`` (r, l), ``is_success``, ``crash``, ``grasped`` (the fingers closed on the
    object), ``grasp_detected`` (the mission confirmed it), ``grasp_speed`` (m/s at the
    grasp), ``knocked``, ``dropped``, ``object`` (its name) and ``abort_reason``.

    About 400 lines: SB3's ``VecEnv`` interface, the episode resets of both tasks and the
    one batched step that joins the parts (``RcLink``, ``BatchFc``, ``RigidBodies``,
    ``GraspScene``, ``BatchMission``, the reward terms), each in its own module."""

    render_mode: str | None = None

    def __init__(
        self,
        cfg: TrainingConfig,
        task: Task,
        n_envs: int | None = None,
        seed: int | None = None,
        scaling: ActionScaling | None = None,
    ) -> None:
        n = n_envs or cfg.n_envs
        obs_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        act_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)
        super().__init__(n, obs_space, act_space)
        self.cfg = cfg
        self.task = task
        self.rt = runtime_config(cfg)
        self.airframe = airframe_of(self.rt)
        self.scaling = scaling or action_scaling(cfg)
        self.rng = np.random.default_rng(cfg.seed if seed is None else seed)
        self.substeps = max(1, round(cfg.physics_hz / cfg.control_hz))
        self.dt = 1.0 / cfg.physics_hz
        self.period = self.substeps * self.dt
        a = self.airframe
        self.link = RcLink(a, RcTables(self.rt.rates, self.rt.drivers.fc), n)
        self.fc = BatchFc(a, n)
        self.body = RigidBodies(n, a.inertia_kgm2, a.drag_n_per_mps)
        self.geo = GripperBoxes.from_airframe(a)
        mission = self.rt.mission
        if cfg.grasp.grasp_timeout_s is not None:
            mission = dataclasses.replace(mission, grasp_timeout_s=cfg.grasp.grasp_timeout_s)
        self.mission = BatchMission(mission, n)
        objects = [shipped_object(name) for name in cfg.grasp.objects]
        self.scene = GraspScene(objects, self.geo, cfg.grasp.table_size_m, n)
        """The objects (``grasp.objects``, drawn uniformly per episode) and their tables."""
        self.curriculum = YawCurriculum(cfg.curriculum)
        w = cfg.reward
        grasp_bonus = w.alive_bonus if w.grasp_alive_bonus is None else w.grasp_alive_bonus
        self.alive_bonus = w.alive_bonus if task == "fly" else grasp_bonus
        """Reward per step in flight: ``reward.alive_bonus``, or stage 2's own."""
        self.weights = w
        """Reward weights in use (stage 1: the yaw precision ramp applied, set_progress)."""
        self.set_progress(0.0)
        self.track_steps = round(cfg.curriculum.track_s / self.period)
        self.hover = np.array([0.0, 0.0, self.rt.mission.hover_height_m])
        self._alloc(n)
        self._pending_actions: np.ndarray | None = None
        self.reset_all = True

    def set_progress(self, frac: float) -> None:
        """Training progress of the stage (0..1, from the training callback): in the fly task
        the yaw precision weight follows ``reward.yaw_precision_ramp``; in the grasp task
        both precision weights are scaled by ``reward.grasp_precision_scale``."""
        w = self.cfg.reward
        if self.task != "fly":
            k = w.grasp_precision_scale
            self.weights = dataclasses.replace(
                w, precision_w=w.precision_w * k, yaw_precision_w=w.yaw_precision_w * k
            )
            return
        lo, hi = w.yaw_precision_ramp
        if hi <= 0.0:
            scale = 1.0
        elif hi <= lo:
            scale = 1.0 if frac >= lo else 0.0
        else:
            scale = min(1.0, max(0.0, (frac - lo) / (hi - lo)))
        self.weights = dataclasses.replace(w, yaw_precision_w=w.yaw_precision_w * scale)

    # ------------------------------------------------------------------ state

    def _alloc(self, n: int) -> None:
        z3 = lambda: np.zeros((n, 3))  # noqa: E731
        self.t = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.ep_return = np.zeros(n)
        self.prev_action = np.zeros((n, ACT_DIM))
        self.p_des, self.yaw_des = z3(), np.zeros(n)
        self.mocap_delay = np.zeros(n, dtype=np.int64)
        self.width = np.ones(n)
        self.grip_target = np.ones(n)
        self.done_phase = np.zeros((n, 4), dtype=bool)
        self.close_gate = np.zeros(n, dtype=bool)
        """Where the gripper instruction says "closed" (``reward.close_within_m``)."""
        self.history = np.zeros((n, self.substeps, 12))
        self.max_steps = np.zeros(n, dtype=np.int64)
        self.near_steps = np.zeros(n, dtype=np.int64)
        self.knock_now = np.zeros(n, dtype=bool)
        """Objects knocked over in the current step."""
        self.full_thrust = np.zeros(n)
        """Collective thrust (N) of each drone at full motor output."""

    def _uniform(self, lo: float, hi: float, k: int) -> np.ndarray:
        return self.rng.uniform(lo, hi, k)

    def _reset_idx(self, idx: np.ndarray) -> None:
        k = len(idx)
        if k == 0:
            return
        cfg, dr, a = self.cfg, self.cfg.randomization, self.airframe
        on = dr.enabled
        zero = np.zeros(k)
        mass = a.mass_kg * (1.0 + (self._uniform(-dr.mass_frac, dr.mass_frac, k) if on else zero))
        gain = 1.0 + (self._uniform(-dr.thrust_gain_frac, dr.thrust_gain_frac, k) if on else zero)
        lat = self._uniform(*dr.latency_s, k) if on else np.full(k, dr.latency_s[0])
        md = self._uniform(*dr.mocap_delay_s, k) if on else np.zeros(k)
        ote = 1.0 + (self._uniform(-dr.ote_gain_error_frac, dr.ote_gain_error_frac, k) if on else 0)
        task = cfg.fly if self.task == "fly" else cfg.grasp
        yaw0 = self._uniform(-math.pi, math.pi, k)
        p0 = self.hover + self.rng.normal(0.0, task.start_pos_noise_m / 2.0, (k, 3))
        v0 = self.rng.normal(0.0, task.start_speed_mps / 2.0, (k, 3))
        b = self.body
        b.p[idx], b.v[idx], b.w[idx] = p0, v0, 0.0
        b.q[idx] = yaw_quat_batch(yaw0)
        b.mass[idx] = mass
        b.inertia[idx] = np.asarray(a.inertia_kgm2) * (mass / a.mass_kg)[:, None]
        self.full_thrust[idx] = 4.0 * a.max_thrust_per_motor_n * gain  # N at full output
        full = self.full_thrust[idx] / mass  # m/s^2 at full motor output
        hover_shape = GRAVITY / full
        thr = (hover_shape - a.motor_idle) / (1.0 - a.motor_idle)
        self.fc.reset(idx, thr, gain)
        self.link.reset(idx, full * ote, lat)
        self.mocap_delay[idx] = np.minimum(np.round(md / self.dt), self.substeps - 1).astype(int)
        self.t[idx] = 0.0
        self.steps[idx] = 0
        self.near_steps[idx] = 0
        self.ep_return[idx] = 0.0
        self.prev_action[idx] = 0.0
        self.prev_action[idx, 4] = 1.0
        self.width[idx] = self.grip_target[idx] = 1.0
        self.done_phase[idx] = False
        self.close_gate[idx] = False
        self.max_steps[idx] = round(task.episode_s / self.period)
        heading = np.stack([np.cos(yaw0), np.sin(yaw0)], axis=1)
        if self.task == "fly":
            off = self.rng.uniform(cfg.fly.target_min_m, cfg.fly.target_max_m, (k, 3))
            self.p_des[idx] = self.hover + _rotate_xy(off, heading)
            rng_rad = math.radians(self.curriculum.range_deg)
            self.yaw_des[idx] = wrap_angle_batch(yaw0 + self._uniform(-rng_rad, rng_rad, k))
            self.scene.remove(idx)
        else:
            g = cfg.grasp
            kind = self.rng.integers(0, len(self.scene.objects), k)
            off = self.rng.uniform(g.object_min_m, g.object_max_m, (k, 3))
            opos = self.hover + _rotate_xy(off, heading)
            yaw_range = g.object_yaw_deg
            if g.yaw_curriculum:
                yaw_range = min(yaw_range, self.curriculum.range_deg)
            oyaw = yaw0 + np.radians(
                g.object_yaw_center_deg + self._uniform(-yaw_range, yaw_range, k)
            )
            self.scene.place(idx, kind, opos, oyaw)
            terminal = opos + _rotate_xy(
                np.tile(self.rt.mission.terminal_offset_m, (k, 1)), heading
            )
            terminal_yaw = wrap_angle_batch(yaw0 + math.radians(self.rt.mission.terminal_yaw_deg))
            self.mission.start(idx, 0.0, opos, oyaw, yaw0, terminal, terminal_yaw)
            self._place_near_grasp_point(idx[self.rng.uniform(0.0, 1.0, k) < g.near_start_frac])
        self._refresh_rot(idx)
        self.history[idx] = self._state_vector(idx)[:, None, :]

    def _place_near_grasp_point(self, idx: np.ndarray) -> None:
        """Start episodes ``idx`` behind their grasp point, facing it along the grasp yaw
        and flying towards it at ``near_start_speed_mps`` (``grasp.near_start_*``),
        instead of at the hand-over hover."""
        k = len(idx)
        if k == 0:
            return
        g = self.cfg.grasp
        heading = self.mission.grasp_yaw[idx]
        back = self._uniform(*g.near_start_m, k)
        p = self.mission.grasp_point[idx].copy()
        p[:, 0] -= back * np.cos(heading)
        p[:, 1] -= back * np.sin(heading)
        p[:, 2] += self._uniform(0.0, g.near_start_up_m, k)
        yaw_err = np.radians(self._uniform(-g.near_start_yaw_deg, g.near_start_yaw_deg, k))
        self.body.p[idx] = p
        self.body.q[idx] = yaw_quat_batch(heading + yaw_err)
        if g.near_start_speed_mps[1] > 0.0:  # no draw for hover starts: seeds' runs repeat
            to_grasp = self.mission.grasp_point[idx] - p
            dist = np.linalg.norm(to_grasp, axis=1, keepdims=True)
            speed = self._uniform(*g.near_start_speed_mps, k)[:, None]
            self.body.v[idx] = speed * to_grasp / np.maximum(dist, 1e-9)

    def _refresh_rot(self, idx: np.ndarray) -> None:
        self.body.r[idx] = rotmat_batch(self.body.q[idx])

    def _state_vector(self, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        b = self.body
        eul = euler_zyx_batch(b.r[idx])
        return np.concatenate([b.p[idx], eul, b.v[idx], b.w[idx]], axis=1)

    # ------------------------------------------------------------------ observation

    def _observed_state(self) -> np.ndarray:
        """The delayed, noisy state the policy sees (N, 12): p, euler, v, omega."""
        n = self.num_envs
        s = self.history[np.arange(n), self.substeps - 1 - self.mocap_delay].copy()
        dr = self.cfg.randomization
        if dr.enabled:
            noise = np.concatenate(
                [
                    np.full(3, dr.mocap_noise_m),
                    np.full(3, dr.attitude_noise_rad),
                    np.full(3, dr.velocity_noise_mps),
                    np.full(3, dr.gyro_noise_radps),
                ]
            )
            s += self.rng.normal(0.0, 1.0, s.shape) * noise
        return s

    def desired(self) -> tuple[np.ndarray, np.ndarray]:
        """The desired position (N, 3) m, world, and yaw (N,) rad of every drone now: the fly
        target, or the mission's desired pose."""
        if self.task == "fly":
            return self.p_des, self.yaw_des
        return self.mission.desired()

    def _obs(self, s: np.ndarray) -> np.ndarray:
        pd, yd = self.desired()
        return build_observation_batch(
            s[:, 0:3], s[:, 3:6], s[:, 6:9], s[:, 9:12], pd, yd, self.prev_action
        ).astype(np.float32)

    # ------------------------------------------------------------------ VecEnv API

    def reset(self) -> np.ndarray:
        self._reset_idx(np.arange(self.num_envs))
        return self._obs(self._observed_state())

    def step_async(self, actions: np.ndarray) -> None:
        self._pending_actions = np.asarray(actions, dtype=float)

    def step_wait(self):
        assert self._pending_actions is not None
        return self.step_actions(self._pending_actions)

    def close(self) -> None:
        return None

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [getattr(self, method_name)(*args, **kwargs)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def seed(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    # ------------------------------------------------------------------ stepping

    def _command(self, action: np.ndarray) -> None:
        """Send the action's thrust and rates as RC channels (latency + jitter) with the
        runtime's gain estimate; the gripper's width is the servo's new target."""
        tau = self.cfg.randomization.ote_tracking_s
        if tau > 0.0:
            true_gain = self.full_thrust / (self.body.mass + self.scene.held_mass())
            self.link.k_est = ote_estimate_step(self.link.k_est, true_gain, self.period, tau)
        thrust, rates, grip = decode_action_batch(action, self.scaling)
        dr = self.cfg.randomization
        jitter = self.rng.uniform(0.0, dr.jitter_s, self.num_envs) if dr.enabled else 0.0
        self.link.send(self.t, thrust, rates, jitter)
        self.grip_target = grip

    def _servo(self) -> None:
        rate = 2.0 / self.airframe.gripper.close_time_s * self.dt
        err = self.grip_target - self.width
        self.width = np.where(
            np.abs(err) <= rate, self.grip_target, self.width + np.sign(err) * rate
        )

    def _physics_substep(self, k: int, crashed: np.ndarray) -> None:
        t_sub = self.t + k * self.dt
        self.link.deliver(t_sub, self.fc)
        prev_width = self.width
        self._servo()
        b = self.body
        thrusts = self.fc.step(self.dt, b.w)
        torque = self.fc.body_torque(thrusts)
        extra = self.scene.held_mass()
        mass = b.mass
        b.mass = mass + extra
        b.step(self.dt, thrusts.sum(axis=1), torque)
        b.mass = mass
        self.history[:, k] = self._state_vector()
        if self.task == "grasp":
            knock = self.scene.step(b, self.width, prev_width)
            self.knock_now |= knock
            if self.cfg.grasp.contact_ends_episode:
                crashed |= knock

    def _safety(self) -> tuple[np.ndarray, np.ndarray]:
        """(safety violations, on the table) (N,) bool; the table is counted among the
        violations unless ``grasp.contact_ends_episode`` is false."""
        b, s = self.body, self.rt.safety
        tilt = np.arccos(np.clip(b.r[:, 2, 2], -1.0, 1.0))
        speed = np.linalg.norm(b.v, axis=1)
        lo, hi = np.asarray(s.geofence.min), np.asarray(s.geofence.max)
        out = np.any((b.p < lo) | (b.p > hi), axis=1)
        low = b.p[:, 2] + self.geo.skid_bottom
        ground = low < 0.0
        over = self.scene.over_table(b.p, 0.06)
        table = (self.task == "grasp") & over & (low < self.scene.table_top)
        bad = (tilt > math.radians(s.max_tilt_deg)) | (speed > s.max_speed_mps) | out | ground
        if self.cfg.grasp.contact_ends_episode:
            bad = bad | table
        return bad, table

    def step_actions(self, raw: np.ndarray):
        """One policy step for all drones: (obs, rewards, dones, infos), SB3 conventions."""
        n = self.num_envs
        action = np.clip(np.nan_to_num(raw, nan=0.0), -1.0, 1.0)
        self._command(action)
        crashed = np.zeros(n, dtype=bool)
        self.knock_now = np.zeros(n, dtype=bool)
        for k in range(self.substeps):
            self._physics_substep(k, crashed)
        self.t = self.t + self.period
        self.steps += 1
        violation, on_table = self._safety()
        crashed |= violation
        s = self._observed_state()
        b = self.body
        w = self.cfg.reward
        pd, yd = self.desired()
        yaw_true = np.arctan2(b.r[:, 1, 0], b.r[:, 0, 0])
        reward = fly_reward(b.p - pd, yaw_true - yd, b.w, action, self.prev_action, self.weights)
        reward += self.alive_bonus
        success = np.zeros(n, dtype=bool)
        ended = np.zeros(n, dtype=bool)
        if self.task == "grasp":
            if not w.fly_terms_in_grasp:
                reward = np.zeros(n)
            reward += self._grasp_step(s, action, success, ended)
            if not self.cfg.grasp.contact_ends_episode:
                reward += np.where(self.knock_now, w.crash, 0.0)
                reward += np.where(on_table, w.table_contact, 0.0)
        reward = np.where(crashed, w.crash, reward)
        self.prev_action = action
        timeout = self.steps >= self.max_steps
        done = crashed | success | ended | timeout
        if self.task == "fly":
            dist = np.linalg.norm(b.p - self.p_des, axis=1)
            tracked = dist < self.rt.mission.d_dist_m
            in_window = self.steps > self.max_steps - self.track_steps
            self.near_steps += in_window & tracked
            yaw_ok = np.abs(wrap_angle_batch(yaw_true - self.yaw_des)) < math.radians(
                self.rt.mission.d_yaw_deg
            )
            success = done & ~crashed & tracked & yaw_ok
            if self.track_steps > 0:
                need = self.cfg.curriculum.track_fraction * self.track_steps
                tracked = (self.near_steps >= need) & (self.steps >= self.max_steps)
        self.ep_return += reward
        obs = self._obs(s)
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        truncated = episode_truncated(self.task, timeout, crashed, success, ended, done,
                                      self.cfg.grasp.bootstrap_mission_end)  # fmt: skip
        finished = np.flatnonzero(done)
        sc = self.scene
        for i in finished:
            info = infos[i]
            info["terminal_observation"] = obs[i].copy()
            info["TimeLimit.truncated"] = bool(truncated[i])
            info["is_success"] = bool(success[i])
            info["crash"] = bool(crashed[i])
            info["grasped"] = bool(np.isfinite(sc.grasp_speed[i]))
            info["grasp_detected"] = bool(self.done_phase[i, 2])
            info["grasp_speed"] = float(sc.grasp_speed[i])
            info["episode"] = {"r": float(self.ep_return[i]), "l": int(self.steps[i])}
            info["knocked"] = bool(sc.knocked[i])
            info["dropped"] = bool(sc.dropped[i])
            info["object"] = sc.objects[int(sc.kind[i])].name
            info["abort_reason"] = ABORT_REASONS[int(self.mission.abort_reason[i])]
            if self.task == "fly":
                info["tracked"] = bool(tracked[i]) and not crashed[i]
                self.curriculum.record(info["tracked"])
            elif self.cfg.grasp.yaw_curriculum:
                self.curriculum.record(info["is_success"])
        if len(finished):
            self._reset_idx(finished)
            obs[finished] = self._obs(self._observed_state())[finished]
        return obs, reward.astype(np.float32), done, infos

    def _grasp_step(
        self, s: np.ndarray, action: np.ndarray, success: np.ndarray, ended: np.ndarray
    ) -> np.ndarray:
        """The mission's tick and r_grasp (N,). The grasp phase reward is paid when the
        mission detects the grasp (gripper closed on the object near the grasp point for
        ``grasp_confirm_s``, as the runtime does) of an object really held; the lift
        reward when the drone holds it at the terminal point."""
        m, w, sc = self.mission, self.cfg.reward, self.scene
        rot = rotmat_from_euler_batch(s[:, 3:6])
        active = np.ones(self.num_envs, dtype=bool)
        ev = m.step(self.t, s[:, 0:3], s[:, 5], rot, sc.pos, self.width, active)
        approach_now = (m.phase >= GRASP) & (m.phase != ABORT) & ~self.done_phase[:, 1]
        self.done_phase[:, 1] |= approach_now
        grasp_now = ev["grasp_detected"] & sc.attached & ~self.done_phase[:, 2]
        self.done_phase[:, 2] |= grasp_now
        lift_now = ev["lift_done"] & sc.attached & ~self.done_phase[:, 3]
        self.done_phase[:, 3] |= lift_now
        r = phase_reward(approach_now, 1, w) + phase_reward(grasp_now, 2, w)
        r += phase_reward(lift_now, 3, w)
        r += grasp_speed_reward(grasp_now, sc.grasp_speed, w)
        approaching = m.phase <= GRASP
        r += swoop_velocity_reward(m.grasp_point - self.body.p, self.body.v, approaching, w)
        if w.close_within_m is None:
            self.close_gate = self.done_phase[:, 1].copy()  # not a view: resets write it
        else:
            near = np.linalg.norm(self.body.p - m.grasp_point, axis=1) < w.close_within_m
            self.close_gate |= near & (m.phase <= GRASP)
        r += gripper_reward(action[:, 4], self.prev_action[:, 4], self.close_gate, w)
        r += np.where(sc.attached, w.hold_w, 0.0)
        success |= (m.phase == TERMINAL) & sc.attached
        ended |= m.phase == ABORT
        ended |= (m.phase >= LIFT) & ~sc.attached
        return r


def episode_truncated(
    task: Task,
    timeout: np.ndarray,
    crashed: np.ndarray,
    success: np.ndarray,
    ended: np.ndarray,
    done: np.ndarray,
    bootstrap_mission_end: bool,
) -> np.ndarray:
    """Which finished episodes PPO bootstraps (``TimeLimit.truncated``: the value of the
    last state is added) instead of treating as terminal; all (N,) bool.

    A fly episode is cut by its time limit unless it crashed: its ``success`` is only the
    final instant's label. (Made terminal, it forfeited the value of flying on, and PPO
    learned to end every episode just outside ``d_dist_m`` or ``d_yaw_deg``: the 12 cm
    position or 17-26 deg yaw offsets of stage 1, docs/training.md.) A grasp episode ends
    for real when it crashes, completes the mission or the mission aborts; only the time
    limit is a cut, unless ``bootstrap_mission_end`` bootstraps the mission's ends too."""
    if task == "fly":
        return timeout & ~crashed
    if bootstrap_mission_end:
        return done & ~crashed
    return timeout & ~(crashed | success | ended)


def shipped_object(name: str) -> ObjectSpec:
    """The object file ``config/objects/<name>.yaml`` (ConfigError if there is none)."""
    return load_object(name, (CONFIG_DIR / "objects",))


def ote_estimate_step(
    estimate: np.ndarray, true_gain: np.ndarray, dt: float, tau: float
) -> np.ndarray:
    """The runtime's thrust-gain estimate (N,) m/s^2 at full motor output ``dt`` s later:
    relaxed towards ``true_gain`` with time constant ``tau`` s, the memory of its recursive
    least squares with forgetting (``control/ote.py``)."""
    return estimate + (true_gain - estimate) * (1.0 - math.exp(-dt / tau))


def _rotate_xy(off: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Offsets (N, 3) given in heading frames (cos, sin) (N, 2) -> world."""
    c, s = heading[:, 0], heading[:, 1]
    out = off.copy()
    out[:, 0] = c * off[:, 0] - s * off[:, 1]
    out[:, 1] = s * off[:, 0] + c * off[:, 1]
    return out


def default_config_path() -> Path:
    return CONFIG_DIR / "training" / "swooper.yaml"
