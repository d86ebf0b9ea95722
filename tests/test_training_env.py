"""Stage 2's environment as the runtime sees the grasp: every shipped object, the object
released when the fingers reopen, and the grasp reward paid when the mission detects it.

The classical pilot (the demonstration expert, ``training/demos.py``) flies the grasps;
the tests change the gripper command or the reward weights and compare.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from swooper_rt.training.config import load_training_config
from swooper_rt.training.demos import ExpertFleet
from swooper_rt.training.env import SwoopVecEnv
from swooper_rt.training.grasp import object_half_extents
from swooper_rt.training.phases import GRASP, LIFT

N = 8


def grasp_env(
    l5: float = 10.0, objects: tuple[str, ...] | None = None, hold_w: float = 0.0
) -> SwoopVecEnv:
    cfg = load_training_config()
    g = dataclasses.replace(cfg.grasp, near_start_frac=0.0, objects=objects or cfg.grasp.objects)
    cfg = dataclasses.replace(
        cfg,
        grasp=g,
        randomization=dataclasses.replace(cfg.randomization, enabled=False),
        reward=dataclasses.replace(cfg.reward, l5=l5, hold_w=hold_w),
    )
    return SwoopVecEnv(cfg, "grasp", n_envs=N, seed=3)


def fly(env: SwoopVecEnv, steps: int, gripper_override=None) -> list[dict]:
    """The expert flies ``steps`` ticks (first episodes only); ``gripper_override(env, act)``
    may change its actions. Returns per tick: rewards, done, infos and the env's state."""
    obs = env.reset()
    fleet = ExpertFleet(env, pilot_kwargs={"settle_max_s": 0.3})
    out = []
    for _ in range(steps):
        act = fleet.act(obs)
        if gripper_override is not None:
            gripper_override(env, act)
        before = {
            "attached": env.scene.attached.copy(),
            "detected": env.done_phase[:, 2].copy(),
            "phase": env.mission.phase.copy(),
            "obj_z": env.scene.pos[:, 2].copy(),
        }
        obs, r, done, infos = env.step_actions(act)
        out.append({"r": r.astype(float), "done": done.copy(), "infos": infos, **before,
                    "attached_after": env.scene.attached.copy(),
                    "detected_after": env.done_phase[:, 2].copy()})  # fmt: skip
    return out


def test_every_object_is_drawn_with_its_size_and_mass() -> None:
    env = SwoopVecEnv(load_training_config(), "grasp", n_envs=256, seed=0)
    env.reset()
    assert [o.name for o in env.scene.objects] == ["foam_block", "cup", "rubber_toy", "pouch"]
    assert set(env.scene.kind.tolist()) == {0, 1, 2, 3}
    for i in range(env.num_envs):
        spec = env.scene.objects[env.scene.kind[i]]
        np.testing.assert_allclose(env.scene.shapes.half[i], object_half_extents(spec))
        assert env.scene.shapes.mass_kg[i] == spec.mass_kg
        assert env.scene.shapes.round_[i] == (spec.shape == "cylinder")
        # the object stands on its table
        assert env.scene.table_top[i] == pytest.approx(env.scene.pos[i, 2] - spec.height_m / 2.0)
    # and a new episode draws again
    before = env.scene.kind.copy()
    env._reset_idx(np.arange(env.num_envs))
    assert (env.scene.kind != before).any()


def test_grasp_reward_is_paid_when_the_mission_detects_the_grasp() -> None:
    """Two runs differing only in l5: the reward differs by l5^i exactly on the ticks a
    phase completes; l5^2 on the tick the mission confirms the grasp, several ticks after
    the fingers closed on the object, never on the tick of the closing itself."""
    foam = ("foam_block",)
    a, b = fly(grasp_env(10.0, foam), 150), fly(grasp_env(11.0, foam), 150)
    detections = 0
    for i in range(N):
        attach = next((k for k, s in enumerate(a) if s["attached_after"][i]), None)
        detect = next((k for k, s in enumerate(a) if s["detected_after"][i]), None)
        if attach is None or detect is None:
            continue
        detections += 1
        diff = [b[k]["r"][i] - a[k]["r"][i] for k in range(len(a))]
        assert diff[detect] == pytest.approx(11.0**2 - 10.0**2, abs=1e-3)
        assert detect - attach >= 4  # grasp_confirm_s 0.15 s at 30 Hz
        assert diff[attach] == pytest.approx(0.0, abs=1e-3)
    assert detections >= N // 2


def test_holding_pays_hold_w_on_every_tick_the_fingers_hold_the_object() -> None:
    """Two runs differing only in ``reward.hold_w``: the rewards differ by it exactly on the
    ticks that end with the object in the fingers (it is the same flight: the reward does
    not act on the expert)."""
    foam = ("foam_block",)
    a, b = fly(grasp_env(objects=foam), 150), fly(grasp_env(objects=foam, hold_w=0.5), 150)
    held_ticks = 0
    for i in range(N):
        for k in range(len(a)):
            if a[k]["done"][i]:
                break  # its state after the tick is the next episode's
            assert b[k]["attached_after"][i] == a[k]["attached_after"][i]
            want = 0.5 if a[k]["attached_after"][i] else 0.0
            held_ticks += bool(a[k]["attached_after"][i])
            assert b[k]["r"][i] - a[k]["r"][i] == pytest.approx(want, abs=1e-4)
    assert held_ticks > N * 10


def _open_once_closed(env: SwoopVecEnv, act: np.ndarray) -> None:
    """Command the gripper open again on every drone whose fingers hold the object, before
    the mission could confirm the grasp."""
    act[:, 4] = np.where(env.scene.attached & (env.mission.phase == GRASP), 1.0, act[:, 4])


def test_reopening_lets_go_and_forfeits_the_grasp() -> None:
    run = fly(grasp_env(objects=("foam_block",)), 150, _open_once_closed)
    released = 0
    for i in range(N):
        held = [k for k, s in enumerate(run) if s["attached_after"][i]]
        if not held:
            continue
        released += 1
        # let go within the servo's slew, the object back on its table, no grasp confirmed
        assert len(held) <= 3
        assert not any(s["detected_after"][i] for s in run)
        k = held[-1] + 1
        assert not run[k]["attached_after"][i]
        assert not run[-1]["infos"][i].get("dropped", False)
    assert released >= N // 2
    assert not any(s["detected_after"].any() for s in run)


def test_an_object_let_go_in_the_air_is_dropped_and_ends_the_episode() -> None:
    env = grasp_env(objects=("foam_block",))

    def open_in_lift(env: SwoopVecEnv, act: np.ndarray) -> None:
        lifted = env.scene.pos[:, 2] > env.scene.init[:, 2] + 0.05
        act[:, 4] = np.where((env.mission.phase == LIFT) & lifted, 1.0, act[:, 4])

    run = fly(env, 250, open_in_lift)
    ended = 0
    for i in range(N):
        k = next((k for k, s in enumerate(run) if s["phase"][i] == LIFT and s["done"][i]), None)
        if k is None:
            continue
        info = run[k]["infos"][i]
        assert info["dropped"] and info["grasp_detected"] and not info["is_success"]
        ended += 1
    assert ended >= N // 2


def test_the_terminal_pose_is_given_in_the_hand_over_heading() -> None:
    """As Table I gives the object relative to the drone's pose at hand-over, the terminal
    offset and yaw turn with the hover heading (the twin's scenarios hover at yaw 0)."""
    env = SwoopVecEnv(load_training_config(), "grasp", n_envs=64, seed=2)
    env.reset()
    m, mc = env.mission, env.rt.mission
    checked = 0
    for i in range(env.num_envs):
        near = np.linalg.norm(env.body.p[i, :2] - env.hover[:2]) < 0.2
        if not near:  # a near start: the drone was placed by the grasp point
            continue
        yaw0 = np.arctan2(env.body.r[i, 1, 0], env.body.r[i, 0, 0])
        c, s = np.cos(yaw0), np.sin(yaw0)
        ox, oy, oz = mc.terminal_offset_m
        want = env.scene.init[i] + [c * ox - s * oy, s * ox + c * oy, oz]
        np.testing.assert_allclose(m.terminal[i], want, atol=1e-9)
        dyaw = np.angle(np.exp(1j * (m.terminal_yaw[i] - yaw0 - np.radians(mc.terminal_yaw_deg))))
        assert abs(dyaw) < 1e-9
        checked += 1
    assert checked >= 16


def test_the_close_instruction_starts_within_close_within_m_of_the_grasp_point() -> None:
    """With ``reward.close_within_m`` the instruction says "closed" from the first tick the
    drone is that near the grasp point, and stays so; the approach gate does not move it."""
    env = grasp_env(objects=("foam_block",))
    env.cfg = dataclasses.replace(
        env.cfg, reward=dataclasses.replace(env.cfg.reward, close_within_m=0.03)
    )
    obs = env.reset()
    fleet = ExpertFleet(env, pilot_kwargs={"settle_max_s": 0.3})
    want = np.zeros(N, dtype=bool)
    seen_gate_first = 0
    for _ in range(120):
        obs, _, done, _ = env.step_actions(fleet.act(obs))
        if done.any():
            break
        near = np.linalg.norm(env.body.p - env.mission.grasp_point, axis=1) < 0.03
        want |= near & (env.mission.phase <= GRASP)
        np.testing.assert_array_equal(env.close_gate, want)
        seen_gate_first += int((env.done_phase[:, 1] & ~want).sum())
    assert want.sum() >= N // 2
    assert seen_gate_first > 0  # the 10 cm approach gate came first and did not count


def test_the_thrust_gain_estimate_follows_the_true_gain_and_a_held_object() -> None:
    """The runtime's estimate (``randomization.ote_tracking_s``) relaxes from its hand-over
    error to the true gain, and to the lower gain of a drone holding the pouch (90 g)."""
    cfg = load_training_config()
    cfg = dataclasses.replace(
        cfg,
        grasp=dataclasses.replace(cfg.grasp, near_start_frac=0.0, objects=("pouch",)),
        randomization=dataclasses.replace(cfg.randomization, ote_tracking_s=0.1),
    )
    untracked = dataclasses.replace(cfg.randomization, ote_tracking_s=0.0)
    env = SwoopVecEnv(cfg, "grasp", n_envs=N, seed=2)
    fixed = SwoopVecEnv(dataclasses.replace(cfg, randomization=untracked), "grasp", N, seed=2)
    obs, obs_fixed = env.reset(), fixed.reset()
    start = env.link.k_est.copy()
    alone = env.full_thrust / env.body.mass
    assert np.abs(start / alone - 1.0).max() > 0.02, "a hand-over error to follow"
    fleet, fleet_fixed = ExpertFleet(env), ExpertFleet(fixed)
    held_for = np.zeros(N, dtype=int)
    first_fixed = np.ones(N, dtype=bool)
    checked = 0
    for k in range(240):
        obs, _, done, _ = env.step_actions(fleet.act(obs))
        obs_fixed, _, done_fixed, _ = fixed.step_actions(fleet_fixed.act(obs_fixed))
        if k == 14:  # 0.5 s, five time constants, before any grasp
            assert not env.scene.attached.any()
            np.testing.assert_allclose(env.link.k_est, alone, rtol=0.05 * np.exp(-4.0))
        first = ~(done | (held_for < 0))
        first_fixed &= ~done_fixed
        np.testing.assert_allclose(fixed.link.k_est[first_fixed], start[first_fixed])
        held_for = np.where(done, -1, np.where(env.scene.attached, held_for + 1, 0))
        steady = first & (held_for >= 15)
        with_pouch = env.full_thrust / (env.body.mass + 0.09)
        np.testing.assert_allclose(env.link.k_est[steady], with_pouch[steady], rtol=0.01)
        checked += int(steady.sum())
    assert checked > 0, "the expert held the pouch for half a second at least once"
