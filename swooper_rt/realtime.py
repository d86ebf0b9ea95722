"""The host side of a realtime run: what the kernel is asked for while the loop runs on a
wall clock (the daemon, ``swooper-rt --hil --realtime``), and a report of what is in force.

- **CPU wake-up latency** (``realtime.cpu_latency_us``): a PM QoS request, held by keeping
  ``/dev/cpu_dma_latency`` open with the limit written to it (a native 32-bit integer, in
  microseconds; the kernel drops the request when the file is closed). The idle governor
  then only picks idle states that wake within the limit. A 30 Hz loop sleeps 33 ms
  between ticks: in a deep idle state the core loses its caches (or, in a VM, the host
  gives the core away) and the next tick starts cold. Measured on the development VM
  (docs/performance.md): a tick after one control period of idle 400-470 us median
  without the request, 135-160 us with 0 us.
- **Memory locking** (``realtime.lock_memory``): ``mlockall(MCL_CURRENT | MCL_FUTURE)``, so
  no page of the process is paged out (Raspberry Pi OS swaps to the SD card) and later
  faults are not taken in flight. Only done where the lock limit cannot make a later
  allocation fail: as root, or with ``RLIMIT_MEMLOCK`` unlimited (the unit's
  ``LimitMEMLOCK=infinity``).
- **Report**: scheduling policy and priority of the calling thread (the systemd unit sets
  SCHED_FIFO), CPU affinity, and the cpufreq governors (``ondemand``/``powersave`` run a
  1 %-load process at the lowest clock; the Pi's is set in docs/operations.md).

- **Process priority of a HIL harness** (:func:`raise_priority`, :func:`raise_process_priority`,
  :func:`raised_priority`): the simulated parts of a wall-clock HIL run (the Betaflight
  SITL, its physics process, the wire twin's process) on SCHED_FIFO where permitted (else
  nice -10), and the daemon's event loop at nice -10 while it flies them, so a host loaded
  by other work does not starve the simulation into faults the drone would never see.

Nothing here raises: a request the host refuses is reported with the reason and the run
goes on (a laptop user without access to the latency device still flies a HIL mission).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import dataclasses
import logging
import os
import resource
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger("swooper_rt.realtime")

RT_PRIORITY = 10
"""SCHED_FIFO priority for a HIL harness's simulated parts (low among RT priorities)."""
NICE_FALLBACK = -10


def raise_priority(tid: int = 0) -> str:
    """Put thread ``tid`` (0 = the caller) on SCHED_FIFO, else nice -10; what was granted:
    ``"fifo"``, ``"nice"`` or ``"none"``."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
        return "fifo"
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, tid, NICE_FALLBACK)
        return "nice"
    return "none"


def raise_process_priority(pid: int) -> str:
    """:func:`raise_priority` for every thread of process ``pid`` (Linux ``/proc``); the
    weakest grant among them, ``"none"`` where threads cannot be listed."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return "none"
    order = ("none", "nice", "fifo")
    granted = [raise_priority(t) for t in tids]
    return min(granted, key=order.index) if granted else "none"


@contextlib.contextmanager
def raised_priority(raise_it: bool = True) -> Iterator[None]:
    """Run the calling thread (a daemon's event loop) at nice -10 where permitted, then
    restore its nice value. With the simulated parts on SCHED_FIFO, a daemon at normal
    priority on a saturated host missed its 0.1 s IMU deadline (IMU stale -> HOLD): 2 of 3
    wire missions under four busy loops on two cores, 0 of 3 at nice -10."""
    before = os.getpriority(os.PRIO_PROCESS, 0)
    if raise_it:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, min(before, NICE_FALLBACK))
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, before)


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
CPU_SYSFS = Path("/sys/devices/system/cpu")
MCL_CURRENT = 1
MCL_FUTURE = 2
"""``mlockall`` flags (Linux, every architecture)."""

_POLICY_NAMES = {
    getattr(os, name): label
    for name, label in (
        ("SCHED_OTHER", "other"), ("SCHED_FIFO", "fifo"), ("SCHED_RR", "rr"),
        ("SCHED_BATCH", "batch"), ("SCHED_IDLE", "idle"),
    )
    if hasattr(os, name)
}  # fmt: skip


class CpuLatencyRequest:
    """A PM QoS CPU latency request (us), in force from :meth:`acquire` to :meth:`release`."""

    def __init__(self, limit_us: int, device: str | None = None) -> None:
        if limit_us < 0:
            raise ValueError(f"latency limit must be >= 0 us, got {limit_us}")
        self.limit_us = limit_us
        self.device = CPU_LATENCY_DEVICE if device is None else device
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> str | None:
        """Open the device and write the limit; None when in force, else why not."""
        if self._fd is not None:
            return None
        try:
            fd = os.open(self.device, os.O_WRONLY | os.O_CLOEXEC)
        except OSError as exc:
            return f"{self.device}: {exc.strerror or exc}"
        try:
            os.write(fd, struct.pack("=i", self.limit_us))
        except OSError as exc:
            os.close(fd)
            return f"{self.device}: write failed: {exc.strerror or exc}"
        self._fd = fd
        return None

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)


def lock_memory(
    mlockall: Callable[[int], int] | None = None,
    memlock_limit: int | None = None,
    is_root: bool | None = None,
) -> str | None:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``; None when locked, else why not. Refused
    (not attempted) when a finite ``RLIMIT_MEMLOCK`` applies: with MCL_FUTURE every later
    allocation past the limit would fail. The arguments replace libc and the process
    state (tests)."""
    root = os.geteuid() == 0 if is_root is None else is_root
    if memlock_limit is None:
        try:
            memlock_limit = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
        except (OSError, ValueError, AttributeError) as exc:
            return f"no memory lock limit to read ({exc})"
    if not root and memlock_limit != resource.RLIM_INFINITY:
        return f"RLIMIT_MEMLOCK is {memlock_limit} bytes: not locking (set LimitMEMLOCK=infinity)"
    if mlockall is None:
        try:
            mlockall = _libc().mlockall
        except (OSError, AttributeError) as exc:
            return f"no mlockall here ({exc})"
    if mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        code = ctypes.get_errno()
        return f"mlockall failed: {os.strerror(code) if code else 'error'}"
    return None


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def unlock_memory() -> None:
    """Undo :func:`lock_memory` (``munlockall``)."""
    with contextlib.suppress(OSError, AttributeError):
        _libc().munlockall()


def scheduler_summary(pid: int = 0) -> str:
    """Scheduling policy and priority (SCHED_FIFO/RR) or nice value of ``pid`` (0: this
    thread), e.g. ``fifo 50`` or ``other nice 0``."""
    try:
        policy = os.sched_getscheduler(pid)
    except (OSError, AttributeError) as exc:  # AttributeError: not Linux (macOS)
        return f"unknown ({exc})"
    name = _POLICY_NAMES.get(policy, str(policy))
    if name in ("fifo", "rr"):
        return f"{name} {os.sched_getparam(pid).sched_priority}"
    return f"{name} nice {os.getpriority(os.PRIO_PROCESS, pid)}"


def cpu_governors(sysfs: Path = CPU_SYSFS) -> dict[str, list[int]]:
    """cpufreq governor -> the CPUs that run it (empty without cpufreq, as in most VMs)."""
    out: dict[str, list[int]] = {}
    for gov in sorted(sysfs.glob("cpu[0-9]*/cpufreq/scaling_governor")):
        cpu = gov.parent.parent.name[3:]
        try:
            name = gov.read_text().strip()
        except OSError:
            continue
        if cpu.isdigit():
            out.setdefault(name, []).append(int(cpu))
    for cpus in out.values():
        cpus.sort()
    return out


@dataclass
class RealtimeReport:
    """What a realtime run got from the host (logged at start, part of a HIL result)."""

    scheduler: str
    affinity: list[int]
    cpu_latency_us: int | None
    """The latency limit in force, None when none was requested or it was refused."""
    memory_locked: bool
    governors: dict[str, list[int]]
    notes: list[str] = field(default_factory=list)
    """Each request the host refused, with the reason; and slow-clock governors."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def line(self) -> str:
        gov = ", ".join(f"{g} on {cpus}" for g, cpus in self.governors.items()) or "none"
        lat = "not held" if self.cpu_latency_us is None else f"{self.cpu_latency_us} us"
        return (
            f"scheduler {self.scheduler}, CPUs {self.affinity}, CPU wake-up latency {lat}, "
            f"memory {'locked' if self.memory_locked else 'not locked'}, cpufreq {gov}"
        )


SLOW_GOVERNORS = ("ondemand", "powersave", "conservative", "schedutil")
"""Governors that clock a lightly loaded core down (the loop's core is ~1 % busy)."""


class RealtimeSession:
    """Holds the requests of ``realtime`` config for the duration of a ``with`` block."""

    def __init__(
        self,
        cpu_latency_us: int | None,
        lock: bool,
        device: str | None = None,
        sysfs: Path = CPU_SYSFS,
        mlockall: Callable[[int], int] | None = None,
    ) -> None:
        self.request = None if cpu_latency_us is None else CpuLatencyRequest(cpu_latency_us, device)
        self.lock = lock
        self.sysfs = sysfs
        self._mlockall = mlockall
        self._locked = False

    def __enter__(self) -> RealtimeReport:
        notes: list[str] = []
        latency: int | None = None
        if self.request is not None:
            why = self.request.acquire()
            if why is None:
                latency = self.request.limit_us
            else:
                notes.append(f"CPU latency request refused: {why}")
        if self.lock:
            why = lock_memory(self._mlockall)
            self._locked = why is None
            if why is not None:
                notes.append(f"memory not locked: {why}")
        governors = cpu_governors(self.sysfs)
        slow = [g for g in governors if g in SLOW_GOVERNORS]
        if slow:
            notes.append(
                f"cpufreq governor {', '.join(slow)}: the tick runs at a low clock between "
                "bursts (set performance, docs/operations.md)"
            )
        try:
            affinity = sorted(os.sched_getaffinity(0))
        except (OSError, AttributeError):  # AttributeError: not Linux (macOS)
            affinity = []
        report = RealtimeReport(
            scheduler_summary(),
            affinity,
            latency,
            self._locked,
            governors,
            notes,
        )
        log.info("realtime: %s", report.line())
        for note in notes:
            log.warning("realtime: %s", note)
        return report

    def __exit__(self, *exc: object) -> None:
        if self.request is not None:
            self.request.release()
        if self._locked and self._mlockall is None:
            unlock_memory()
        self._locked = False


def session_for(cfg: Any) -> RealtimeSession:
    """The session a config's ``realtime`` section asks for."""
    rt = cfg.realtime
    return RealtimeSession(rt.cpu_latency_us, rt.lock_memory)
