"""sd_notify over a fake NOTIFY_SOCKET: a bound AF_UNIX datagram socket standing in for systemd."""

from __future__ import annotations

import itertools
import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from swooper_rt import watchdog as wd


@pytest.fixture
def fake_systemd(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify.sock"
    sock.bind(str(path))
    sock.settimeout(1.0)
    yield sock, str(path)
    sock.close()


def received(sock: socket.socket) -> list[str]:
    out = []
    sock.setblocking(False)
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except BlockingIOError:
        pass
    sock.setblocking(True)
    return out


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_notifier_sends_ready_status_watchdog_stopping(fake_systemd):
    sock, path = fake_systemd
    n = wd.Notifier.from_env({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("flying\nsoon")
    assert n.status("IDLE, battery 16.1 V")
    assert n.watchdog()
    assert n.extend_timeout(2.5)
    assert n.stopping()
    assert received(sock) == [
        "READY=1\nSTATUS=flying soon",
        "STATUS=IDLE, battery 16.1 V",
        "WATCHDOG=1",
        "EXTEND_TIMEOUT_USEC=2500000",
        "STOPPING=1",
    ]
    assert n.sent == 5 and n.failures == 0
    n.close()


def test_abstract_namespace_socket():
    name = f"swooper-test-{os.getpid()}-{id(object())}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    try:
        n = wd.Notifier.from_env({"NOTIFY_SOCKET": "@" + name})
        assert n.address == "\0" + name
        assert n.ready()
        sock.settimeout(1.0)
        assert sock.recv(100) == b"READY=1"
    finally:
        sock.close()


def test_module_functions_use_process_environment(fake_systemd, monkeypatch):
    sock, path = fake_systemd
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.setattr(wd, "_default", None)
    assert wd.ready() and wd.status("x") and wd.watchdog() and wd.stopping("bye")
    assert received(sock) == ["READY=1", "STATUS=x", "WATCHDOG=1", "STOPPING=1\nSTATUS=bye"]
    monkeypatch.setattr(wd, "_default", None)


def test_no_op_outside_systemd(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = wd.Notifier.from_env()
    assert not n.enabled
    assert not n.ready() and not n.watchdog()
    dog = wd.Watchdog.from_env({})
    assert not dog.enabled and dog.interval_s is None and not dog.kick()
    assert wd.notify_address({"NOTIFY_SOCKET": "relative/path"}) is None


def test_send_failure_is_counted_not_raised(tmp_path):
    n = wd.Notifier(str(tmp_path / "nobody-listens.sock"))
    assert not n.watchdog()
    assert not n.watchdog()
    assert n.failures == 2 and n.sent == 0


@pytest.mark.parametrize(
    ("env", "pid", "expected"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 1, 2.0),
        ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "42"}, 42, 0.5),
        ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "43"}, 42, None),
        ({"WATCHDOG_USEC": "0"}, 1, None),
        ({"WATCHDOG_USEC": "-5"}, 1, None),
        ({"WATCHDOG_USEC": "abc"}, 1, None),
        ({}, 1, None),
    ],
)
def test_watchdog_timeout_from_environment(env, pid, expected):
    assert wd.watchdog_timeout_s(env, pid=pid) == expected


def test_watchdog_kicks_rate_limited_by_timeout(fake_systemd):
    sock, path = fake_systemd
    clock = FakeClock()
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid())}
    dog = wd.Watchdog.from_env(env, clock=clock)
    assert dog.enabled and dog.timeout_s == 1.0 and dog.interval_s == 0.5
    sent = []
    for _ in range(31):  # one second of 30 Hz ticks
        sent.append(dog.kick())
        clock.t += 1 / 30
    messages = received(sock)
    assert messages == ["WATCHDOG=1"] * sum(sent)
    assert 4 <= sum(sent) <= 5  # one kick per quarter timeout
    kicked_at = [i for i, s in enumerate(sent) if s]
    gaps = [b - a for a, b in itertools.pairwise(kicked_at)]
    assert all(g / 30 <= dog.interval_s for g in gaps)


def test_default_watchdog_reads_the_process_environment(fake_systemd, monkeypatch):
    sock, path = fake_systemd
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    dog = wd.Watchdog()
    assert dog.enabled and dog.interval_s == 1.0
    assert dog.ready("up") and dog.kick() and dog.status("HOVER") and dog.stopping()
    assert received(sock) == ["READY=1\nSTATUS=up", "WATCHDOG=1", "STATUS=HOVER", "STOPPING=1"]


def test_stalled_loop_stops_the_kicks(fake_systemd):
    sock, path = fake_systemd
    clock = FakeClock()
    dog = wd.Watchdog(wd.Notifier(path), 1.0, clock=clock)
    assert dog.kick()
    received(sock)
    clock.t += 5.0  # the loop stalled: nobody called kick for 5 s
    assert received(sock) == []
    assert dog.kick()  # the loop resumed
    assert received(sock) == ["WATCHDOG=1"]
