"""Host requests of a realtime run (swooper_rt/realtime.py): the CPU latency request, memory
locking, the report, and that a wall-clock runtime holds them while it runs (only then)."""

from __future__ import annotations

import asyncio
import os
import resource
import struct
from pathlib import Path

import pytest

from swooper_rt.config import ConfigError, load_config
from swooper_rt.realtime import (
    MCL_CURRENT,
    MCL_FUTURE,
    CpuLatencyRequest,
    RealtimeSession,
    cpu_governors,
    lock_memory,
    scheduler_summary,
)


def fd_open(fd: int) -> bool:
    try:
        os.fstat(fd)
    except OSError:
        return False
    return True


def test_latency_request_writes_the_limit_and_holds_the_file_open(tmp_path: Path) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    req = CpuLatencyRequest(20, str(dev))
    assert req.acquire() is None and req.held
    fd = req._fd
    assert fd is not None and fd_open(fd)
    assert dev.read_bytes() == struct.pack("=i", 20)  # a native 32-bit integer, us
    assert req.acquire() is None  # already held: nothing written twice
    assert dev.read_bytes() == struct.pack("=i", 20)
    req.release()
    assert not req.held and not fd_open(fd)
    req.release()  # twice is harmless


def test_latency_request_refused_is_a_reason_not_an_exception(tmp_path: Path) -> None:
    req = CpuLatencyRequest(0, str(tmp_path / "missing"))
    why = req.acquire()
    assert why is not None and "missing" in why and not req.held
    with pytest.raises(ValueError, match="latency limit"):
        CpuLatencyRequest(-1)


@pytest.mark.skipif(
    not os.access("/dev/cpu_dma_latency", os.R_OK | os.W_OK), reason="needs /dev/cpu_dma_latency"
)
def test_kernel_honours_the_request_while_held() -> None:
    """The real device: reading it gives the aggregate limit in force (us)."""

    def current() -> int:
        with open("/dev/cpu_dma_latency", "rb") as f:
            return struct.unpack("=i", f.read(4))[0]

    before = current()
    req = CpuLatencyRequest(7)
    assert req.acquire() is None
    try:
        assert current() <= 7
    finally:
        req.release()
    assert current() == before


def test_lock_memory_refuses_a_finite_limit_without_root() -> None:
    calls: list[int] = []
    why = lock_memory(lambda flags: calls.append(flags) or 0, memlock_limit=8 << 20, is_root=False)
    assert why is not None and "LimitMEMLOCK=infinity" in why and str(8 << 20) in why
    assert calls == []  # not attempted: MCL_FUTURE would make later allocations fail


def test_lock_memory_calls_mlockall_current_and_future() -> None:
    calls: list[int] = []
    ok = lock_memory(lambda flags: calls.append(flags) or 0, resource.RLIM_INFINITY, False)
    assert ok is None and calls == [MCL_CURRENT | MCL_FUTURE]
    why = lock_memory(lambda flags: -1, memlock_limit=1024, is_root=True)  # root: no limit
    assert why is not None and why.startswith("mlockall failed")


def test_governors_from_sysfs(tmp_path: Path) -> None:
    for cpu, gov in ((0, "ondemand"), (1, "performance"), (2, "ondemand")):
        d = tmp_path / f"cpu{cpu}" / "cpufreq"
        d.mkdir(parents=True)
        (d / "scaling_governor").write_text(gov + "\n")
    (tmp_path / "cpufreq").mkdir()  # not a CPU
    assert cpu_governors(tmp_path) == {"ondemand": [0, 2], "performance": [1]}
    assert cpu_governors(tmp_path / "none") == {}


def test_scheduler_summary_names_this_thread_policy() -> None:
    s = scheduler_summary()
    assert s.split()[0] in ("other", "fifo", "rr", "batch", "idle")


def test_session_holds_for_the_block_and_reports(tmp_path: Path) -> None:
    dev = tmp_path / "lat"
    dev.write_bytes(b"")
    d = tmp_path / "cpu0" / "cpufreq"
    d.mkdir(parents=True)
    (d / "scaling_governor").write_text("powersave\n")
    locks: list[int] = []
    session = RealtimeSession(0, True, str(dev), tmp_path, mlockall=lambda f: locks.append(f) or 0)
    with session as report:
        assert session.request is not None and session.request.held
        assert report.cpu_latency_us == 0
        assert report.governors == {"powersave": [0]}
        assert any("powersave" in n for n in report.notes)
        assert report.memory_locked == (locks == [MCL_CURRENT | MCL_FUTURE])
        assert "CPU wake-up latency 0 us" in report.line()
    assert not session.request.held


def test_session_refused_requests_are_noted(tmp_path: Path) -> None:
    session = RealtimeSession(0, False, str(tmp_path / "absent"), tmp_path)
    with session as report:
        assert report.cpu_latency_us is None and not report.memory_locked
        assert any("CPU latency request refused" in n for n in report.notes)
    off = RealtimeSession(None, False, sysfs=tmp_path)
    with off as report:
        assert off.request is None and report.cpu_latency_us is None and report.notes == []


def test_session_on_a_host_without_linux_scheduling_calls(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """macOS has no sched_getscheduler/sched_getaffinity: a laptop's realtime HIL still runs."""
    monkeypatch.delattr(os, "sched_getscheduler")
    monkeypatch.delattr(os, "sched_getaffinity")
    with RealtimeSession(None, True, sysfs=tmp_path, mlockall=lambda f: 0) as report:
        assert report.scheduler.startswith("unknown") and report.affinity == []


def test_config_section(tmp_path: Path, config_dir: Path) -> None:
    drone = load_config(config_dir / "drone.yaml")
    assert drone.realtime.cpu_latency_us == 0 and drone.realtime.lock_memory
    hil = load_config(config_dir / "hil.yaml")
    assert hil.realtime.cpu_latency_us == 0 and not hil.realtime.lock_memory
    p = tmp_path / "x.yaml"
    p.write_text("realtime:\n  cpu_latency_us: -5\n")
    with pytest.raises(ConfigError, match=r"x.yaml: realtime.cpu_latency_us: expected a value"):
        load_config(p)
    p.write_text("realtime:\n  cpu_latency: 0\n")
    with pytest.raises(ConfigError, match=r"realtime.cpu_latency: unknown key"):
        load_config(p)


def test_wall_clock_runtime_holds_the_requests_only_while_it_runs(
    tmp_path: Path, config_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A realtime fake-driver runtime holds the latency request while it runs (its report
    on the runtime) and drops it after; a lockstep runtime asks the host for nothing."""
    import swooper_rt.realtime as realtime
    from tests.pointmass import fake_config, fly_until, point_mass_runtime
    from tests.test_ground_wiring import ground_runtime

    dev = tmp_path / "lat"
    dev.write_bytes(b"")
    monkeypatch.setattr(realtime, "CPU_LATENCY_DEVICE", str(dev))
    held: list[bool] = []

    def holder(r: object) -> bool:
        held.append(dev.read_bytes() == struct.pack("=i", 0))
        return len(held) >= 5

    rt, _ = ground_runtime(config_dir)  # the point-mass plant on the wall clock (no ground link)

    async def main() -> None:
        await rt.start()
        await rt.run(stop_when=holder)

    asyncio.run(main())
    assert held == [True] * 5
    assert rt.realtime is not None and rt.realtime.cpu_latency_us == 0
    assert not any(fd_points_to(dev))

    sessions: list[object] = []
    monkeypatch.setattr("swooper_rt.app.session_for", lambda cfg: sessions.append(cfg))
    rt2, clock, _ = point_mass_runtime(fake_config())
    n = [0]

    def count(r: object) -> bool:
        n[0] += 1
        return n[0] >= 5

    fly_until(rt2, clock, count)
    assert sessions == [] and rt2.realtime is None


def fd_points_to(path: Path) -> list[int]:
    """This process's open file descriptors on ``path``."""
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            if os.readlink(f"/proc/self/fd/{fd}") == str(path):
                out.append(int(fd))
        except OSError:
            continue
    return out
