"""Grasping in the twin: two-sided finger contact attaches the object, one-sided does not."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pybullet")

from swooper_rt.config import CONFIG_DIR, load_config
from swooper_rt.hil.objects import load_object
from swooper_rt.hil.scenario import Scenario, find_scenario, load_scenario
from swooper_rt.hil.scripted import ScriptedPilot
from swooper_rt.hil.twin import Twin

pytestmark = pytest.mark.hil


def make_twin(obj: str = "foam_block") -> Twin:
    cfg = load_config(CONFIG_DIR / "hil.yaml")
    cfg = dataclasses.replace(cfg, hil=dataclasses.replace(cfg.hil, command_latency_s=0.0))
    sc = load_scenario(find_scenario("default"))
    sc = Scenario(dataclasses.replace(sc.spec, object=obj), load_object(obj), sc.source)
    return Twin(cfg, sc, seed=3)


def grasp_pose(twin: Twin, dy: float = 0.0) -> np.ndarray:
    """Body origin with the object centred between the open fingers (offset ``dy`` along y)."""
    obj = np.array(twin.layout.object_position)
    return obj + np.array([0.0, dy, twin.cfg.mission.grasp_offset_m[2]])


def kinds(twin: Twin) -> list[str]:
    return [e.kind for e in twin.events]


@pytest.mark.parametrize("obj", ["foam_block", "cup", "rubber_toy", "pouch"])
def test_closing_around_the_object_grasps_and_lifting_carries_it(obj: str) -> None:
    twin = make_twin(obj)
    pilot = ScriptedPilot(twin)
    h = pilot.start_in_hover(grasp_pose(twin))
    pose = grasp_pose(twin)
    pilot.hold(pose, 0.0, 0.05)
    twin.set_gripper_target(-1.0)
    pilot.hold(pose, 0.0, 0.3)
    grasp = [e for e in twin.events if e.kind == "grasp"]
    assert len(grasp) == 1 and twin.object_attached and twin.grasped
    assert 0.0 < grasp[0].t - 0.05 < 0.3
    obj0 = twin.truth().object_position.copy()
    offset0 = obj0 - twin.truth().position
    pilot.send(h + 0.15)
    pilot.run(1.0)
    tr = twin.truth()
    assert tr.position[2] > pose[2] + 0.3
    assert tr.object_position[2] > obj0[2] + 0.3
    assert tr.object_position - tr.position == pytest.approx(offset0, abs=0.02)
    assert "object_fell" not in kinds(twin) and "object_knocked_over" not in kinds(twin)
    twin.close()


def test_one_sided_touch_is_not_a_grasp() -> None:
    """The right finger's inner face pushes the object slowly; the left finger never reaches it."""
    twin = make_twin()
    pilot = ScriptedPilot(twin)
    start = grasp_pose(twin, dy=0.02)
    pilot.start_in_hover(start)
    twin.set_gripper_target(twin_width_for_opening(twin, 0.08))
    pilot.hold(start, 0.0, 0.2)
    for k in range(120):
        pilot.hold(start + np.array([0.0, 0.015 * k / 120, 0.0]), 0.0, twin.dt)
    touches = [e.details["part"] for e in twin.events if e.kind == "touch"]
    assert touches == ["finger_right"]
    assert not twin.grasped and not twin.object_attached
    twin.close()


def twin_width_for_opening(twin: Twin, opening_m: float) -> float:
    return 2.0 * opening_m / twin.airframe.gripper.max_opening_m - 1.0


def test_opening_releases_and_the_object_drops() -> None:
    twin = make_twin()
    pilot = ScriptedPilot(twin)
    pose = grasp_pose(twin)
    h = pilot.start_in_hover(pose)
    twin.set_gripper_target(-1.0)
    pilot.hold(pose, 0.0, 0.3)
    pilot.send(h + 0.15)
    pilot.run(0.5)
    gap = twin.truth().position[2] - twin.truth().object_position[2]
    twin.set_gripper_target(1.0)
    pilot.run(0.3)
    assert "release" in kinds(twin) and not twin.object_attached
    tr = twin.truth()
    assert tr.position[2] - tr.object_position[2] > gap + 0.2
    twin.close()


def test_a_finger_swept_into_the_side_knocks_the_object_over() -> None:
    twin = make_twin()
    pilot = ScriptedPilot(twin)
    pose = grasp_pose(twin, dy=0.065)
    pilot.start_in_hover(pose - np.array([0.3, 0.0, 0.0]))
    for k in range(120):
        pilot.hold(pose - np.array([0.3 - 0.005 * k, 0.0, 0.0]), 0.0, twin.dt)
    pilot.hold(pose + np.array([0.3, 0.0, 0.0]), 0.0, 0.5)
    assert "object_knocked_over" in kinds(twin)
    assert [e.details["part"] for e in twin.events if e.kind == "touch"][:1] == ["finger_right"]
    assert not twin.grasped
    twin.close()
