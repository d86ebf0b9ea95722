"""``fly_sitl`` boots the firmware again when it never clears its arming flags.

The SITL session is replaced by a stand-in (this is about the retry logic only; the
real firmware runs in tests/test_hil_sitl.py): the first boot's arming gate times out,
the second one's opens, and the flight's result comes from the second session.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar

import pytest

from swooper_rt.betaflight.sitl import SitlError, SitlProcess
from swooper_rt.drivers.base import DriverError
from swooper_rt.hil import sitl_bridge
from swooper_rt.hil.sitl_bridge import FcNotReady, fly_sitl
from tests.sitl_standin import standin_firmware


class FakeRuntime:
    def __init__(self) -> None:
        self.extra_tasks: list[Any] = []
        self.loop = SimpleNamespace(stop=lambda: None)
        self.clock = SimpleNamespace(now=lambda: 1.0)
        self.core = SimpleNamespace(mission=SimpleNamespace(auto=False))

    async def start(self) -> None:
        return None

    async def run(self, stop_when: Any = None) -> None:
        try:
            await asyncio.gather(*(f() for f in self.extra_tasks))
        except Exception as exc:  # as Runtime.run reports a task that died
            raise DriverError(f"driver task extra died: {exc!r}") from exc


class FakeSession:
    boots: ClassVar[list[FakeSession]] = []

    def __init__(self, *args: Any) -> None:
        self.closed = False

    def __enter__(self) -> FakeSession:
        FakeSession.boots.append(self)
        return self

    def __exit__(self, *exc: object) -> None:
        self.closed = True

    def build(self, *args: Any, **kw: Any) -> FakeRuntime:
        return FakeRuntime()


@pytest.fixture()
def fake_sitl(monkeypatch: pytest.MonkeyPatch) -> list[FakeSession]:
    FakeSession.boots = []
    monkeypatch.setattr(sitl_bridge, "SitlSession", FakeSession)
    return FakeSession.boots


async def _no_op_script(rt: Any, session: Any) -> None:
    return None


def fly(ready_on_boot: int, attempts: int = 2, script: Any = _no_op_script) -> Any:
    async def gate(rt: Any) -> None:
        if len(FakeSession.boots) < ready_on_boot:
            raise FcNotReady("SITL stays blocked from arming: ('BOOTGRACE',)")

    sitl_bridge_gate = sitl_bridge.wait_fc_ready
    sitl_bridge.wait_fc_ready = gate  # type: ignore[assignment]
    try:
        return fly_sitl(
            None, None, 0, None, None,  # type: ignore[arg-type]
            stop_when=lambda r: False,
            finish=lambda rt, session, t0: (FakeSession.boots.index(session) + 1, t0),
            script=script,
            boot_attempts=attempts,
        )  # fmt: skip
    finally:
        sitl_bridge.wait_fc_ready = sitl_bridge_gate  # type: ignore[assignment]


def test_a_stuck_boot_is_retried_once(fake_sitl: list[FakeSession]) -> None:
    boot, t_start = fly(ready_on_boot=2)
    assert boot == 2 and t_start == 1.0
    assert len(fake_sitl) == 2 and all(s.closed for s in fake_sitl)


def test_two_stuck_boots_fail_with_fc_not_ready(fake_sitl: list[FakeSession]) -> None:
    with pytest.raises(FcNotReady, match="BOOTGRACE"):
        fly(ready_on_boot=3)
    assert len(fake_sitl) == 2 and all(s.closed for s in fake_sitl)


def test_a_ready_first_boot_flies_once(fake_sitl: list[FakeSession]) -> None:
    assert fly(ready_on_boot=1)[0] == 1
    assert len(fake_sitl) == 1


def test_a_failing_script_ends_the_flight_and_is_raised(fake_sitl: list[FakeSession]) -> None:
    """Not swallowed into a runtime that flies on until the physics gives up (3 min)."""

    async def script(rt: Any, session: Any) -> None:
        raise AssertionError("land refused: DISARMED")

    with pytest.raises(AssertionError, match="land refused"):
        fly(ready_on_boot=1, script=script)
    assert len(fake_sitl) == 1 and fake_sitl[0].closed


def test_a_firmware_that_exits_at_boot_is_reported_at_once(tmp_path: Path) -> None:
    """Not after the whole MSP wait (20 s, and then it would say only that nothing
    listened)."""
    stand_in = tmp_path / "sitl"
    stand_in.write_text("#!/bin/sh\necho '[system]Init...'\nkill -SEGV $$\n")
    stand_in.chmod(0o755)
    process = SitlProcess(tmp_path / "state", binary=stand_in, priority=False)
    t0 = time.monotonic()
    with pytest.raises(SitlError, match=r"exited \(firmware: killed by SIGSEGV\).*Init"):
        process.start(timeout_s=20.0)
    assert time.monotonic() - t0 < 5.0
    assert process.proc is None and not process.lock.held


def _stalling_firmware(tmp_path: Path, stalled_boots: int) -> SitlProcess:
    binary, state = standin_firmware(tmp_path, stalled_boots=stalled_boots)
    return SitlProcess(state, binary=binary, priority=False)


def test_a_boot_whose_pid_loop_never_runs_is_booted_again(tmp_path: Path) -> None:
    """Betaflight's scheduler can miss its first gyro deadline at boot and then never run
    the gyro, PID and RX tasks while MSP still answers (PID loop time 0)."""
    process = _stalling_firmware(tmp_path, stalled_boots=2)
    try:
        process.start(timeout_s=10.0)
        assert process.boot_attempts == 3
        assert (process.state_dir / "boots").read_text() == "3"
    finally:
        process.stop()


def test_a_firmware_that_always_stalls_is_an_error_naming_every_boot(tmp_path: Path) -> None:
    process = _stalling_firmware(tmp_path, stalled_boots=99)
    with pytest.raises(SitlError, match=r"boot 1: scheduler stalled.*boot 2: scheduler stalled"):
        process.start(timeout_s=10.0, attempts=2)
    assert process.proc is None and not process.lock.held
