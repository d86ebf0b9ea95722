"""Wire format of the ground link: versioned JSON requests, replies and status messages.

JSON over ZMQ, UTF-8, one message per frame. JSON rather than msgpack: the
messages are a few hundred bytes at a few per second, the standard library
parses them, and an operator can read them with any tool.

Request (ground -> drone)::

    {"v": 1, "id": "3f2a...", "cmd": "grasp", "t": 1718000000.25,
     "target": {"position": [x, y, z], "yaw": yaw}}   # target: grasp only, optional

``position`` is the object position in metres (world frame, z up), ``yaw`` the
object yaw in radians. ``id`` (1-64 characters of ``[A-Za-z0-9_.:-]``) names
the request; ``t`` is the sender's wall clock when it sent it (Unix seconds). The
server executes a request only within its replay window of ``t`` and remembers every
request of that window: a repeated id is answered from that memory, an older request
is refused, so a replayed or reordered request is never executed twice.

Reply (drone -> ground)::

    {"v": 1, "id": "3f2a...", "cmd": "grasp", "accepted": true, "reason": "",
     "phase": "HOVER", ...extra fields...}

Status (drone publisher, topic frame ``b"status"``)::

    {"v": 1, "seq": 17, "wall_time": 1718000000.0, "phase": "HOVER", ...}

Every decoding function here is total: bad input raises :class:`ProtocolError`
with a reason, never anything else.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

PROTOCOL_VERSION = 1
MAX_REQUEST_BYTES = 4096
"""Requests longer than this are rejected before they are parsed."""
MAX_POSITION_M = 1000.0
"""Largest accepted absolute target coordinate (m)."""
MAX_YAW_RAD = 4.0 * math.pi
STATUS_TOPIC = b"status"

CommandName = Literal["arm", "takeoff", "grasp", "abort", "land", "disarm", "kill", "status"]
COMMANDS: tuple[str, ...] = get_args(CommandName)

_ID_PATTERN = re.compile(r"[A-Za-z0-9_.:\-]{1,64}")
_REQUEST_KEYS = frozenset({"v", "id", "cmd", "t", "target"})
_TARGET_KEYS = frozenset({"position", "yaw"})


class ProtocolError(ValueError):
    """A message that does not follow the ground-link protocol.

    ``request_id`` and ``command`` carry what could be read before the error,
    so the rejection can still be matched to its request.
    """

    def __init__(self, reason: str, request_id: str | None = None, command: str | None = None):
        super().__init__(reason)
        self.reason = reason
        self.request_id = request_id
        self.command = command


@dataclass(frozen=True)
class GraspTarget:
    """Operator override of the grasp target: object position (m, world) and yaw (rad)."""

    position: tuple[float, float, float]
    yaw: float


@dataclass(frozen=True)
class Command:
    """A validated command from an authenticated ground station.

    ``client`` is the sender's CURVE public key (z85) when the link is
    authenticated, ``"anonymous"`` on an unauthenticated loopback link.
    """

    name: CommandName
    request_id: str
    client: str = "anonymous"
    target: GraspTarget | None = None
    sent_unix: float = math.nan
    """The sender's wall clock when it sent the request (Unix seconds)."""


@dataclass(frozen=True)
class Reply:
    """The answer to one command: accepted or not, why, and the mission phase after it.

    ``data`` holds extra JSON-serialisable fields sent alongside the core keys
    (a core key in ``data`` is overridden by the core value).
    """

    accepted: bool
    reason: str = ""
    phase: str = "unknown"
    data: Mapping[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- JSON helpers


def _reject_constant(name: str) -> Any:
    raise ProtocolError(f"non-finite number {name} is not allowed")


def _unique_object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ProtocolError(f"duplicate key {key!r}")
        out[key] = value
    return out


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ProtocolError(f"number {text[:20]} is out of range")
    return value


def parse_json(raw: bytes) -> Any:
    """Strict JSON decode: UTF-8, finite numbers only, no duplicate keys, bounded size."""
    if len(raw) > MAX_REQUEST_BYTES:
        raise ProtocolError(f"message too large ({len(raw)} > {MAX_REQUEST_BYTES} bytes)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError("message is not UTF-8") from None
    try:
        return json.loads(
            text,
            parse_constant=_reject_constant,
            parse_float=_finite_float,
            object_pairs_hook=_unique_object,
        )
    except ProtocolError:
        raise
    except RecursionError:
        raise ProtocolError("message nested too deeply") from None
    except ValueError as exc:
        raise ProtocolError(f"invalid JSON: {exc}") from None


def to_jsonable(value: Any) -> Any:
    """``value`` as plain JSON types.

    NumPy arrays and scalars become lists and numbers, dataclasses mappings, enums
    their names; non-finite floats become None.
    """
    if isinstance(value, enum.Enum) and not isinstance(value, int | str):
        return value.name
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return to_jsonable(tolist())
    raise TypeError(f"cannot send {type(value).__name__} over the ground link")


def dumps(obj: Mapping[str, Any]) -> bytes:
    """Compact, strict JSON bytes of ``obj`` (after :func:`to_jsonable`)."""
    return json.dumps(to_jsonable(obj), separators=(",", ":"), allow_nan=False).encode()


# --------------------------------------------------------------------------- requests


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _parse_target(raw: Any) -> GraspTarget:
    if not isinstance(raw, dict):
        raise ProtocolError("target must be an object {position: [x, y, z], yaw}")
    unknown = set(raw) - _TARGET_KEYS
    if unknown:
        raise ProtocolError(f"unknown target key(s): {', '.join(sorted(unknown))}")
    if set(raw) != _TARGET_KEYS:
        raise ProtocolError("target needs both position and yaw")
    pos, yaw = raw["position"], raw["yaw"]
    if not isinstance(pos, list) or len(pos) != 3 or not all(_is_number(p) for p in pos):
        raise ProtocolError("target.position must be a list of 3 numbers (m)")
    if any(abs(p) > MAX_POSITION_M for p in pos):
        raise ProtocolError(f"target.position beyond +-{MAX_POSITION_M:g} m")
    if not _is_number(yaw):
        raise ProtocolError("target.yaw must be a number (rad)")
    if abs(yaw) > MAX_YAW_RAD:
        raise ProtocolError("target.yaw beyond +-4 pi rad")
    return GraspTarget(position=(float(pos[0]), float(pos[1]), float(pos[2])), yaw=float(yaw))


def _peek_id(obj: dict[str, Any]) -> str | None:
    rid = obj.get("id")
    return rid if isinstance(rid, str) and _ID_PATTERN.fullmatch(rid) else None


def parse_request(raw: bytes, client: str = "anonymous") -> Command:
    """Decode and validate one request frame; raise :class:`ProtocolError` on any defect."""
    obj = parse_json(raw)
    if not isinstance(obj, dict):
        raise ProtocolError("request must be a JSON object")
    rid = _peek_id(obj)
    cmd = obj.get("cmd") if isinstance(obj.get("cmd"), str) else None
    cmd = cmd if cmd in COMMANDS else None

    def fail(reason: str) -> ProtocolError:
        return ProtocolError(reason, request_id=rid, command=cmd)

    unknown = set(obj) - _REQUEST_KEYS
    if unknown:
        raise fail(f"unknown key(s): {', '.join(sorted(unknown)[:5])}")
    version = obj.get("v")
    if not isinstance(version, int) or isinstance(version, bool):
        raise fail("missing or non-integer protocol version 'v'")
    if version != PROTOCOL_VERSION:
        raise fail(f"unsupported protocol version {version} (server speaks {PROTOCOL_VERSION})")
    if rid is None:
        raise fail("missing or invalid request id (1-64 characters of A-Z a-z 0-9 _ . : -)")
    if "cmd" not in obj:
        raise fail("missing 'cmd'")
    if cmd is None:
        name = obj["cmd"]
        shown = repr(name[:32]) if isinstance(name, str) else type(name).__name__
        raise fail(f"unknown command {shown} (known: {', '.join(COMMANDS)})")
    sent = obj.get("t")
    if not _is_number(sent) or not math.isfinite(float(sent)):
        raise fail("missing or non-numeric send time 't' (Unix seconds)")
    target = None
    if "target" in obj:
        if cmd != "grasp":
            raise fail(f"'target' is only valid for grasp, not {cmd}")
        try:
            target = _parse_target(obj["target"])
        except ProtocolError as exc:
            raise fail(exc.reason) from None
    return Command(
        name=cmd,  # type: ignore[arg-type]
        request_id=rid,
        client=client,
        target=target,
        sent_unix=float(sent),
    )


def encode_request(
    name: str,
    request_id: str,
    target: GraspTarget | None = None,
    sent_unix: float | None = None,
) -> bytes:
    """The request frame for command ``name`` (validated like the server will), sent at
    ``sent_unix`` (default: now)."""
    t = time.time() if sent_unix is None else sent_unix
    obj: dict[str, Any] = {"v": PROTOCOL_VERSION, "id": request_id, "cmd": name, "t": t}
    if target is not None:
        obj["target"] = {"position": list(target.position), "yaw": target.yaw}
    raw = dumps(obj)
    parse_request(raw)
    return raw


# --------------------------------------------------------------------------- replies


def reply_object(reply: Reply, request_id: str | None, command: str | None) -> dict[str, Any]:
    """The JSON object sent for ``reply``: its data, then the core keys on top."""
    obj = dict(to_jsonable(dict(reply.data)))
    obj.update(
        v=PROTOCOL_VERSION,
        id=request_id,
        cmd=command,
        accepted=bool(reply.accepted),
        reason=str(reply.reason),
        phase=str(reply.phase),
    )
    return obj


def encode_reply(reply: Reply, request_id: str | None, command: str | None) -> bytes:
    """The reply frame for ``reply`` to request ``request_id``."""
    return dumps(reply_object(reply, request_id, command))


def decode_reply(raw: bytes) -> dict[str, Any]:
    """A reply frame as a dict; raise :class:`ProtocolError` if it lacks the core keys."""
    obj = _parse_any(raw)
    if not isinstance(obj, dict):
        raise ProtocolError("reply is not a JSON object")
    if obj.get("v") != PROTOCOL_VERSION:
        raise ProtocolError(f"reply has protocol version {obj.get('v')!r}")
    if not isinstance(obj.get("accepted"), bool):
        raise ProtocolError("reply lacks a boolean 'accepted'")
    if not isinstance(obj.get("reason"), str) or not isinstance(obj.get("phase"), str):
        raise ProtocolError("reply lacks 'reason' or 'phase'")
    return obj


def decode_status(raw: bytes) -> dict[str, Any]:
    """A status frame as a dict; raise :class:`ProtocolError` if it is not one."""
    obj = _parse_any(raw)
    if not isinstance(obj, dict) or obj.get("v") != PROTOCOL_VERSION:
        raise ProtocolError("status is not a version-1 JSON object")
    return obj


def _parse_any(raw: bytes) -> Any:
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolError(f"invalid JSON: {exc}") from None
