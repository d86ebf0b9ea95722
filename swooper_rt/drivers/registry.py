"""Driver kinds: ``drivers.<part>.kind`` in the config -> the factory that builds the driver.

python-can's backend table is the model: a name per kind, the factory named by module and
attribute and imported only when that kind is built, so a drone never imports pybullet and
a laptop never imports pigpio. Every factory takes ``(cfg, plant)`` and returns the part's
driver (:mod:`swooper_rt.drivers.base`); the ``plant`` kinds read the simulated world
handed to :func:`swooper_rt.app.build_runtime` and need one.

Adding a kind: write the driver (the part's protocol in ``drivers/base.py``) and a factory
``def build(cfg: Config, plant: Plant | None) -> Driver``, add one line below, and run the
part's contract suite against it (``tests/contract/``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Final

from swooper_rt.drivers.base import DriverError

if TYPE_CHECKING:
    from swooper_rt.config import Config
    from swooper_rt.drivers.base import FlightController, Gripper, MocapSource
    from swooper_rt.drivers.plant import Plant

PARTS: Final = ("mocap", "fc", "gripper")
KINDS: Final[dict[str, dict[str, str]]] = {
    "mocap": {
        "zmq": "swooper_rt.drivers.mocap:build",
        "plant": "swooper_rt.drivers.plant:build_mocap",
    },
    "fc": {
        "msp": "swooper_rt.betaflight.link:build",
        "plant": "swooper_rt.drivers.plant:build_flight_controller",
    },
    "gripper": {
        "gpiozero": "swooper_rt.drivers.gripper:build",
        "plant": "swooper_rt.drivers.plant:build_gripper",
    },
}
"""Part -> kind -> ``"module:factory"``."""


class NeedsPlant(DriverError):
    """A ``plant`` kind was asked for without a simulated world to read."""

    def __init__(self, part: str) -> None:
        super().__init__(
            f"drivers.{part}.kind: 'plant' reads a simulated world, which only the HIL"
            " (swooper-rt --hil) provides; the drone flies "
            + {"mocap": "zmq", "fc": "msp", "gripper": "gpiozero"}[part]
        )


def kinds(part: str) -> tuple[str, ...]:
    """The kinds a part has, sorted."""
    return tuple(sorted(KINDS[part]))


def factory(part: str, kind: str) -> Callable[[Config, Plant | None], Any]:
    """The factory of ``kind`` for ``part`` (its module imported now). KeyError when the part
    has no such kind (the config refuses it first, naming the key)."""
    module, _, name = KINDS[part][kind].partition(":")
    return getattr(importlib.import_module(module), name)


def build_drivers(
    cfg: Config, plant: Plant | None = None
) -> tuple[MocapSource, FlightController, Gripper]:
    """The mocap source, flight controller and gripper the config's kinds name."""
    d = cfg.drivers
    return (
        factory("mocap", d.mocap.kind)(cfg, plant),
        factory("fc", d.fc.kind)(cfg, plant),
        factory("gripper", d.gripper.kind)(cfg, plant),
    )
