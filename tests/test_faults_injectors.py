"""Fault injectors: each one produces its fault, and the runtime sees it (lockstep HIL)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, get_args

import numpy as np
import pytest

from swooper_rt.config import ConfigError, default_config_path, load_config
from swooper_rt.evaluation.faults import (
    FaultInjector,
    FaultKind,
    FaultSpec,
    end_state,
    fault_specs_from_raw,
    load_campaign,
)


def result(**kw: Any) -> dict[str, Any]:
    base = {
        "crashed": False, "success": False, "grasped": False, "carried_to_terminal": False,
        "final_phase": "DISARMED", "landed": True, "events": ["  1.0 twin takeoff"],
    }  # fmt: skip
    return {**base, **kw}


def test_end_states() -> None:
    assert end_state(result(crashed=True)) == "crashed"
    assert end_state(result(crashed=True), killed=True) == "disarmed"
    assert end_state(result(success=True, grasped=True, carried_to_terminal=True)) == "finished"
    assert end_state(result(grasped=True, carried_to_terminal=True, landed=False)) == "finished"
    assert end_state(result(events=[])) == "grounded"
    assert end_state(result(final_phase="HOVER")) == "airborne"
    ev = ["  1.0 twin takeoff", "  3.0 safety HOLD -> BLIND_DESCENT: mocap lost (0.31 s)"]
    assert end_state(result(events=ev)) == "descended"
    assert end_state(result()) == "landed"


def test_campaign_expansion_and_errors(tmp_path: Path) -> None:
    specs = fault_specs_from_raw(
        {"kind": "mocap_dropout", "phases": ["HOVER", "LIFT"], "durations_s": [0.1, None],
         "expected": ["descended"]},
        "f.yaml", "faults[0]",
    )  # fmt: skip
    assert [s.label for s in specs] == [
        "mocap_dropout_0.1s_HOVER", "mocap_dropout_perm_HOVER",
        "mocap_dropout_0.1s_LIFT", "mocap_dropout_perm_LIFT",
    ]  # fmt: skip
    for bad, key in [
        ({"kind": "meteor"}, "faults[0].kind"),
        ({"kind": "kill", "phase": "SOMETIME"}, "faults[0].phase"),
        ({"kind": "kill", "expected": ["exploded"]}, "faults[0].expected[0]"),
        ({"kind": "kill", "delay_s": -1}, "faults[0].delay_s"),
    ]:
        with pytest.raises(ConfigError) as exc:
            fault_specs_from_raw(bad, "f.yaml", "faults[0]")
        assert exc.value.key == key
    (tmp_path / "c.yaml").write_text("scenario: table1_a\nfaults: []\n")
    with pytest.raises(ConfigError, match="non-empty"):
        load_campaign(tmp_path / "c.yaml")


def test_a_fault_to_ride_out_accepts_the_missions_own_miss_but_not_an_escalation() -> None:
    ride = FaultSpec("mocap_dropout", duration_s=0.1, expected=["finished"], rides_out=True)
    assert ride.as_expected("policy", "finished", "HOLD")
    assert ride.as_expected("policy", "landed", "NOMINAL")  # missed the grasp, landed
    assert not ride.as_expected("policy", "landed", "HOLD")  # the fault was not ridden out
    assert not ride.as_expected("policy", "crashed", "NOMINAL")
    strict = FaultSpec("imu_stall", expected=["landed"])
    assert strict.as_expected("classical", "landed", "LAND")
    assert not strict.as_expected("classical", "finished", "NOMINAL")
    split = FaultSpec("nan_observation", expected=["landed"], expected_classical=["finished"])
    assert split.as_expected("classical", "finished", "NOMINAL")
    assert not split.as_expected("policy", "finished", "NOMINAL")


def test_shipped_campaign_covers_every_fault_kind() -> None:
    c = load_campaign(
        Path(__file__).resolve().parent.parent / "config/scenarios/faults/campaign.yaml"
    )
    kinds = {f.kind for f in c.faults}
    assert kinds == set(get_args(FaultKind))
    assert c.trials >= 20
    labels = [f.label for f in c.faults]
    assert len(labels) == len(set(labels))
    dropout_phases = {f.phase for f in c.faults if f.kind == "mocap_dropout" and f.body == "both"}
    assert {"TAKEOFF", "HOVER", "APPROACH", "GRASP", "LIFT", "TERMINAL", "LAND"} <= dropout_phases


pybullet = pytest.importorskip("pybullet")


def fly(spec: FaultSpec, seed: int = 0) -> tuple[dict[str, Any], FaultInjector, list]:
    from swooper_rt.hil.runner import run_mission
    from swooper_rt.hil.scenario import find_scenario, load_scenario

    cfg = load_config(default_config_path(True))
    inj = FaultInjector(spec)
    ticks: list = []

    def setup(rt: Any, twin: Any) -> None:
        inj(rt, twin)
        rt.loop.sinks.append(ticks.append)

    r = run_mission(cfg, load_scenario(find_scenario("table1_a")), seed, "classical", setup=setup)
    return r.to_json(), inj, ticks


def reasons(ticks: list) -> set[str]:
    return {x.split(" (")[0] for t in ticks for x in t.reasons}


def transitions(res: dict[str, Any]) -> str:
    return "\n".join(res["events"])


@pytest.mark.hil
def test_mocap_dropout_in_hover_triggers_blind_descent() -> None:
    res, inj, ticks = fly(FaultSpec("mocap_dropout", phase="HOVER", delay_s=0.3))
    assert inj.started and inj.t_start is not None
    assert "mocap lost" in reasons(ticks)
    assert "-> BLIND_DESCENT" in transitions(res)
    assert not any(t.estimate.mocap_age < 0.05 for t in ticks if t.t > inj.t_start + 0.2)


@pytest.mark.hil
def test_blind_descent_brakes_before_it_sinks() -> None:
    """Mocap lost early in the approach (the drone accelerating towards the table at
    ~1 m/s): the blind descent holds its height while it brakes and only then sinks,
    and it comes down without a crash. (Sinking while braking lost ~0.2 m of height
    before the drone slowed and put it on the table's edge.)"""
    from swooper_rt.hil.runner import run_mission
    from swooper_rt.hil.scenario import find_scenario, load_scenario

    cfg = load_config(default_config_path(True))
    inj = FaultInjector(FaultSpec("mocap_dropout", phase="APPROACH", delay_s=0.2))
    rows: list = []

    def setup(rt: Any, twin: Any) -> None:
        inj(rt, twin)
        rt.loop.sinks.append(lambda r: rows.append((r.pilot, twin.truth())))

    res = run_mission(cfg, load_scenario(find_scenario("table1_a")), 1, "classical", setup=setup)
    blind = [truth for pilot, truth in rows if pilot == "blind"]
    assert len(blind) > 30 and not res.crashed
    assert float(np.hypot(*blind[0].velocity[:2])) > 0.6, "lost mocap while fast"
    slow = next(k for k, tr in enumerate(blind) if float(np.hypot(*tr.velocity[:2])) < 0.2)
    assert blind[0].position[2] - blind[slow].position[2] < 0.08
    assert blind[-1].position[2] < blind[slow].position[2] - 0.3, "then it descends"


@pytest.mark.hil
def test_blind_descent_next_to_the_table_comes_down_clear_of_it() -> None:
    """Mocap lost as the swoop reaches the object: the descent brakes, moves out to
    ``safety.blind_clearance_m`` from where the object stood and comes down there, on the
    floor, not on the table (the table of table1_a: 0.4 m square under the object)."""
    from swooper_rt.hil.runner import run_mission
    from swooper_rt.hil.scenario import find_scenario, load_scenario

    cfg = load_config(default_config_path(True))
    sc = load_scenario(find_scenario("table1_a"))
    inj = FaultInjector(FaultSpec("mocap_dropout", phase="GRASP", delay_s=0.0))
    rows: list = []
    twins: list = []

    def setup(rt: Any, twin: Any) -> None:
        inj(rt, twin)
        twins.append((rt, twin))
        rt.loop.sinks.append(lambda r: rows.append((r.pilot, twin.truth())))

    res = run_mission(cfg, sc, 2, "classical", setup=setup)
    assert inj.started and not res.crashed
    blind = [truth for pilot, truth in rows if pilot == "blind"]
    assert len(blind) > 30
    rt, twin = twins[0]
    table = np.array(twin.layout.object_position[:2])
    spot = np.array(rt.core.blind.spot)
    assert np.linalg.norm(spot - table) >= cfg.safety.blind_clearance_m - 0.01  # mocap noise
    end = blind[-1].position
    assert end[2] < 0.3, "on the floor"
    half = np.array(twin.layout.table_size_xy) / 2
    assert np.any(np.abs(end[:2] - table) > half), "beside the table, not on it"


@pytest.mark.hil
def test_short_mocap_dropout_is_ridden_out() -> None:
    res, inj, ticks = fly(FaultSpec("mocap_dropout", phase="HOVER", delay_s=0.3, duration_s=0.1))
    assert inj.started and inj.stopped
    ages = [t.estimate.mocap_age for t in ticks if inj.t_start <= t.t <= inj.t_start + 0.2]
    assert max(ages) > 0.05  # the dropout reached the estimator
    assert "-> BLIND_DESCENT" not in transitions(res)


@pytest.mark.hil
def test_imu_stall_is_seen_and_lands() -> None:
    _res, inj, ticks = fly(FaultSpec("imu_stall", phase="HOVER", delay_s=0.3))
    assert "IMU stale" in reasons(ticks)
    assert inj._inbox is not None and inj._inbox.withheld_imu > 100
    assert any(t.level.name in ("HOLD", "LAND") for t in ticks)


@pytest.mark.hil
def test_fc_link_loss_is_seen_and_lands() -> None:
    res, _, ticks = fly(FaultSpec("fc_link_loss", phase="HOVER", delay_s=0.3))
    assert "flight controller link down" in reasons(ticks)
    assert "-> LAND: flight controller link down" in transitions(res)
    assert end_state(res) == "landed"


@pytest.mark.hil
def test_nan_action_is_replaced_by_the_fallback() -> None:
    res, inj, ticks = fly(FaultSpec("nan_action", phase="APPROACH", delay_s=0.2))
    assert inj._pilot is not None and inj._pilot.corrupted >= 1
    assert "pilot action non-finite: fallback latched" in transitions(res)
    assert any(t.level.name == "HOLD" for t in ticks)
    assert end_state(res) == "landed"


@pytest.mark.hil
def test_nan_observation_reaches_the_pilot() -> None:
    res, inj, _ticks = fly(FaultSpec("nan_observation", phase="APPROACH", delay_s=0.2))
    assert inj._pilot is not None and inj._pilot.corrupted >= 1
    assert end_state(res) == "finished"  # the classical pilot does not read the observation


@pytest.mark.hil
def test_geofence_shrink_is_a_breach() -> None:
    res, _, ticks = fly(FaultSpec("geofence_shrink", phase="HOVER", delay_s=0.3))
    assert "geofence breach" in reasons(ticks)
    assert "-> LAND: geofence breach" in transitions(res)


@pytest.mark.hil
def test_kill_disarms_at_once() -> None:
    res, inj, ticks = fly(FaultSpec("kill", phase="HOVER", delay_s=0.3))
    after = [t for t in ticks if t.t > inj.t_start]
    assert after[0].level.name == "DISARM" and not after[0].armed
    assert end_state(res, killed=True) == "disarmed"


@pytest.mark.hil
def test_object_knocked_over_aborts_the_approach() -> None:
    res, _, _ticks = fly(FaultSpec("object_knocked_over", phase="APPROACH", delay_s=0.1))
    assert "object_knocked_over" in transitions(res)
    assert "ABORT: object knocked over" in transitions(res)
    assert not res["grasped"]


@pytest.mark.hil
def test_servo_stuck_open_never_grasps() -> None:
    res, inj, ticks = fly(FaultSpec("servo_stuck_open"))
    assert inj._gripper is not None and inj._gripper.ignored > 0
    assert not res["grasped"]
    assert any(t.gripper < 0 for t in ticks)  # the runtime did ask to close
    assert "grasp timeout" in transitions(res)


@pytest.mark.hil
def test_overrun_burst_reaches_the_supervisor() -> None:
    _res, _inj, ticks = fly(FaultSpec("overrun_burst", phase="HOVER", delay_s=0.3, duration_s=2.0))
    assert "5 loop overruns in 1 s" in reasons(ticks)
    assert any(t.level.name != "NOMINAL" for t in ticks)
