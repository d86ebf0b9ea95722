"""The training environment's batched mission logic against the runtime's Mission."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from swooper_rt.config import MissionConfig
from swooper_rt.control.mission import Mission
from swooper_rt.control.phases import Phase
from swooper_rt.rotations import euler_zyx_to_quat, quat_to_rotmat
from swooper_rt.samples import ObjectEstimate, StateEstimate
from swooper_rt.training.phases import ABORT, APPROACH, GRASP, LIFT, TERMINAL, BatchMission

CODES = {Phase.APPROACH: APPROACH, Phase.GRASP: GRASP, Phase.LIFT: LIFT,
         Phase.TERMINAL: TERMINAL, Phase.ABORT: ABORT}  # fmt: skip
DT = 1.0 / 30.0


def _est(t: float, p: np.ndarray, yaw: float) -> StateEstimate:
    q = euler_zyx_to_quat(0.0, 0.0, yaw)
    z = np.zeros(3)
    return StateEstimate(t, p, z, q, np.array([0.0, 0.0, yaw]), z, z, 0.0, 0.0, 150.0, True)


def _obj(t: float, p: np.ndarray, yaw: float) -> ObjectEstimate:
    return ObjectEstimate(t, p, euler_zyx_to_quat(0, 0, yaw), yaw, 0.0, 0.0, True)


def _episode(rng: np.random.Generator, cfg: MissionConfig, kind: str):
    """Scripted drone/object/gripper traces of one episode (positions m, yaw rad)."""
    obj0 = np.array([rng.uniform(0.6, 1.2), rng.uniform(-0.5, 0.5), 0.8])
    obj_yaw = rng.uniform(-1.0, 1.0)
    grasp = obj0 + np.asarray(cfg.grasp_offset_m)
    terminal = obj0 + np.asarray(cfg.terminal_offset_m)
    start = np.array([0.0, 0.0, 1.0])
    yaw0 = rng.uniform(-0.5, 0.5)
    miss = np.array([0.0, 0.08, 0.0]) if kind == "miss" else np.zeros(3)
    steps = []
    for k in range(int(9.0 / DT)):
        t = k * DT
        s = min(t / 2.0, 1.0)
        if t < 3.0:
            p = start + s * (grasp + miss - start)
            yaw = yaw0 + s * (obj_yaw - yaw0)
        else:
            u = min((t - 3.0) / 3.0, 1.0)
            p = grasp + miss + u * (terminal - grasp - miss)
            yaw = obj_yaw * (1 - u)
        p = p + rng.normal(0.0, 0.003, 3)
        width = 1.0 if t < 2.2 or kind == "never_close" else max(-1.0, 1.0 - 20 * (t - 2.2))
        if t < 2.3 or kind != "grasp":
            o = obj0.copy()
        else:
            o = p - quat_to_rotmat(euler_zyx_to_quat(0, 0, yaw)) @ np.asarray(cfg.grasp_offset_m)
        steps.append((t, p, yaw, o, obj_yaw, width))
    return steps


def test_batched_phases_follow_mission() -> None:
    cfg = dataclasses.replace(MissionConfig(), approach_timeout_s=6.0)
    rng = np.random.default_rng(7)
    kinds = ["grasp", "grasp", "grasp", "miss", "never_close", "grasp", "miss", "grasp"]
    eps = [_episode(rng, cfg, k) for k in kinds]
    n = len(eps)
    batch = BatchMission(cfg, n)
    missions = []
    first = [e[0] for e in eps]
    for t, p, yaw, o, oyaw, _ in first:
        m = Mission(cfg)
        m.phase = Phase.HOVER
        m._start_approach(t, _est(t, p, yaw), _obj(t, o, oyaw), None)
        missions.append(m)
    batch.start(
        np.arange(n),
        0.0,
        np.array([e[3] for e in first]),
        np.array([e[4] for e in first]),
        np.array([e[2] for e in first]),
    )
    seen = set()
    for k in range(1, len(eps[0])):
        rows = [e[k] for e in eps]
        t = np.array([r[0] for r in rows])
        pos = np.array([r[1] for r in rows])
        yaw = np.array([r[2] for r in rows])
        rot = np.array([quat_to_rotmat(euler_zyx_to_quat(0, 0, y)) for y in yaw])
        obj = np.array([r[3] for r in rows])
        width = np.array([r[5] for r in rows])
        active = np.array([CODES.get(m.phase, -1) in (APPROACH, GRASP, LIFT) for m in missions])
        batch.step(t, pos, yaw, rot, obj, width, active)
        pd, yd = batch.desired()
        for i, m in enumerate(missions):
            if not active[i]:
                continue
            out = m.step(t[i], _est(t[i], pos[i], yaw[i]), _obj(t[i], obj[i], 0.0), width[i])
            assert batch.phase[i] == CODES[m.phase], (i, t[i], m.phase)
            seen.add(m.phase)
            if m.phase in (Phase.APPROACH, Phase.GRASP, Phase.LIFT):
                np.testing.assert_allclose(pd[i], out.position, atol=1e-12)
                assert math.isclose(yd[i], out.yaw, abs_tol=1e-12)
    assert {Phase.GRASP, Phase.LIFT, Phase.TERMINAL, Phase.ABORT} <= seen


def test_grasp_yaw_is_the_runtime_choice() -> None:
    cfg = MissionConfig()
    b = BatchMission(cfg, 3)
    oy = np.array([0.0, 2.5, -1.0])
    cur = np.array([3.0, 0.0, -1.2])
    b.start(np.arange(3), 0.0, np.zeros((3, 3)), oy, cur)
    np.testing.assert_allclose(b.grasp_yaw, [math.pi - 2 * math.pi, 2.5 - math.pi, -1.0])
