"""Ground-link wire format: strict request validation, reply and status encoding."""

from __future__ import annotations

import dataclasses
import enum
import json
import math

import numpy as np
import pytest

from swooper_rt.ground.protocol import (
    COMMANDS,
    MAX_REQUEST_BYTES,
    Command,
    GraspTarget,
    ProtocolError,
    Reply,
    decode_reply,
    dumps,
    encode_reply,
    encode_request,
    parse_json,
    parse_request,
    to_jsonable,
)


def req(**fields) -> bytes:
    obj = {"v": 1, "id": "r1", "cmd": "arm", "t": 1718000000.0, **fields}
    return json.dumps(obj).encode()


@pytest.mark.parametrize("name", COMMANDS)
def test_every_command_round_trips(name):
    cmd = parse_request(encode_request(name, "abc-1", sent_unix=5.0), client="KEY")
    assert cmd == Command(name=name, request_id="abc-1", client="KEY", sent_unix=5.0)


def test_grasp_target_round_trips():
    target = GraspTarget(position=(1.0, -0.5, 0.75), yaw=math.pi / 2)
    cmd = parse_request(encode_request("grasp", "g1", target))
    assert cmd.target == target


GRASP = b'{"v":1,"id":"r","cmd":"grasp","target":'
BAD = {
    "not json": b"{arm",
    "not utf-8": b'{"v":1,"id":"\xff","cmd":"arm"}',
    "top-level list": b'["arm"]',
    "NaN literal": GRASP + b'{"position":[NaN,0,0],"yaw":0}}',
    "Infinity literal": GRASP + b'{"position":[0,0,0],"yaw":Infinity}}',
    "overflowing float": GRASP + b'{"position":[1e999,0,0],"yaw":0}}',
    "duplicate key": b'{"v":1,"id":"r","cmd":"arm","cmd":"kill"}',
    "deep nesting": b'{"v":1,"id":"r","cmd":"arm","x":' + b"[" * 1500 + b"]" * 1500 + b"}",
    "too large": b'{"v":1,"id":"r","cmd":"arm","pad":"' + b"x" * MAX_REQUEST_BYTES + b'"}',
    "missing version": b'{"id":"r","cmd":"arm"}',
    "string version": req(v="1"),
    "bool version": req(v=True),
    "future version": req(v=2),
    "missing id": b'{"v":1,"cmd":"arm"}',
    "numeric id": req(id=7),
    "empty id": req(id=""),
    "long id": req(id="x" * 65),
    "id with spaces": req(id="a b"),
    "missing cmd": b'{"v":1,"id":"r"}',
    "unknown cmd": req(cmd="selfdestruct"),
    "cmd wrong type": req(cmd=["arm"]),
    "unknown key": req(force=True),
    "target on arm": req(target={"position": [0, 0, 0], "yaw": 0}),
    "target not object": req(cmd="grasp", target=[0, 0, 0, 0]),
    "target short": req(cmd="grasp", target={"position": [0, 0], "yaw": 0}),
    "target strings": req(cmd="grasp", target={"position": ["0", 0, 0], "yaw": 0}),
    "target bools": req(cmd="grasp", target={"position": [True, 0, 0], "yaw": 0}),
    "target far": req(cmd="grasp", target={"position": [0, 0, 5000.0], "yaw": 0}),
    "target yaw huge": req(cmd="grasp", target={"position": [0, 0, 0], "yaw": 100.0}),
    "target no yaw": req(cmd="grasp", target={"position": [0, 0, 0]}),
    "target extra": req(cmd="grasp", target={"position": [0, 0, 0], "yaw": 0, "z": 1}),
}


@pytest.mark.parametrize("raw", BAD.values(), ids=BAD.keys())
def test_bad_requests_raise_protocol_error_with_reason(raw):
    with pytest.raises(ProtocolError) as info:
        parse_request(raw)
    assert info.value.reason


def test_deep_nesting_is_refused_by_the_parser_not_the_size_limit():
    raw = b"[" * 1500 + b"]" * 1500
    assert len(raw) < MAX_REQUEST_BYTES
    with pytest.raises(ProtocolError, match="nested too deeply"):
        parse_json(raw)


def test_rejection_keeps_readable_id_and_command():
    with pytest.raises(ProtocolError) as info:
        parse_request(req(cmd="grasp", target={"position": [0, 0, 0], "yaw": "north"}))
    assert info.value.request_id == "r1" and info.value.command == "grasp"
    assert "yaw" in info.value.reason


def test_reply_encoding_core_keys_win_over_data():
    reply = Reply(True, "", "HOVER", {"accepted": False, "battery_v": np.float32(15.5)})
    obj = decode_reply(encode_reply(reply, "r9", "takeoff"))
    assert obj["accepted"] is True and obj["phase"] == "HOVER" and obj["id"] == "r9"
    assert obj["cmd"] == "takeoff" and obj["battery_v"] == pytest.approx(15.5)


def test_to_jsonable_unpacks_numpy_and_nulls_non_finite():
    value = {"p": np.array([1.0, np.nan, 3.0]), "n": np.int64(4), "inf": float("inf"), "t": (1, 2)}
    assert to_jsonable(value) == {"p": [1.0, None, 3.0], "n": 4, "inf": None, "t": [1, 2]}
    assert json.loads(dumps(value))["p"][1] is None
    with pytest.raises(TypeError):
        to_jsonable({"x": object()})


def test_to_jsonable_handles_dataclasses_and_enums():
    class Level(enum.Enum):
        WARN = 1

    @dataclasses.dataclass
    class Estimate:
        p: np.ndarray
        level: Level

    out = to_jsonable({"est": Estimate(np.zeros(3), Level.WARN)})
    assert out == {"est": {"p": [0.0, 0.0, 0.0], "level": "WARN"}}


def test_decode_reply_rejects_replies_without_core_keys():
    for raw in (b"[]", b'{"v":1,"accepted":"yes","reason":"","phase":""}', b"\xff", b'{"v":2}'):
        with pytest.raises(ProtocolError):
            decode_reply(raw)


def test_encode_request_refuses_what_the_server_would_refuse():
    with pytest.raises(ProtocolError):
        encode_request("arm", "bad id with spaces")
    with pytest.raises(ProtocolError):
        encode_request("land", "r", GraspTarget((0.0, 0.0, 0.0), 0.0))
