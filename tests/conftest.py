"""Shared fixtures."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from swooper_rt.betaflight.sitl import SitlRig

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CONFIG_DIR = ROOT / "config"


@pytest.fixture
def config_dir() -> Path:
    return CONFIG_DIR


@pytest.fixture(scope="module")
def sitl_rig() -> Iterator[SitlRig]:
    """One provisioned SITL per test module (its ports are fixed: tests run serially)."""
    with SitlRig() as rig:
        yield rig


@pytest.fixture
def rig(sitl_rig: SitlRig) -> SitlRig:
    """The module's SITL, booted again first if an earlier test left it dead (a failed
    restart, a crash): one failed boot fails its own test, not every one after it."""
    return sitl_rig.ensure_running()
