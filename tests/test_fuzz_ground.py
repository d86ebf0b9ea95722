"""Ground-link fuzzing beyond tests/test_ground_*.py: random request payloads and mutations
of valid requests (in-process and over real ZMQ on loopback), random multipart framing,
and replays of many earlier requests in shuffled order.

Properties: the server never raises; every payload is counted once; what is not a
valid request is answered with a rejection and never reaches the handler; a valid
request is executed once however often, and in whatever order, it is replayed within
the reply cache (:data:`MAX_REMEMBERED` requests per server).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import random
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import zmq
import zmq.asyncio
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swooper_rt.config import GroundConfig
from swooper_rt.ground import Command, CommandServer, Reply
from swooper_rt.ground.protocol import COMMANDS, ProtocolError, encode_request, parse_request
from swooper_rt.ground.server import MAX_REMEMBERED

EXAMPLES = int(os.environ.get("SWOOPER_FUZZ_EXAMPLES", "100"))
FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
STATUS = {"phase": "IDLE"}


class RecordingHandler:
    def __init__(self) -> None:
        self.calls: list[Command] = []

    def __call__(self, cmd: Command) -> Reply:
        self.calls.append(cmd)
        return Reply(True, "", "HOVER")


def loopback_cfg() -> GroundConfig:
    return GroundConfig(
        enabled=True, command_bind="tcp://127.0.0.1:*", status_bind="tcp://127.0.0.1:*"
    )


# ------------------------------------------------------------------ strategies

json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**40), 10**40),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=70),
)
json_values = st.recursive(
    json_scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


@st.composite
def mutated_request(draw: st.DrawFn) -> bytes:
    """A valid request with one key dropped, added, or given a random value."""
    obj: dict[str, Any] = {
        "v": 1,
        "id": draw(st.from_regex(r"[A-Za-z0-9_.:-]{1,64}", fullmatch=True)),
        "cmd": draw(st.sampled_from(COMMANDS)),
        "t": time.time(),
    }
    if obj["cmd"] == "grasp" and draw(st.booleans()):
        obj["target"] = {"position": [0.9, 0.0, 0.6], "yaw": 0.0}
    key = draw(
        st.sampled_from(["v", "id", "cmd", "t", "target", "extra", "target.position", "target.yaw"])
    )
    action = draw(st.sampled_from(["drop", "set"]))
    value = draw(json_values)
    if key.startswith("target."):
        target = obj.setdefault("target", {"position": [0.0, 0.0, 0.0], "yaw": 0.0})
        sub = key.split(".")[1]
        if action == "drop":
            del target[sub]
        else:
            target[sub] = value
    elif action == "drop":
        obj.pop(key, None)
    else:
        obj[key] = value
    text = json.dumps(obj)
    if draw(st.booleans()):
        text = draw(st.sampled_from([text, text.replace("0.0", "1e999"), text[:-1], text + "x"]))
    return text.encode()


payloads = st.one_of(
    mutated_request(),
    st.binary(max_size=200),
    json_values.map(lambda v: json.dumps(v).encode()),
)


# ------------------------------------------------------------------ in-process


@FUZZ
@given(payload=payloads)
def test_parse_request_raises_only_protocol_error(payload: bytes) -> None:
    try:
        cmd = parse_request(payload, "k")
    except ProtocolError as exc:
        assert exc.reason
        return
    assert cmd.name in COMMANDS and cmd.client == "k"
    if cmd.target is not None:
        assert all(math.isfinite(p) and abs(p) <= 1000.0 for p in cmd.target.position)


@FUZZ
@given(batch=st.lists(payloads, min_size=1, max_size=20))
def test_server_answers_every_payload_counts_it_once_and_runs_only_valid_ones(
    batch, tmp_path
) -> None:
    handler = RecordingHandler()
    server = CommandServer(loopback_cfg(), handler, lambda: STATUS, tmp_path)
    expected_calls = []
    seen: dict[str, bytes] = {}
    for p in batch:
        try:
            cmd = parse_request(p, "k")
        except ProtocolError:
            cmd = None
        reply = json.loads(server.handle_request(p, "k"))
        assert isinstance(reply["accepted"], bool)
        if cmd is None:
            assert reply["accepted"] is False and reply["reason"]
        elif cmd.request_id not in seen and cmd.name != "status":
            expected_calls.append(cmd.request_id)
        if cmd is not None:
            seen.setdefault(cmd.request_id, p)
    assert server.counters.received == len(batch)
    assert [c.request_id for c in handler.calls] == expected_calls


# ------------------------------------------------------------------ over ZMQ


@pytest.fixture
async def served(tmp_path: Path) -> AsyncIterator[tuple[CommandServer, RecordingHandler]]:
    handler = RecordingHandler()
    server = CommandServer(loopback_cfg(), handler, lambda: STATUS, tmp_path)
    await server.start()
    task = asyncio.create_task(server.run())
    yield server, handler
    await server.close()
    await task


class Dealer:
    """A raw DEALER client on loopback (REQ framing: empty delimiter, then payload frames)."""

    def __init__(self, endpoint: str) -> None:
        self.ctx = zmq.asyncio.Context()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.linger = 0
        self.sock.connect(endpoint)

    async def send(self, *frames: bytes) -> None:
        await self.sock.send_multipart([b"", *frames])

    async def recv(self, timeout: float = 5.0) -> dict:
        frames = await asyncio.wait_for(self.sock.recv_multipart(), timeout)
        return json.loads(frames[-1])

    def close(self) -> None:
        self.sock.close(0)
        self.ctx.term()


async def test_random_payloads_and_framings_over_zmq_never_stop_the_server(served) -> None:
    server, handler = served
    rnd = random.Random(21)
    c = Dealer(server.command_endpoint)
    try:
        sent = 0
        for k in range(max(40, EXAMPLES // 2)):
            n_frames = rnd.choice([1, 1, 1, 2, 3, 50])
            frames = [rnd.randbytes(rnd.randrange(0, 300)) for _ in range(n_frames)]
            if n_frames == 1 and frames[0] and rnd.random() < 0.3:
                frames[0] = b'{"v":1,"id":"x%d","cmd":"arm","v":2}' % k  # duplicate key
            await c.send(*frames)
            reply = await c.recv()
            assert reply["accepted"] is False and reply["reason"], reply
            sent += 1
        await c.send(encode_request("arm", "after-garbage"))
        ok = await c.recv()
    finally:
        c.close()
    assert ok["accepted"] is True
    assert server.counters.invalid == sent
    assert [cmd.request_id for cmd in handler.calls] == ["after-garbage"]


async def test_shuffled_replays_of_many_requests_are_never_executed_twice(served) -> None:
    server, handler = served
    n = 200
    requests = [encode_request(COMMANDS[k % len(COMMANDS)], f"req-{k}") for k in range(n)]
    c = Dealer(server.command_endpoint)
    try:
        first = []
        for r in requests:
            await c.send(r)
            first.append(await c.recv())
        order = list(range(n)) * 2
        random.Random(22).shuffle(order)
        for k in order:
            await c.send(requests[k])
            again = await c.recv()
            assert again == first[k], f"replay of req-{k} answered differently"
    finally:
        c.close()
    executed = [cmd.request_id for cmd in handler.calls]
    assert len(executed) == len(set(executed))
    assert set(executed) == {
        f"req-{k}" for k in range(n) if COMMANDS[k % len(COMMANDS)] != "status"
    }
    assert server.counters.duplicates == 2 * n
    assert n < MAX_REMEMBERED, "replays here stay inside the reply cache window"


async def test_huge_but_finite_target_values_are_rejected_over_zmq(served) -> None:
    server, handler = served
    bad = [
        b'{"v":1,"id":"h1","cmd":"grasp","target":{"position":[1e308,0,0],"yaw":0}}',
        b'{"v":1,"id":"h2","cmd":"grasp","target":{"position":[0,0,0],"yaw":1e308}}',
        b'{"v":1,"id":"h3","cmd":"grasp","target":{"position":[' + b"9" * 3000 + b',0,0],"yaw":0}}',
        b'{"v":1,"id":"h4","cmd":"grasp","t":%.3f,' % time.time()
        + b'"target":{"position":[0,0,0],"yaw":-1e-320}}',
        b'{"v":' + b"1" + b"0" * 2000 + b',"id":"h5","cmd":"arm"}',
    ]
    c = Dealer(server.command_endpoint)
    try:
        replies = []
        for b in bad:
            await c.send(b)
            replies.append(await c.recv())
    finally:
        c.close()
    assert [r["accepted"] for r in replies] == [False, False, False, True, False]
    assert [cmd.request_id for cmd in handler.calls] == ["h4"]
