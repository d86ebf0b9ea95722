"""What keeps SITL users honest on a shared host: the host lock is released by every failure,
fixed ports taken by another process fail fast and name it, a slow firmware is not a
stalled one, and a rig whose firmware died boots it again for its next user.

A stand-in firmware (tests/sitl_standin.py) serves MSP on the SITL's port, so these run
without the ``sitl`` extra; the real firmware is in tests/test_sitl_*.py.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from swooper_rt.betaflight.msp import Cmd
from swooper_rt.betaflight.sitl import (
    MSP_TCP_PORT,
    STATE_PORT,
    HostLock,
    MspClient,
    SitlError,
    SitlProcess,
    SitlRig,
    check_sitl_ports,
    port_holders,
)
from tests.sitl_standin import standin_firmware

PROBE = (
    "import sys; from swooper_rt.betaflight.sitl import HostLock, SitlError\n"
    "try:\n    HostLock().acquire(0.0)\nexcept SitlError as e:\n    print(e); sys.exit(1)\n"
)


def lock_free_for_another_process() -> bool:
    """Whether a fresh process takes the host lock at once."""
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=30)
    return r.returncode == 0


@pytest.fixture
def host_lock() -> Iterator[HostLock]:
    """The host lock for the test (the fixed ports are the host's: never touch them
    without it)."""
    lock = HostLock()
    lock.acquire(300.0)
    yield lock
    lock.release()


def test_a_failure_inside_a_session_releases_the_lock(tmp_path: Path) -> None:
    """The failure's traceback stays alive (as pytest keeps it): the release must not depend
    on garbage collection."""
    binary, state = standin_firmware(tmp_path)
    process = SitlProcess(state, binary=binary, priority=False)
    with pytest.raises(RuntimeError, match="mid-session") as failure, process:
        assert process.lock.held and process.running()
        raise RuntimeError("mid-session")
    assert failure.traceback
    assert not process.lock.held and process.proc is None
    assert lock_free_for_another_process()


def test_a_failed_boot_releases_the_lock_and_can_boot_again(tmp_path: Path) -> None:
    binary, state = standin_firmware(tmp_path, stalled_boots=2)
    process = SitlProcess(state, binary=binary, priority=False)
    with pytest.raises(SitlError, match="scheduler stalled"):
        process.start(timeout_s=10.0, attempts=1)
    assert not process.lock.held and lock_free_for_another_process()
    try:
        process.start(timeout_s=10.0, attempts=2)
        assert process.boot_attempts == 2 and process.lock.held
    finally:
        process.stop()
    assert lock_free_for_another_process()


def test_an_interrupt_during_boot_releases_the_lock(tmp_path: Path) -> None:
    """Not only the boot errors it expects (a KeyboardInterrupt, a bug in a decoder)."""
    binary, state = standin_firmware(tmp_path, pid_loop_after_s=30.0)
    process = SitlProcess(state, binary=binary, priority=False)

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 1.5)
    try:
        with pytest.raises(KeyboardInterrupt):
            process.start(timeout_s=10.0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
    assert process.proc is None and not process.lock.held
    assert lock_free_for_another_process()


def test_the_lock_is_shared_within_a_process_and_freed_by_the_last_holder() -> None:
    """A leaked hold in this process cannot make it wait for itself; other processes wait
    until every holder here has released."""
    first, second = HostLock(), HostLock()
    first.acquire(300.0)
    try:
        second.acquire(0.0)
        assert first.held and second.held
        first.release()
        assert not lock_free_for_another_process()
    finally:
        first.release()
        second.release()
    assert lock_free_for_another_process()


def test_a_waiter_that_times_out_names_the_holder(host_lock: HostLock) -> None:
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert f"pid {os.getpid()}" in r.stdout and "holds" in r.stdout


@pytest.mark.parametrize("proto", ["tcp", "udp"])
def test_a_port_taken_by_another_process_fails_fast_naming_it(
    host_lock: HostLock, tmp_path: Path, proto: str
) -> None:
    port = MSP_TCP_PORT if proto == "tcp" else STATE_PORT
    kind = "SOCK_STREAM" if proto == "tcp" else "SOCK_DGRAM"
    listen = "s.listen(); " if proto == "tcp" else ""
    squatter = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"import socket, sys, time; s = socket.socket(socket.AF_INET, socket.{kind}); "
            f"s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1); "
            f"s.bind(('127.0.0.1', {port})); {listen}print('bound', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert squatter.stdout is not None and squatter.stdout.readline().strip() == "bound"
        assert any(f"pid {squatter.pid}" in h for h in port_holders(proto, port))
        binary, state = standin_firmware(tmp_path)
        process = SitlProcess(state, binary=binary, priority=False)
        t0 = time.monotonic()
        with pytest.raises(SitlError, match=rf"{proto.upper()} {port} held by pid {squatter.pid}"):
            process.start(timeout_s=10.0)
        assert time.monotonic() - t0 < 2.0
        assert process.proc is None and not process.lock.held
    finally:
        squatter.kill()
        squatter.wait()
    check_sitl_ports()


def test_a_slow_firmware_is_not_a_stalled_one(tmp_path: Path) -> None:
    """On a loaded host MSP replies come slowly; the PID loop that shows 1.5 s after start
    (replies 0.25 s apart) is a healthy boot, not a stall to redo."""
    binary, state = standin_firmware(tmp_path, pid_loop_after_s=1.5, reply_delay_s=0.25)
    process = SitlProcess(state, binary=binary, priority=False)
    try:
        process.start(timeout_s=10.0, attempts=1)
        assert process.boot_attempts == 1
    finally:
        process.stop()


def test_a_rig_whose_firmware_died_boots_it_again_for_the_next_user(tmp_path: Path) -> None:
    binary, state = standin_firmware(tmp_path)
    with SitlRig(state, binary=binary) as rig:
        assert rig.boots == 1 and rig.bridge.running
        assert rig.process.proc is not None
        os.kill(rig.process.proc.pid, signal.SIGKILL)
        rig.process.proc.wait()
        rig.ensure_running()
        assert rig.boots == 2 and rig.process.running() and rig.bridge.running
        with MspClient(rig.url) as c:
            assert c.request(Cmd.API_VERSION).payload
        assert (state / "boots").read_text() == "2"
    assert lock_free_for_another_process()


def test_a_squatted_port_is_reported_by_the_rig_too(host_lock: HostLock, tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", STATE_PORT))
        binary, state = standin_firmware(tmp_path)
        with (
            pytest.raises(SitlError, match=f"UDP {STATE_PORT} held by pid {os.getpid()}"),
            SitlRig(state, binary=binary),
        ):
            pass
    assert not lock_free_for_another_process()  # the fixture still holds it
