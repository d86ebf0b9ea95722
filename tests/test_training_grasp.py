"""The training environment's geometric grasp rule against the pybullet twin's contact rule.

Both see the same kinematic passes (the drone teleported along body x through
the object at grasp height, the gripper commanded closed at a given point).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pybullet")

from swooper_rt.config import CONFIG_DIR, load_config
from swooper_rt.hil.scenario import find_scenario, load_scenario
from swooper_rt.hil.scripted import ScriptedPilot
from swooper_rt.hil.twin import Twin
from swooper_rt.training.grasp import GripperBoxes, grasp_and_hits, object_half_extents

SPEED = 0.3


def _twin() -> Twin:
    cfg = load_config(CONFIG_DIR / "hil.yaml")
    cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, command_latency_s=0.0))
    return Twin(cfg, load_scenario(find_scenario("default")), seed=1)


def _path(twin: Twin, dy: float, x_close: float) -> tuple[np.ndarray, list[bool]]:
    """Body positions per physics step and whether the gripper is commanded closed."""
    obj = np.array(twin.layout.object_position)
    z = obj[2] + twin.cfg.mission.grasp_offset_m[2]
    xs = np.arange(-0.25, 0.25, SPEED * twin.dt)
    pos = np.stack([obj[0] + xs, np.full_like(xs, obj[1] + dy), np.full_like(xs, z)], axis=1)
    return pos, [bool(x >= x_close) for x in xs]


def twin_outcome(dy: float, x_close: float) -> bool:
    twin = _twin()
    pilot = ScriptedPilot(twin)
    pos, close = _path(twin, dy, x_close)
    pilot.start_in_hover(pos[0])
    for p, c in zip(pos, close, strict=True):
        if c:
            twin.set_gripper_target(-1.0)
        pilot.hold(p, 0.0, twin.dt)
        if twin.grasped:
            break
    grasped = twin.grasped
    twin.close()
    return grasped


def geometric_outcome(dy: float, x_close: float) -> tuple[bool, bool]:
    twin = _twin()
    pos, close = _path(twin, dy, x_close)
    geo = GripperBoxes.from_airframe(twin.airframe)
    half = object_half_extents(twin.scenario.obj)
    obj = np.array(twin.layout.object_position)
    twin.close()
    width, rate = 1.0, 2.0 / twin.airframe.gripper.close_time_s * twin.dt
    knocked = False
    for p, c in zip(pos, close, strict=True):
        prev = width
        if c:
            width = max(-1.0, width - rate)
        opening = np.array([geo.max_opening * (width + 1.0) / 2.0])
        g, hit, push = grasp_and_hits(
            geo, (obj - p)[None, :], np.zeros(1), half, opening, np.array([width < prev])
        )
        obj[1] += push[0]
        if g[0]:
            return True, knocked
        knocked |= bool(hit[0])
    return False, knocked


CASES = [
    (0.0, -0.02, True),  # centred, closes as the fingers arrive over the object
    (0.03, -0.02, True),  # 3 cm off-centre: pushed between the fingers
    (0.0, 0.10, False),  # closes after the object has passed the fingers
    (0.0, -0.30, False),  # closed long before arrival
    (0.09, -0.02, False),  # object outside the open fingers
]


@pytest.mark.parametrize(("dy", "x_close", "expected"), CASES)
def test_geometric_grasp_agrees_with_twin(dy: float, x_close: float, expected: bool) -> None:
    assert twin_outcome(dy, x_close) is expected
    assert geometric_outcome(dy, x_close)[0] is expected


def test_closed_fingers_running_into_the_object_knock_it() -> None:
    grasped, knocked = geometric_outcome(0.0, -0.30)
    assert not grasped and knocked
