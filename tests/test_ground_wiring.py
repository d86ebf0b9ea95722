"""Ground link wired into a realtime fake-driver runtime: swooper-ctl commands reach the mission."""

from __future__ import annotations

import asyncio
import dataclasses
import json

import numpy as np
import pytest

from swooper_rt.app import Runtime
from swooper_rt.clock import WallClock
from swooper_rt.control.phases import Phase
from swooper_rt.ground.ctl import main as ctl_main
from swooper_rt.ground.wiring import attach_ground_link
from swooper_rt.hil.pointmass import PointMassPlant, point_mass_runtime
from tests.test_loop_integration import fake_config


def ground_runtime(config_dir) -> tuple[Runtime, PointMassPlant]:
    cfg = fake_config(config_dir)
    ground = dataclasses.replace(
        cfg.ground,
        enabled=True,
        command_bind="tcp://127.0.0.1:*",
        status_bind="tcp://127.0.0.1:*",
        status_rate_hz=20.0,
    )
    cfg = dataclasses.replace(cfg, ground=ground)
    rt, plant = point_mass_runtime(cfg, WallClock(), auto=False)
    return rt, plant


async def ctl(capsys, *argv: str) -> tuple[int, str]:
    code = await asyncio.to_thread(ctl_main, list(argv))
    out, _ = capsys.readouterr()
    return code, out


async def wait_for(pred, timeout: float = 5.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not pred():
        if loop.time() > end:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.02)


@pytest.fixture
async def live(capsys):
    from tests.conftest import CONFIG_DIR

    rt, _ = ground_runtime(CONFIG_DIR)
    await rt.start()
    server = await attach_ground_link(rt)
    task = asyncio.create_task(rt.run())
    await wait_for(lambda: rt.loop.last is not None and rt.loop.last.estimate.valid)
    try:
        yield rt, server
    finally:
        rt.loop.stop()
        await asyncio.wait_for(task, 10.0)


async def test_attach_schedules_the_server_with_the_runtime(live):
    rt, server = live
    assert len(rt.extra_tasks) == 2  # physics + ground link
    assert server.command_endpoint.startswith("tcp://127.0.0.1:")


async def test_ctl_commands_reach_the_mission_with_its_reasons(live, capsys):
    rt, server = live
    ep = ["--endpoint", server.command_endpoint]
    code, out = await ctl(capsys, *ep, "grasp")
    assert code == 1 and "grasp needs HOVER, phase is IDLE" in out
    code, out = await ctl(capsys, *ep, "takeoff")
    assert code == 1 and "takeoff needs ARMED" in out
    for _ in range(50):  # a loaded machine may starve the realtime fake mocap for a moment
        code, out = await ctl(capsys, *ep, "arm")
        if code == 0:
            break
        assert "arming preconditions not met" in out, out
        await asyncio.sleep(0.1)
    assert code == 0 and "accepted (phase IDLE)" in out, out
    await wait_for(lambda: rt.core.mission.phase == Phase.ARMED)
    code, out = await ctl(capsys, *ep, "--json", "arm")
    reply = json.loads(out)
    assert code == 0 and reply["accepted"] and reply["reason"] == "already armed"
    code, out = await ctl(capsys, *ep, "takeoff")
    assert code == 0 and "accepted" in out
    await wait_for(lambda: rt.core.mission.phase in (Phase.TAKEOFF, Phase.HOVER))
    code, out = await ctl(capsys, *ep, "disarm")
    assert code == 1 and "refusing to disarm in flight" in out
    code, out = await ctl(capsys, *ep, "kill")
    assert code == 0
    await wait_for(lambda: rt.core.mission.phase == Phase.DISARMED and not rt.loop.last.armed)
    assert server.counters.accepted >= 4 and server.counters.rejected >= 3


async def test_status_reports_the_runtime(live, capsys):
    rt, server = live
    code, out = await ctl(capsys, "--endpoint", server.command_endpoint, "status", "--json")
    assert code == 0
    status = json.loads(out)["status"]
    assert status["phase"] == rt.core.mission.phase.value == "IDLE"
    assert status["safety_level"] == "NOMINAL"
    assert status["estimate_valid"] is True
    np.testing.assert_allclose(status["position_m"], rt.loop.last.estimate.position, atol=0.05)
    assert len(status["euler_rad"]) == 3 and len(status["body_rates_radps"]) == 3
    assert status["loop"]["ticks"] > 0 and status["ote_gain"] > 0
    assert "battery_v" in status


async def test_status_is_published(live, capsys):
    _, server = live
    code, out = await ctl(
        capsys,
        "--endpoint", server.command_endpoint,
        "--status-endpoint", server.status_endpoint,
        "status", "--watch", "--count", "2", "--json",
    )  # fmt: skip
    assert code == 0
    msgs = [json.loads(line) for line in out.splitlines() if line.strip()]
    assert len(msgs) == 2 and all(m["phase"] == "IDLE" for m in msgs)
    assert msgs[1]["seq"] > msgs[0]["seq"]
