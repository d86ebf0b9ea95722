"""The policy sees positions and velocities in the desired-yaw frame.

A lockstep HIL mission with the drone hovering at 90 deg hands over to a policy
(random small weights, so it flies a little and the fallback takes over on the
approach timeout); every policy tick's observation must be the world errors turned
by the desired yaw of that tick, not by the hand-over heading.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from swooper_rt.config import load_config
from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.core import TickResult
from swooper_rt.control.policy import save_policy
from swooper_rt.hil.runner import run_mission
from swooper_rt.hil.scenario import find_scenario, load_scenario

pytest.importorskip("pybullet")
ROOT = Path(__file__).resolve().parents[1]


def fly_small_policy(tmp_path: Path, object_yaw_deg: float = 0.0) -> list[TickResult]:
    """The policy-flown ticks of a mission handed over at 90 deg to a tiny random policy."""
    rnd = np.random.default_rng(0)
    sizes = [17, 64, 64, 5]
    ws = [rnd.normal(0, 0.02, (o, i)) for i, o in itertools.pairwise(sizes)]
    bs = [np.zeros(o) for o in sizes[1:]]
    bs[-1][4] = 1.0  # gripper open
    policy = save_policy(tmp_path / "p.npz", ws, bs, ActionScaling(), {"tool": "test"})
    cfg = load_config(ROOT / "config" / "hil.yaml")
    cfg = dataclasses.replace(cfg, mission=dataclasses.replace(cfg.mission, approach_timeout_s=1.0))
    sc = load_scenario(find_scenario("default"))
    spec = dataclasses.replace(sc.spec, hover_yaw_deg=90.0, object_yaw_deg=object_yaw_deg)
    sc = dataclasses.replace(sc, spec=spec)
    ticks: list[TickResult] = []
    run_mission(cfg, sc, seed=1, controller="policy", policy_file=str(policy), sinks=[ticks.append])
    return [r for r in ticks if r.pilot == "policy"]


def turned(yaw: float) -> np.ndarray:
    """World -> frame rotation about z by ``yaw`` (rad)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def test_desired_frame_policy_sees_errors_turned_by_the_desired_yaw(tmp_path: Path) -> None:
    flown = fly_small_policy(tmp_path, object_yaw_deg=40.0)
    assert len(flown) > 10
    for r in flown:
        turn = turned(r.desired_yaw)
        e = np.subtract(r.estimate.position, r.desired_position)
        np.testing.assert_allclose(r.observation[0:3], turn @ e, atol=1e-9)
        np.testing.assert_allclose(
            r.observation[6:9], turn @ np.array(r.estimate.velocity), atol=1e-9
        )
    # the desired yaw (the object's, 40 deg off) is not the hand-over heading: frames differ
    hand_over = turned(float(flown[0].estimate.euler[2]))
    e0 = np.subtract(flown[0].estimate.position, flown[0].desired_position)
    assert np.linalg.norm(flown[0].observation[0:2] - (hand_over @ e0)[0:2]) > 0.05
