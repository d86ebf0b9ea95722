"""A replayed or reordered ground-link request is never executed twice; unsafe keys refused.

The server executes a request only within REPLAY_WINDOW_S of its send time and remembers
every request of that window (before, a bounded cache forgot a request after 1024 others,
and on a plaintext link every client shared one key).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swooper_rt.config import ConfigError, GroundConfig
from swooper_rt.ground.keys import create_keypair
from swooper_rt.ground.protocol import Command, Reply, encode_request
from swooper_rt.ground.server import MAX_REMEMBERED, REPLAY_WINDOW_S, CommandServer

T0 = 1_718_000_000.0


class Drone:
    """A server with a settable clock whose handler counts executions per request id."""

    def __init__(self) -> None:
        self.executed: list[str] = []
        self.server = CommandServer(
            GroundConfig(), self.handle, lambda: {"phase": "HOVER"}, Path(".")
        )
        self.now = T0
        self.server.clock = lambda: self.now

    def handle(self, cmd: Command) -> Reply:
        self.executed.append(cmd.request_id)
        return Reply(True, "", "HOVER")

    def send(self, payload: bytes, client: str = "anonymous") -> dict:
        return json.loads(self.server.handle_request(payload, client))


def test_a_replay_after_thousands_of_requests_is_not_executed_again() -> None:
    d = Drone()
    first = encode_request("land", "the-one", sent_unix=T0)
    assert d.send(first)["accepted"]
    for k in range(3000):
        d.send(encode_request("status", f"other-{k}", sent_unix=T0 + k * 1e-3))
    assert d.send(first)["accepted"]  # the cached answer, not a second execution
    assert d.executed.count("the-one") == 1
    assert d.server.counters.duplicates == 1


def test_a_replay_after_the_window_is_refused_as_stale() -> None:
    d = Drone()
    first = encode_request("land", "old", sent_unix=T0)
    d.send(first)
    d.now = T0 + REPLAY_WINDOW_S + 1.0
    d.send(encode_request("status", "later", sent_unix=d.now))  # lets the memory forget
    reply = d.send(first)
    assert not reply["accepted"] and "outside the" in reply["reason"]
    assert d.executed == ["old"] and d.server.counters.stale == 1


def test_reordered_requests_each_run_once() -> None:
    d = Drone()
    a = encode_request("arm", "a", sent_unix=T0)
    b = encode_request("takeoff", "b", sent_unix=T0 + 0.5)
    d.now = T0 + 1.0
    for p in (b, a, b, a):
        d.send(p)
    assert sorted(d.executed) == ["a", "b"]


def test_a_request_from_a_clock_far_off_is_refused_with_the_reason() -> None:
    d = Drone()
    reply = d.send(encode_request("arm", "x", sent_unix=T0 - 3600))
    assert not reply["accepted"] and "check time sync" in reply["reason"]
    assert d.executed == []


def test_a_full_memory_refuses_new_requests_instead_of_forgetting() -> None:
    d = Drone()
    for k in range(MAX_REMEMBERED):
        d.send(encode_request("status", f"s{k}", sent_unix=T0))
    reply = d.send(encode_request("land", "one-more", sent_unix=T0))
    assert not reply["accepted"] and d.server.counters.busy == 1
    assert d.send(encode_request("status", "s0", sent_unix=T0))["accepted"]  # still known


@settings(max_examples=80, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 30), st.floats(0.0, 20.0), st.sampled_from(["k1", "k2"])),
        min_size=1,
        max_size=120,
    )
)
def test_no_request_id_ever_runs_twice(steps: list[tuple[int, float, str]]) -> None:
    """Sends and replays of 31 requests from two clients, the clock moving on meanwhile:
    every (client, id) is executed at most once."""
    d = Drone()
    sent: dict[int, float] = {}
    runs: dict[tuple[str, str], int] = {}
    for k, advance, client in steps:
        d.now += advance
        payload = encode_request("arm", f"r{k}", sent_unix=sent.setdefault(k, d.now))
        before = len(d.executed)
        d.send(payload, client)
        if len(d.executed) > before:
            runs[client, f"r{k}"] = runs.get((client, f"r{k}"), 0) + 1
    assert all(n == 1 for n in runs.values()), runs


# ----------------------------------------------------------------------------- keys


def test_a_world_readable_drone_secret_key_is_refused_at_start(tmp_path: Path) -> None:
    _, secret = create_keypair(tmp_path, "drone")
    public, _ = create_keypair(tmp_path, "ground")
    os.chmod(secret, 0o644)
    cfg = GroundConfig(
        enabled=True,
        command_bind="tcp://127.0.0.1:*",
        status_bind="tcp://127.0.0.1:*",
        server_secret_key=str(secret),
        authorized_keys=[str(public)],
    )
    from swooper_rt.ground.server import resolve_security

    with pytest.raises(ConfigError) as err:
        resolve_security(cfg, tmp_path, "drone.yaml")
    assert err.value.key == "ground.server_secret_key" and "every user" in err.value.message
    os.chmod(secret, 0o640)
    assert resolve_security(cfg, tmp_path, "drone.yaml").curve


def test_an_authorized_key_that_is_a_fifo_is_refused_unread(tmp_path: Path) -> None:
    _, secret = create_keypair(tmp_path, "drone")
    os.mkfifo(tmp_path / "ground.key")
    cfg = GroundConfig(
        enabled=True,
        command_bind="tcp://127.0.0.1:*",
        status_bind="tcp://127.0.0.1:*",
        server_secret_key=str(secret),
        authorized_keys=[str(tmp_path / "ground.key")],
    )
    from swooper_rt.ground.server import resolve_security

    with pytest.raises(ConfigError) as err:
        resolve_security(cfg, tmp_path, "drone.yaml")
    assert err.value.key == "ground.authorized_keys[0]" and "FIFO" in err.value.message
