"""The training environment's geometric grasp rule against the pybullet twin's contact rule.

Both see the same kinematic passes (the drone teleported along body x through the object
at grasp height, the gripper commanded closed at a given point), for every shipped object
(the training episodes draw from all four); a closed gripper that opens again lets go of
the object in both.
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
from swooper_rt.training.grasp import GripperBoxes, ObjectShapes, grasp_and_hits, released

SPEED = 0.3
OBJECTS = ("foam_block", "cup", "rubber_toy", "pouch")


def _twin(obj: str) -> Twin:
    cfg = load_config(CONFIG_DIR / "hil.yaml")
    cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, command_latency_s=0.0))
    return Twin(cfg, load_scenario(find_scenario(f"object_{obj}")), seed=1)


def _path(twin: Twin, dy: float, x_close: float) -> tuple[np.ndarray, list[bool]]:
    """Body positions per physics step and whether the gripper is commanded closed."""
    obj = np.array(twin.layout.object_position)
    z = obj[2] + twin.cfg.mission.grasp_offset_m[2]
    xs = np.arange(-0.25, 0.25, SPEED * twin.dt)
    pos = np.stack([obj[0] + xs, np.full_like(xs, obj[1] + dy), np.full_like(xs, z)], axis=1)
    return pos, [bool(x >= x_close) for x in xs]


def twin_outcome(obj: str, dy: float, x_close: float) -> bool:
    twin = _twin(obj)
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


class Geometric:
    """The training environment's gripper model flown along a twin's path."""

    def __init__(self, obj: str) -> None:
        twin = _twin(obj)
        self.dt = twin.dt
        self.geo = GripperBoxes.from_airframe(twin.airframe)
        self.shapes = ObjectShapes.of([twin.scenario.obj], np.zeros(1, dtype=int))
        self.obj = np.array(twin.layout.object_position)
        self.rate = 2.0 / twin.airframe.gripper.close_time_s * twin.dt
        self.path = lambda dy, x_close: _path(twin, dy, x_close)
        twin.close()
        self.width = 1.0

    def step(self, p: np.ndarray, target: float) -> tuple[bool, bool, float]:
        """One physics step at body position ``p`` toward ``target`` width: (grasped,
        knocked, finger opening m)."""
        prev = self.width
        self.width = min(max(target, self.width - self.rate), self.width + self.rate)
        opening = np.array([self.geo.max_opening * (self.width + 1.0) / 2.0])
        g, hit, push = grasp_and_hits(
            self.geo, (self.obj - p)[None, :], np.zeros(1), self.shapes.half, opening,
            np.array([self.width < prev]), self.shapes.round_,
        )  # fmt: skip
        self.obj[1] += push[0]
        return bool(g[0]), bool(hit[0]), float(opening[0])


def geometric_outcome(obj: str, dy: float, x_close: float) -> tuple[bool, bool]:
    m = Geometric(obj)
    knocked = False
    for p, c in zip(*m.path(dy, x_close), strict=True):
        g, hit, _ = m.step(p, -1.0 if c else 1.0)
        if g:
            return True, knocked
        knocked |= hit
    return False, knocked


CASES = [
    (0.0, -0.02),  # centred, closes as the fingers arrive over the object
    (0.03, -0.02),  # 3 cm off-centre: pushed between the fingers
    (0.0, 0.10),  # closes after the object has passed the fingers
    (0.0, -0.30),  # closed long before arrival
    (0.09, -0.02),  # object outside the open fingers
    (0.0, -0.08),  # closes 8 cm early: shut before the block arrives
]
FOAM_EXPECTED = [True, True, False, False, False, False]


@pytest.mark.parametrize("obj", OBJECTS)
@pytest.mark.parametrize(("dy", "x_close"), CASES)
def test_geometric_grasp_agrees_with_twin(obj: str, dy: float, x_close: float) -> None:
    assert geometric_outcome(obj, dy, x_close)[0] is twin_outcome(obj, dy, x_close)


@pytest.mark.parametrize(("case", "expected"), list(zip(CASES, FOAM_EXPECTED, strict=True)))
def test_foam_block_passes_grasp_as_expected(case: tuple[float, float], expected: bool) -> None:
    assert twin_outcome("foam_block", *case) is expected


@pytest.mark.parametrize("obj", OBJECTS)
def test_every_object_is_grasped_on_a_centred_pass(obj: str) -> None:
    assert twin_outcome(obj, 0.0, -0.02) and geometric_outcome(obj, 0.0, -0.02)[0]


def test_closed_fingers_running_into_the_object_knock_it() -> None:
    grasped, knocked = geometric_outcome("foam_block", 0.0, -0.30)
    assert not grasped and knocked


@pytest.mark.parametrize("obj", OBJECTS)
def test_reopening_lets_go_in_both(obj: str) -> None:
    """Grasp on a centred pass, hover in place, then command the gripper open: the twin
    releases the object, and the training model's release rule fires on the same step
    (within the servo's slew of one physics step)."""
    twin, m = _twin(obj), Geometric(obj)
    pilot = ScriptedPilot(twin)
    pos, close = _path(twin, 0.0, -0.02)
    pilot.start_in_hover(pos[0])
    hold_opening = None
    for p, c in zip(pos, close, strict=True):
        if c:
            twin.set_gripper_target(-1.0)
        pilot.hold(p, 0.0, twin.dt)
        g, _, opening = m.step(p, -1.0 if c else 1.0)
        if g and hold_opening is None:
            hold_opening = opening
        if twin.grasped and hold_opening is not None:
            break
    assert twin.object_attached and hold_opening is not None
    here = pos[min(len(pos) - 1, np.searchsorted(pos[:, 0], twin.truth().position[0]))]
    for _ in range(10):  # fully closed
        pilot.hold(here, 0.0, twin.dt)
        m.step(here, -1.0)
    twin_step = model_step = None
    twin.set_gripper_target(1.0)
    for k in range(60):
        pilot.hold(here, 0.0, twin.dt)
        _, _, opening = m.step(here, 1.0)
        if twin_step is None and not twin.object_attached:
            twin_step = k
        if model_step is None and released(np.array([True]), np.array([opening]),
                                           np.array([hold_opening]))[0]:  # fmt: skip
            model_step = k
    twin.close()
    assert twin_step is not None and model_step is not None
    assert abs(twin_step - model_step) <= 1
