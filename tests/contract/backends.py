"""The backends every driver contract suite runs against (python-can's back2back idea).

Each backend is built through the driver registry (``drivers.*.kind``) the way the runtime
builds it, on the clock it runs on:

- ``twin-server``: the daemon's hardware drivers (``msp`` over a pty, ``zmq`` on loopback)
  against the twin's MSP-speaking FC and mocap publisher in a thread
  (:class:`swooper_rt.hil.wire.TwinServer`, as ``--wire`` runs it), wall clock;
- ``plant-twin``: the ``plant`` drivers on the pybullet twin, lockstep;
- ``plant-pointmass``: the ``plant`` drivers on the point-mass plant, lockstep;
- ``sitl`` (marked): the ``msp`` link on the real Betaflight 4.6 firmware, wall clock.

A contract test asks a backend for its driver and for time to pass (``await
backend.advance(seconds)``): on a wall clock that is a sleep, in lockstep the simulated time
runs while the driver's tasks wait on it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest

from swooper_rt.clock import Clock, SimClock, WallClock
from swooper_rt.config import Config, load_config
from swooper_rt.drivers.registry import factory
from tests.conftest import CONFIG_DIR

FC_BACKENDS = ["twin-server", "plant-twin", "plant-pointmass", "sitl"]
MOCAP_BACKENDS = ["twin-server", "plant-twin", "plant-pointmass"]
GRIPPER_BACKENDS = ["gpiozero-mock", "plant-twin", "plant-pointmass"]


def hil_config() -> Config:
    return load_config(CONFIG_DIR / "hil.yaml")


def with_kind(cfg: Config, part: str, **changes: Any) -> Config:
    drivers = cfg.drivers
    new = dataclasses.replace(getattr(drivers, part), **changes)
    return dataclasses.replace(cfg, drivers=dataclasses.replace(drivers, **{part: new}))


@dataclasses.dataclass
class Backend:
    """One driver on its world and clock; ``truth()`` reads the world where there is one."""

    name: str
    cfg: Config
    clock: Clock
    driver: Any
    world: Any = None

    async def advance(self, seconds: float) -> None:
        """Let ``seconds`` pass on the backend's clock (in lockstep: the test waits on it as
        one more participant)."""
        with self.clock.participant():
            await self.clock.sleep(seconds)


def _needs(module: str) -> None:
    pytest.importorskip(module)


class _ServerThread:
    """A :class:`~swooper_rt.hil.wire.TwinServer` serving in a thread until closed."""

    def __init__(self, cfg: Config) -> None:
        from swooper_rt.hil.scenario import find_scenario, load_scenario
        from swooper_rt.hil.wire import TwinServer

        self.server = TwinServer(cfg, load_scenario(find_scenario("default")), 0)
        self.thread = threading.Thread(target=self.server.run, args=(1e9,), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.stop()
        self.thread.join(5.0)
        self.server.close()


@contextlib.asynccontextmanager
async def backend(
    name: str, part: str, configure: Callable[[Config], Config] = lambda c: c
) -> AsyncIterator[Backend]:
    """The ``part`` driver (``"mocap"``, ``"fc"``, ``"gripper"``) of backend ``name``, its
    clock running (lockstep: advancing whenever every participant waits)."""
    cfg = configure(hil_config())
    if name == "twin-server":
        _needs("pybullet")
        server = _ServerThread(cfg)
        e = server.server.endpoints
        kind = {"mocap": "zmq", "fc": "msp"}[part]
        changes = {"mocap": {"endpoint": e.mocap_endpoint}, "fc": {"port": e.pty_path}}[part]
        cfg = with_kind(cfg, part, kind=kind, **changes)
        try:
            yield Backend(
                name, cfg, WallClock(), factory(part, kind)(cfg, None), server.server.twin
            )
        finally:
            server.close()
    elif name == "sitl":
        from swooper_rt.betaflight.sitl import SitlRig, find_sitl_binary

        if find_sitl_binary() is None:
            pytest.skip("Betaflight SITL not installed")
        with SitlRig() as rig:
            cfg = with_kind(cfg, part, kind="msp", port=rig.url, acc_1g_lsb=256.0, retries=2)
            yield Backend(name, cfg, WallClock(), factory(part, "msp")(cfg, None), rig)
    elif name == "gpiozero-mock":
        cfg = with_kind(cfg, part, kind="gpiozero", pin_factory="mock")
        clock = SimClock()
        async with clock.running():
            yield Backend(name, cfg, clock, factory(part, "gpiozero")(cfg, None))
    else:
        if name == "plant-twin":
            _needs("pybullet")
            from swooper_rt.hil.scenario import find_scenario, load_scenario
            from swooper_rt.hil.twin import Twin

            world: Any = Twin(cfg, load_scenario(find_scenario("default")), 0)
        else:
            from swooper_rt.hil.pointmass import PointMassPlant

            world = PointMassPlant(cfg)
        clock = SimClock()
        clock.attach(world.step_to, cfg.hil.physics_hz)
        try:
            async with clock.running():
                yield Backend(name, cfg, clock, factory(part, "plant")(cfg, world), world)
        finally:
            close = getattr(world, "close", None)
            if close is not None:
                close()


def backend_params(names: list[str]) -> list[Any]:
    """pytest params for these backends, the SITL one marked ``sitl``."""
    return [pytest.param(n, marks=pytest.mark.sitl) if n == "sitl" else n for n in names]
