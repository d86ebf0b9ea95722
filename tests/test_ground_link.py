"""The ground link over real ZMQ on loopback.

CURVE admission, validation, dedup, status publishing and swooper-ctl end to end.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import os
import stat
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest
import zmq
import zmq.asyncio
from zmq.utils.monitor import parse_monitor_message

from swooper_rt.config import ConfigError, GroundConfig
from swooper_rt.ground import Command, CommandServer, Reply, is_loopback_endpoint
from swooper_rt.ground.ctl import main as ctl_main
from swooper_rt.ground.keys import create_keypair, load_public_key, load_secret_keypair
from swooper_rt.ground.protocol import MAX_REQUEST_BYTES, STATUS_TOPIC, encode_request
from swooper_rt.ground.server import MAX_WIRE_BYTES

FAILED_HANDSHAKE = (
    zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
)


class RecordingHandler:
    """Accepts every command except ``disarm``; remembers every call."""

    def __init__(self) -> None:
        self.calls: list[Command] = []

    def __call__(self, cmd: Command) -> Reply:
        self.calls.append(cmd)
        if cmd.name == "disarm":
            return Reply(False, "already disarmed", "IDLE")
        return Reply(True, "", "ARMED" if cmd.name == "arm" else "HOVER", {"echo": cmd.name})


@pytest.fixture(scope="module")
def keydir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("keys")
    for name in ("drone", "ground", "stranger"):
        create_keypair(d, name)
    return d


def curve_cfg(**over) -> GroundConfig:
    base = GroundConfig(
        enabled=True,
        command_bind="tcp://127.0.0.1:*",
        status_bind="tcp://127.0.0.1:*",
        status_rate_hz=50.0,
        server_secret_key="drone.key_secret",
        authorized_keys=["ground.key"],
    )
    return dataclasses.replace(base, **over)


STATUS = {"phase": "IDLE", "battery_v": np.float64(16.2), "pos": np.array([0.0, 1.0, np.nan])}


@pytest.fixture
async def served(keydir) -> AsyncIterator[tuple[CommandServer, RecordingHandler]]:
    handler = RecordingHandler()
    server = CommandServer(curve_cfg(), handler, lambda: STATUS, keydir)
    await server.start()
    task = asyncio.create_task(server.run())
    yield server, handler
    await server.close()
    await task


class Client:
    """A raw DEALER (REQ framing) client, CURVE with ``key`` (a key pair name) if given."""

    def __init__(self, endpoint: str, keydir: Path, key: str | None, server: str = "drone"):
        self.ctx = zmq.asyncio.Context()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.linger = 0
        if key is not None:
            pub, sec = load_secret_keypair(keydir / f"{key}.key_secret")
            self.sock.curve_serverkey = load_public_key(str(keydir / f"{server}.key"))
            self.sock.curve_publickey, self.sock.curve_secretkey = pub, sec
        self.monitor = self.sock.get_monitor_socket(FAILED_HANDSHAKE)
        self.sock.connect(endpoint)

    async def send(self, *frames: bytes) -> None:
        await self.sock.send_multipart([b"", *frames])

    async def ask(self, payload: bytes, timeout: float = 5.0) -> dict:
        await self.send(payload)
        frames = await asyncio.wait_for(self.sock.recv_multipart(), timeout)
        assert frames[0] == b""
        return json.loads(frames[-1])

    async def handshake_failure(self, timeout: float = 5.0) -> int:
        msg = await asyncio.wait_for(self.monitor.recv_multipart(), timeout)
        return parse_monitor_message(msg)["event"]

    def close(self) -> None:
        self.monitor.close(0)
        self.sock.close(0)
        self.ctx.term()


def request(name: str, rid: str = "r1", **kw) -> bytes:
    return encode_request(name, rid, **kw)


# --------------------------------------------------------------------------- admission


async def test_listed_client_gets_commands_through(served, keydir):
    server, handler = served
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        reply = await c.ask(request("arm"))
    finally:
        c.close()
    assert reply["accepted"] is True and reply["phase"] == "ARMED" and reply["id"] == "r1"
    assert reply["echo"] == "arm"
    assert [cmd.name for cmd in handler.calls] == ["arm"]
    ground_pub = load_public_key(str(keydir / "ground.key")).decode()
    assert handler.calls[0].client == ground_pub
    assert server.counters.accepted == 1 and server.counters.auth_accepted >= 1


async def test_rejected_command_carries_reason(served, keydir):
    server, _ = served
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        reply = await c.ask(request("disarm"))
    finally:
        c.close()
    assert reply["accepted"] is False and reply["reason"] == "already disarmed"
    assert server.counters.rejected == 1


async def test_unknown_key_gets_nothing_through(served, keydir):
    server, handler = served
    c = Client(server.command_endpoint, keydir, "stranger")
    try:
        await c.send(request("kill"))
        assert await c.handshake_failure() == zmq.EVENT_HANDSHAKE_FAILED_AUTH
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(c.sock.recv_multipart(), 0.3)
    finally:
        c.close()
    assert handler.calls == []
    assert server.counters.received == 0 and server.counters.auth_denied >= 1


async def test_unauthenticated_client_gets_nothing_through(served, keydir):
    server, handler = served
    c = Client(server.command_endpoint, keydir, None)
    try:
        await c.send(request("kill"))
        await c.handshake_failure()
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(c.sock.recv_multipart(), 0.3)
    finally:
        c.close()
    assert handler.calls == [] and server.counters.received == 0


async def test_listed_key_with_wrong_server_key_gets_nothing_through(served, keydir):
    server, handler = served
    c = Client(server.command_endpoint, keydir, "ground", server="stranger")
    try:
        await c.send(request("arm"))
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(c.sock.recv_multipart(), 0.5)
    finally:
        c.close()
    assert handler.calls == [] and server.counters.received == 0


# --------------------------------------------------------------------------- config checks


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp://0.0.0.0:5570",
        "tcp://*:5570",
        "tcp://192.168.1.20:5570",
        "tcp://eth0:5570",
        "tcp://[::]:5570",
        "udp://127.0.0.1:5570",
        "ws://127.0.0.1:5570",
    ],
)
async def test_non_loopback_bind_without_curve_is_refused(endpoint, tmp_path):
    handler = RecordingHandler()
    cfg = GroundConfig(command_bind=endpoint)
    server = CommandServer(cfg, handler, lambda: STATUS, tmp_path, config_name="drone.yaml")
    with pytest.raises(ConfigError) as info:
        await server.start()
    assert info.value.key == "ground.command_bind" and info.value.file == "drone.yaml"
    assert "CURVE" in str(info.value)


async def test_non_loopback_status_bind_without_curve_is_refused(tmp_path):
    cfg = GroundConfig(status_bind="tcp://0.0.0.0:5571")
    server = CommandServer(cfg, RecordingHandler(), lambda: STATUS, tmp_path)
    with pytest.raises(ConfigError) as info:
        await server.start()
    assert info.value.key == "ground.status_bind"


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp://127.0.0.1:1", True),
        ("tcp://127.3.4.5:1", True),
        ("tcp://localhost:1", True),
        ("tcp://[::1]:1", True),
        ("ipc:///run/swooper/cmd", True),
        ("inproc://x", True),
        ("tcp://0.0.0.0:1", False),
        ("tcp://*:1", False),
        ("tcp://10.0.0.1:1", False),
        ("tcp://lo:1", False),
        ("garbage", False),
    ],
)
def test_is_loopback_endpoint(endpoint, loopback):
    assert is_loopback_endpoint(endpoint) is loopback


@pytest.mark.parametrize(
    ("over", "key"),
    [
        ({"authorized_keys": []}, "ground.authorized_keys"),
        ({"authorized_keys": ["missing.key"]}, "ground.authorized_keys[0]"),
        ({"authorized_keys": ["ground.key", "not-a-key"]}, "ground.authorized_keys[1]"),
        ({"server_secret_key": "nope.key_secret"}, "ground.server_secret_key"),
        ({"server_secret_key": "drone.key"}, "ground.server_secret_key"),
        ({"server_secret_key": ""}, "ground.server_secret_key"),
    ],
)
async def test_broken_curve_config_is_refused_naming_the_key(over, key, keydir):
    server = CommandServer(curve_cfg(**over), RecordingHandler(), lambda: STATUS, keydir)
    with pytest.raises(ConfigError) as info:
        await server.start()
    assert info.value.key == key


async def test_authorized_keys_may_be_inline_z85(keydir):
    z85 = load_public_key(str(keydir / "ground.key")).decode()
    handler = RecordingHandler()
    server = CommandServer(curve_cfg(authorized_keys=[z85]), handler, lambda: STATUS, keydir)
    await server.start()
    task = asyncio.create_task(server.run())
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        assert (await c.ask(request("land")))["accepted"] is True
    finally:
        c.close()
        await server.close()
        await task
    assert [cmd.name for cmd in handler.calls] == ["land"]


async def test_busy_port_is_a_config_error(served, keydir):
    server, _ = served
    other = CommandServer(
        curve_cfg(command_bind=server.command_endpoint), RecordingHandler(), dict, keydir
    )
    with pytest.raises(ConfigError) as info:
        await other.start()
    assert info.value.key == "ground.command_bind"


async def test_loopback_without_curve_works_and_warns(tmp_path, caplog):
    handler = RecordingHandler()
    cfg = GroundConfig(command_bind="tcp://127.0.0.1:*", status_bind="tcp://127.0.0.1:*")
    server = CommandServer(cfg, handler, lambda: STATUS, tmp_path)
    with caplog.at_level(logging.WARNING, logger="swooper_rt.ground.server"):
        await server.start()
    assert "WITHOUT authentication" in caplog.text
    task = asyncio.create_task(server.run())
    c = Client(server.command_endpoint, tmp_path, None)
    try:
        assert (await c.ask(request("takeoff")))["accepted"] is True
    finally:
        c.close()
        await server.close()
        await task
    assert handler.calls[0].client == "anonymous"


# --------------------------------------------------------------------------- validation, dedup


async def test_malformed_requests_are_rejected_counted_and_never_reach_the_handler(served, keydir):
    server, handler = served
    bad = [
        b"not json",
        b'{"v":1,"id":"a","cmd":"grasp","target":{"position":[NaN,0,0],"yaw":0}}',
        b'{"v":1,"id":"b","cmd":"grasp","target":{"position":[0,0,0],"yaw":"x"}}',
        b'{"v":1,"id":"c","cmd":"format_disk"}',
        b'{"v":1,"id":"d","cmd":"arm","extra":1}',
        b'{"v":1,"cmd":"arm"}',
        b"\xff\xfe",
        b'{"v":1,"id":"e","cmd":"arm","pad":"' + b"x" * (2 * MAX_REQUEST_BYTES) + b'"}',
    ]
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        replies = [await c.ask(raw) for raw in bad]
        await c.send(request("arm", "two-frames"), b"second payload")
        frames = await asyncio.wait_for(c.sock.recv_multipart(), 5)
        replies.append(json.loads(frames[-1]))
        ok = await c.ask(request("arm", "fine"))
    finally:
        c.close()
    assert all(r["accepted"] is False and r["reason"] for r in replies)
    assert all(r["phase"] == "IDLE" for r in replies)
    assert replies[2]["id"] == "b" and replies[3]["id"] == "c"
    assert "too large" in replies[7]["reason"]
    assert server.counters.invalid == len(bad) + 1
    assert ok["accepted"] is True
    assert [cmd.request_id for cmd in handler.calls] == ["fine"]


async def test_duplicate_request_answered_from_cache_not_executed_twice(served, keydir):
    server, handler = served
    payload = request("takeoff", "once")
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        first = await c.ask(payload)
        second = await c.ask(payload)
        conflict = await c.ask(request("kill", "once"))
    finally:
        c.close()
    assert first == second and first["accepted"] is True
    assert conflict["accepted"] is False and "already used" in conflict["reason"]
    assert [cmd.name for cmd in handler.calls] == ["takeoff"]
    assert server.counters.duplicates == 1 and server.counters.id_conflicts == 1


async def test_replay_from_a_new_connection_is_not_executed_twice(served, keydir):
    server, handler = served
    payload = request("grasp", "replay-me")
    for _ in range(2):
        c = Client(server.command_endpoint, keydir, "ground")
        try:
            assert (await c.ask(payload))["accepted"] is True
        finally:
            c.close()
    assert len(handler.calls) == 1 and server.counters.duplicates == 1


async def test_oversized_frame_drops_the_connection_and_the_server_keeps_serving(served, keydir):
    server, handler = served
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        await c.send(b"x" * (MAX_WIRE_BYTES * 4))
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(c.sock.recv_multipart(), 0.5)
    finally:
        c.close()
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        assert (await c.ask(request("arm", "after-huge")))["accepted"] is True
    finally:
        c.close()
    assert [cmd.request_id for cmd in handler.calls] == ["after-huge"]


async def test_handler_failure_is_a_rejection_not_a_crash(keydir):
    def broken(cmd: Command) -> Reply:
        raise RuntimeError("mission exploded")

    server = CommandServer(curve_cfg(), broken, lambda: STATUS, keydir)
    await server.start()
    task = asyncio.create_task(server.run())
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        r1 = await c.ask(request("arm", "x1"))
        r2 = await c.ask(request("status", "x2"))
    finally:
        c.close()
        await server.close()
        await task
    assert r1["accepted"] is False and "mission exploded" in r1["reason"]
    assert r2["accepted"] is True
    assert server.counters.handler_errors == 1


async def test_grasp_target_reaches_the_handler(served, keydir):
    server, handler = served
    raw = (
        b'{"v":1,"id":"g","cmd":"grasp","t":%.3f,"target":{"position":[1.5,-0.25,0.8],'
        % (time.time())
        + b'"yaw":1.0}}'
    )
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        assert (await c.ask(raw))["accepted"] is True
    finally:
        c.close()
    assert handler.calls[0].target.position == (1.5, -0.25, 0.8)
    assert handler.calls[0].target.yaw == 1.0


# --------------------------------------------------------------------------- status


async def test_status_command_is_answered_without_the_handler(served, keydir):
    server, handler = served
    c = Client(server.command_endpoint, keydir, "ground")
    try:
        reply = await c.ask(request("status", "s"))
    finally:
        c.close()
    assert reply["accepted"] is True and reply["phase"] == "IDLE"
    assert reply["status"]["battery_v"] == 16.2 and reply["status"]["pos"] == [0.0, 1.0, None]
    assert handler.calls == []


def status_subscriber(endpoint: str, keydir: Path, key: str | None) -> tuple:
    ctx = zmq.asyncio.Context()
    sub = ctx.socket(zmq.SUB)
    sub.linger = 0
    if key is not None:
        sub.curve_serverkey = load_public_key(str(keydir / "drone.key"))
        sub.curve_publickey, sub.curve_secretkey = load_secret_keypair(keydir / f"{key}.key_secret")
    sub.subscribe(STATUS_TOPIC)
    sub.connect(endpoint)
    return ctx, sub


async def test_status_is_published_to_listed_subscribers_only(served, keydir):
    server, _ = served
    subs = {k: status_subscriber(server.status_endpoint, keydir, k) for k in ("ground", None)}
    try:
        msgs = []
        for _ in range(3):
            topic, raw = await asyncio.wait_for(subs["ground"][1].recv_multipart(), 5)
            assert topic == STATUS_TOPIC
            msgs.append(json.loads(raw))
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(subs[None][1].recv_multipart(), 0.3)
    finally:
        for ctx, sub in subs.values():
            sub.close(0)
            ctx.term()
    seqs = [m["seq"] for m in msgs]
    assert seqs == sorted(seqs) and len(set(seqs)) == 3
    assert all(m["v"] == 1 and m["phase"] == "IDLE" and m["pos"][2] is None for m in msgs)
    assert server.counters.status_published >= 3


async def test_failing_status_provider_is_counted(keydir):
    def provider() -> dict:
        raise ValueError("estimator not ready")

    server = CommandServer(curve_cfg(), RecordingHandler(), provider, keydir)
    await server.start()
    try:
        assert server.publish_status_once() is False
    finally:
        await server.close()
    assert server.counters.status_errors == 1 and server.counters.status_published == 0


# --------------------------------------------------------------------------- swooper-ctl


def ctl_args(server: CommandServer, keydir: Path, key: str = "ground") -> list[str]:
    return [
        "--endpoint",
        server.command_endpoint,
        "--status-endpoint",
        server.status_endpoint,
        "--server-key",
        str(keydir / "drone.key"),
        "--key",
        str(keydir / f"{key}.key_secret"),
    ]


async def run_ctl(argv: list[str], capsys) -> tuple[int, str, str]:
    code = await asyncio.to_thread(ctl_main, argv)
    out, err = capsys.readouterr()
    return code, out, err


async def test_ctl_end_to_end_accepted_rejected_status(served, keydir, capsys):
    server, handler = served
    code, out, _ = await run_ctl([*ctl_args(server, keydir), "arm"], capsys)
    assert code == 0 and "arm: accepted (phase ARMED)" in out
    code, out, _ = await run_ctl([*ctl_args(server, keydir), "disarm"], capsys)
    assert code == 1 and "rejected: already disarmed" in out
    code, out, _ = await run_ctl(["status", "--json", *ctl_args(server, keydir)], capsys)
    assert code == 0 and json.loads(out)["status"]["phase"] == "IDLE"
    assert [c.name for c in handler.calls] == ["arm", "disarm"]


async def test_ctl_grasp_target_in_degrees(served, keydir, capsys):
    server, handler = served
    argv = [*ctl_args(server, keydir), "grasp", "--target", "1", "2", "0.5", "90"]
    code, _, _ = await run_ctl(argv, capsys)
    assert code == 0
    assert handler.calls[0].target.position == (1.0, 2.0, 0.5)
    assert handler.calls[0].target.yaw == pytest.approx(math.pi / 2)


async def test_ctl_unknown_key_is_an_error(served, keydir, capsys):
    server, handler = served
    code, _, err = await run_ctl([*ctl_args(server, keydir, "stranger"), "kill"], capsys)
    assert code == 2 and "refused this key" in err
    assert handler.calls == []


async def test_ctl_without_keys_against_curve_server_fails(served, keydir, capsys):
    server, handler = served
    argv = ["--endpoint", server.command_endpoint, "--timeout", "1", "kill"]
    code, _, err = await run_ctl(argv, capsys)
    assert code == 2 and "handshake failed" in err and handler.calls == []


async def test_ctl_status_watch(served, keydir, capsys):
    server, _ = served
    argv = ["status", "--watch", "--count", "2", "--json", *ctl_args(server, keydir)]
    code, out, _ = await run_ctl(argv, capsys)
    lines = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and len(lines) == 2 and lines[1]["seq"] > lines[0]["seq"]


async def test_ctl_options_from_environment(served, keydir, capsys, monkeypatch):
    server, handler = served
    monkeypatch.setenv("SWOOPER_CTL_ENDPOINT", server.command_endpoint)
    monkeypatch.setenv("SWOOPER_CTL_SERVER_KEY", str(keydir / "drone.key"))
    monkeypatch.setenv("SWOOPER_CTL_KEY", str(keydir / "ground.key_secret"))
    code, _, _ = await run_ctl(["land"], capsys)
    assert code == 0 and handler.calls[0].name == "land"


def test_ctl_timeout_when_nobody_listens(capsys):
    with zmq.Context() as ctx, ctx.socket(zmq.ROUTER) as s:
        port = s.bind_to_random_port("tcp://127.0.0.1")
    code = ctl_main(["--endpoint", f"tcp://127.0.0.1:{port}", "--timeout", "0.2", "status"])
    assert code == 2 and "no reply" in capsys.readouterr().err


def test_ctl_bad_arguments_exit_2(tmp_path, capsys):
    assert ctl_main(["selfdestruct"]) == 2
    assert ctl_main(["grasp", "--target", "1", "2"]) == 2
    assert ctl_main(["--server-key", "x" * 40, "arm"]) == 2
    assert ctl_main(["--key", str(tmp_path / "none"), "--server-key", "y", "arm"]) == 2
    assert "both --server-key and --key" in capsys.readouterr().err


def test_ctl_keys_creates_a_private_pair(tmp_path, capsys):
    assert ctl_main(["keys", str(tmp_path / "k"), "--name", "station"]) == 0
    out = capsys.readouterr().out
    secret = tmp_path / "k" / "station.key_secret"
    assert stat.S_IMODE(os.stat(secret).st_mode) == 0o600
    pub, _ = load_secret_keypair(secret)
    assert pub.decode() in out
    assert load_public_key(str(tmp_path / "k" / "station.key")) == pub
    assert ctl_main(["keys", str(tmp_path / "k"), "--name", "station"]) == 2
    assert ctl_main(["keys", str(tmp_path / "k"), "--name", "station", "--force"]) == 0
    assert load_secret_keypair(secret)[0] != pub


async def test_ctl_as_a_separate_process(served, keydir):
    server, handler = served
    repo = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(repo)}
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "swooper_rt.ground.ctl",
        *ctl_args(server, keydir),
        "--json",
        "takeoff",
        stdout=asyncio.subprocess.PIPE,
        env=env,
    )
    out, _ = await asyncio.wait_for(proc.communicate(), 30)
    assert proc.returncode == 0
    assert json.loads(out)["accepted"] is True and handler.calls[0].name == "takeoff"
