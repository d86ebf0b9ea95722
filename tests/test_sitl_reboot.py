"""``fly_sitl`` boots the firmware again when it never clears its arming flags.

The SITL session is replaced by a stand-in (this is about the retry logic only; the
real firmware runs in tests/test_hil_sitl.py): the first boot's arming gate times out,
the second one's opens, and the flight's result comes from the second session.
"""

from __future__ import annotations

import asyncio
from types import SimpleNamespace
from typing import Any, ClassVar

import pytest

from swooper_rt.hil import sitl_bridge
from swooper_rt.hil.sitl_bridge import FcNotReady, fly_sitl


class FakeRuntime:
    def __init__(self) -> None:
        self.extra_tasks: list[Any] = []
        self.loop = SimpleNamespace(stop=lambda: None)
        self.clock = SimpleNamespace(now=lambda: 1.0)
        self.core = SimpleNamespace(mission=SimpleNamespace(auto=False))

    async def start(self) -> None:
        return None

    async def run(self, stop_when: Any = None) -> None:
        await asyncio.gather(*(f() for f in self.extra_tasks))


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


def fly(ready_on_boot: int, attempts: int = 2) -> Any:
    async def gate(rt: Any) -> None:
        if len(FakeSession.boots) < ready_on_boot:
            raise FcNotReady("SITL stays blocked from arming: ('BOOTGRACE',)")

    async def script(rt: Any, session: Any) -> None:
        return None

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
