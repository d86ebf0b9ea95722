"""The drone's ground-link server: a ZMQ ROUTER for commands and a PUB for status.

Commands arrive on ``ground.command_bind`` (clients use REQ, or DEALER with an
empty delimiter frame), are validated by :mod:`.protocol` and handed to the
``handler`` one at a time on the event loop. ``status`` is answered here from
``status_provider`` without calling the handler. A request is executed only within
:data:`REPLAY_WINDOW_S` of its send time (``t``, the sender's wall clock), and every
request of that window is remembered: a repeated id from the same client is answered
from that memory, a request older than the window is refused. So a retried, replayed or
reordered request is never executed twice, however many others came between (the
memory forgets a request only once a replay of it would be refused as stale; it is
bounded by :data:`MAX_REMEMBERED`, beyond which new requests are refused, not old ones
forgotten). The window needs the drone's and the ground station's clocks within a few
seconds of each other (NTP; the unit waits for ``time-sync.target``).

With ``ground.server_secret_key`` set, both sockets are CURVE servers and
pyzmq's ZAP authenticator admits only the public keys in
``ground.authorized_keys``; an unlisted client never completes the handshake,
so none of its messages reach this code. Without a secret key the server only
binds to loopback (a laptop HIL setup) and warns.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq
import zmq.asyncio
from zmq.auth.base import Authenticator

from swooper_rt.config import ConfigError, GroundConfig
from swooper_rt.ground.keys import KeyFileError, load_public_key, load_secret_keypair
from swooper_rt.ground.protocol import (
    PROTOCOL_VERSION,
    STATUS_TOPIC,
    Command,
    ProtocolError,
    Reply,
    dumps,
    encode_reply,
    parse_request,
)

log = logging.getLogger(__name__)

ZAP_DOMAIN = "swooper"
MAX_WIRE_BYTES = 65536
"""libzmq drops the connection of a peer that sends a frame larger than this."""
REPLAY_WINDOW_S = 30.0
"""A request is executed only if its send time is within this of the drone's clock (s)."""
MAX_REMEMBERED = 4096
"""Most requests remembered at once (one window's worth): beyond it, requests are refused."""
STATUS_HWM = 16

CommandHandler = Callable[[Command], Reply]
StatusProvider = Callable[[], Mapping[str, Any]]


@dataclass
class ServerCounters:
    """What the server has seen since start; every request lands in exactly one outcome."""

    received: int = 0
    accepted: int = 0
    rejected: int = 0
    """Valid commands the handler refused."""
    invalid: int = 0
    """Malformed requests: bad envelope, JSON, types, values, unknown command, too large."""
    duplicates: int = 0
    """Repeated request ids answered from the cache."""
    stale: int = 0
    """Requests sent outside the replay window (replays, or a clock far off): refused."""
    busy: int = 0
    """Requests refused because the window's memory was full."""
    id_conflicts: int = 0
    """A known request id with a different body: refused."""
    handler_errors: int = 0
    internal_errors: int = 0
    auth_accepted: int = 0
    auth_denied: int = 0
    status_published: int = 0
    status_errors: int = 0


@dataclass(frozen=True)
class LinkSecurity:
    """The resolved CURVE setup: server keys and allowed client keys (all z85), or none."""

    server_public: bytes | None
    server_secret: bytes | None
    authorized: frozenset[bytes]

    @property
    def curve(self) -> bool:
        return self.server_secret is not None


_LOOPBACK_NAMES = {"localhost", "ip6-localhost", "ip6-loopback"}


def is_loopback_endpoint(endpoint: str) -> bool:
    """True if a bind endpoint is reachable only from this host.

    ``ipc://`` and ``inproc://`` are local; ``tcp://`` is local when its host
    is 127.0.0.0/8, ::1 or localhost. Wildcards, interface names, other
    addresses and other transports are not.
    """
    transport, sep, rest = endpoint.partition("://")
    if not sep:
        return False
    if transport in ("ipc", "inproc"):
        return True
    if transport != "tcp":
        return False
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    if ";" in host:
        host = host.split(";", 1)[1]
    host = host.strip("[]")
    if host.lower() in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def resolve_security(
    cfg: GroundConfig, config_dir: Path, config_name: str = "config"
) -> LinkSecurity:
    """Check the ground config and load its keys; raise :class:`ConfigError` if unsafe or broken.

    Refused: a non-loopback bind without ``server_secret_key``; CURVE with no
    authorised keys; authorised keys without a server key; unreadable keys.
    """
    if not cfg.server_secret_key:
        if cfg.authorized_keys:
            raise ConfigError(
                config_name,
                "ground.server_secret_key",
                "authorized_keys are listed but no server_secret_key is set, so they would"
                " not be enforced; set the drone's secret key file",
            )
        for key, endpoint in (("command_bind", cfg.command_bind), ("status_bind", cfg.status_bind)):
            if not is_loopback_endpoint(endpoint):
                raise ConfigError(
                    config_name,
                    f"ground.{key}",
                    f"refusing to bind {endpoint!r} without CURVE authentication: set"
                    " ground.server_secret_key and ground.authorized_keys, or bind to"
                    " loopback (127.0.0.1, ::1, ipc://)",
                )
        return LinkSecurity(None, None, frozenset())
    try:
        public, secret = load_secret_keypair(_resolve(cfg.server_secret_key, config_dir))
    except KeyFileError as exc:
        raise ConfigError(config_name, "ground.server_secret_key", str(exc)) from None
    if not cfg.authorized_keys:
        raise ConfigError(
            config_name,
            "ground.authorized_keys",
            "CURVE is on but no ground-station key is authorised: nobody could connect",
        )
    allowed = set()
    for i, spec in enumerate(cfg.authorized_keys):
        try:
            allowed.add(load_public_key(spec, config_dir))
        except KeyFileError as exc:
            raise ConfigError(config_name, f"ground.authorized_keys[{i}]", str(exc)) from None
    return LinkSecurity(public, secret, frozenset(allowed))


def _resolve(path: str, base: Path) -> Path:
    p = Path(path).expanduser()
    return p if p.is_absolute() else base / p


class _KeyList:
    """ZAP credentials provider: a fixed set of z85 keys; counts decisions."""

    def __init__(self, allowed: frozenset[bytes], counters: ServerCounters) -> None:
        self.allowed = allowed
        self.counters = counters

    def callback(self, domain: str, key: bytes) -> bool:
        ok = key in self.allowed
        if ok:
            self.counters.auth_accepted += 1
        else:
            self.counters.auth_denied += 1
            log.warning("ground link: refused CURVE client key %s", key.decode("ascii", "replace"))
        return ok


class _LoopAuthenticator(Authenticator):
    """ZAP on the event loop, stopped in order: the task polling the ZAP socket ends before
    the socket closes. (pyzmq's ``AsyncioAuthenticator.stop`` closes the socket under a
    pending poll, whose descriptor stays registered with the loop: on the daemon's
    ``select`` loop every stop then ended in ``OSError: [Errno 9] Bad file descriptor``.)"""

    def start(self) -> None:
        super().start()
        self._poller = zmq.asyncio.Poller()
        self._poller.register(self.zap_socket, zmq.POLLIN)
        self._task: asyncio.Task[None] | None = asyncio.create_task(
            self._serve(), name="ground-zap"
        )

    async def _serve(self) -> None:
        while True:
            events = dict(await self._poller.poll())
            if self.zap_socket in events:
                await self.handle_zap_message(self.zap_socket.recv_multipart())

    async def aclose(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            await asyncio.sleep(0)  # the poll's done-callbacks remove its reader
            self._poller.unregister(self.zap_socket)
        super().stop()


@dataclass
class _Cached:
    payload: bytes
    reply: bytes
    sent_unix: float


class CommandServer:
    """Ground-link server: commands on a ROUTER, status on a PUB, both CURVE when configured.

    ``handler`` executes a validated command and returns the :class:`Reply`;
    it is called on the event loop and must not block. ``status_provider``
    returns the current status as a JSON-able mapping (NumPy values allowed;
    non-finite floats are sent as null); its ``phase`` key is used in
    rejections. Key paths in ``cfg`` are resolved against ``config_dir``.
    """

    def __init__(
        self,
        cfg: GroundConfig,
        handler: CommandHandler,
        status_provider: StatusProvider,
        config_dir: Path,
        *,
        config_name: str = "config",
    ) -> None:
        self.cfg = cfg
        self.handler = handler
        self.status_provider = status_provider
        self.config_dir = Path(config_dir)
        self.config_name = config_name
        self.counters = ServerCounters()
        self.security: LinkSecurity | None = None
        self._ctx: zmq.asyncio.Context | None = None
        self._auth: _LoopAuthenticator | None = None
        self._cmd: zmq.asyncio.Socket | None = None
        self._pub: zmq.asyncio.Socket | None = None
        self._pub_sync: zmq.Socket | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._cache: OrderedDict[tuple[str, str], _Cached] = OrderedDict()
        offset = time.time() - time.monotonic()
        self.clock: Callable[[], float] = lambda: offset + time.monotonic()
        """The drone's wall clock for the replay window: set at start, never going back."""
        self._status_seq = 0
        self._closed = asyncio.Event()

    # ------------------------------------------------------------------ lifecycle

    @property
    def command_endpoint(self) -> str:
        """The bound command endpoint (with the real port if bound to ``:*``)."""
        return self._endpoint(self._cmd)

    @property
    def status_endpoint(self) -> str:
        return self._endpoint(self._pub)

    @staticmethod
    def _endpoint(sock: zmq.asyncio.Socket | None) -> str:
        if sock is None:
            raise RuntimeError("server not started")
        return sock.getsockopt_string(zmq.LAST_ENDPOINT)

    async def start(self) -> None:
        """Check the config, start authentication and bind both sockets."""
        self.security = resolve_security(self.cfg, self.config_dir, self.config_name)
        if not self.security.curve:
            log.warning(
                "ground link WITHOUT authentication on %s / %s (loopback only)",
                self.cfg.command_bind,
                self.cfg.status_bind,
            )
        self._ctx = zmq.asyncio.Context()
        try:
            if self.security.curve:
                self._auth = _LoopAuthenticator(self._ctx)
                self._auth.start()
                self._auth.configure_curve_callback(
                    ZAP_DOMAIN, _KeyList(self.security.authorized, self.counters)
                )
            self._cmd = self._bind(zmq.ROUTER, self.cfg.command_bind, "ground.command_bind")
            self._pub = self._bind(zmq.PUB, self.cfg.status_bind, "ground.status_bind")
            self._pub_sync = zmq.Socket.shadow(self._pub.underlying)
        except BaseException:
            await self.close()
            raise
        log.info(
            "ground link on %s (status %s), CURVE %s",
            self.command_endpoint,
            self.status_endpoint,
            "on" if self.security.curve else "off",
        )

    def _bind(self, kind: int, endpoint: str, key: str) -> zmq.asyncio.Socket:
        assert self._ctx is not None and self.security is not None
        sock = self._ctx.socket(kind)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, MAX_WIRE_BYTES)
        if kind == zmq.PUB:
            sock.setsockopt(zmq.SNDHWM, STATUS_HWM)
        if self.security.curve:
            sock.setsockopt(zmq.CURVE_SERVER, 1)
            sock.setsockopt(zmq.CURVE_PUBLICKEY, self.security.server_public)
            sock.setsockopt(zmq.CURVE_SECRETKEY, self.security.server_secret)
            sock.setsockopt(zmq.ZAP_DOMAIN, ZAP_DOMAIN.encode())
        try:
            sock.bind(endpoint)
        except zmq.ZMQError as exc:
            sock.close(0)
            raise ConfigError(self.config_name, key, f"cannot bind {endpoint!r}: {exc}") from None
        return sock

    async def run(self) -> None:
        """Serve commands and publish status until :meth:`close`."""
        if self._cmd is None:
            await self.start()
        self._tasks = [
            asyncio.create_task(self._serve_commands(), name="ground-commands"),
            asyncio.create_task(self._publish_status(), name="ground-status"),
        ]
        try:
            await self._closed.wait()
        finally:
            await self._stop_tasks()

    async def _stop_tasks(self) -> None:
        tasks, self._tasks = self._tasks, []
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, zmq.ZMQError):
                await t

    async def close(self) -> None:
        """Stop serving, close the sockets and the authenticator."""
        self._closed.set()
        await self._stop_tasks()
        for sock in (self._cmd, self._pub):
            if sock is not None:
                sock.close(0)
        self._cmd = self._pub = self._pub_sync = None
        if self._auth is not None:
            await self._auth.aclose()
            self._auth = None
        if self._ctx is not None:
            self._ctx.term()
            self._ctx = None

    # ------------------------------------------------------------------ commands

    async def _serve_commands(self) -> None:
        assert self._cmd is not None
        sock = self._cmd
        while True:
            frames = await sock.recv_multipart(copy=False)
            try:
                out = self.handle_frames(frames)
            except Exception:
                self.counters.internal_errors += 1
                log.exception("ground link: request handling failed")
                continue
            if out is not None:
                try:
                    await sock.send_multipart(out, flags=zmq.NOBLOCK)
                except zmq.ZMQError as exc:
                    log.warning("ground link: reply not sent: %s", exc)

    def handle_frames(self, frames: list[zmq.Frame]) -> list[bytes] | None:
        """Reply frames for one ROUTER message (routing id, envelope, one payload frame)."""
        raw = [f.bytes for f in frames]
        if len(raw) < 2:
            self.counters.received += 1
            self.counters.invalid += 1
            return None
        delimiter = raw.index(b"", 1) if b"" in raw[1:] else 0
        envelope, body = raw[: delimiter + 1], raw[delimiter + 1 :]
        client = _user_id(frames[-1])
        if len(body) != 1:
            self.counters.received += 1
            self.counters.invalid += 1
            reason = f"expected one payload frame, got {len(body)}"
            return [*envelope, self._reject_bytes(reason, None, None)]
        return [*envelope, self.handle_request(body[0], client)]

    def handle_request(self, payload: bytes, client: str) -> bytes:
        """The reply bytes for one request payload from ``client``; never raises."""
        self.counters.received += 1
        try:
            cmd = parse_request(payload, client)
        except ProtocolError as exc:
            self.counters.invalid += 1
            log.info("ground link: invalid request from %s: %s", client, exc.reason)
            return self._reject_bytes(exc.reason, exc.request_id, exc.command)
        key = (client, cmd.request_id)
        cached = self._cache.get(key)
        if cached is not None:
            if cached.payload == payload:
                self.counters.duplicates += 1
                return cached.reply
            self.counters.id_conflicts += 1
            return self._reject_bytes(
                "request id already used for a different request", cmd.request_id, cmd.name
            )
        now = self.clock()
        age = now - cmd.sent_unix
        if abs(age) > REPLAY_WINDOW_S:
            self.counters.stale += 1
            log.warning("ground link: stale %s from %s (%.1f s)", cmd.name, client[:8], age)
            return self._reject_bytes(
                f"request sent {age:+.1f} s from the drone's clock, outside the "
                f"{REPLAY_WINDOW_S:g} s window: a replay, or the clocks differ (check time sync)",
                cmd.request_id,
                cmd.name,
            )
        self._forget_stale(now)
        if len(self._cache) >= MAX_REMEMBERED:
            self.counters.busy += 1
            return self._reject_bytes(
                f"more than {MAX_REMEMBERED} requests within {REPLAY_WINDOW_S:g} s: refused",
                cmd.request_id,
                cmd.name,
            )
        reply = self._execute(cmd)
        out = encode_reply(reply, cmd.request_id, cmd.name)
        self._cache[key] = _Cached(payload, out, cmd.sent_unix)
        return out

    def _forget_stale(self, now: float) -> None:
        """Drop remembered requests (oldest arrival first) that a replay could no longer
        pass the window with."""
        cache = self._cache
        while cache:
            key, first = next(iter(cache.items()))
            if first.sent_unix >= now - REPLAY_WINDOW_S:
                return
            del cache[key]

    def _execute(self, cmd: Command) -> Reply:
        if cmd.name == "status":
            status = self._status()
            if status is None:
                self.counters.rejected += 1
                return Reply(False, "status unavailable", "unknown")
            self.counters.accepted += 1
            return Reply(True, "", str(status.get("phase", "unknown")), {"status": status})
        try:
            reply = self.handler(cmd)
            if not isinstance(reply, Reply):
                raise TypeError(f"handler returned {type(reply).__name__}, not Reply")
            encode_reply(reply, cmd.request_id, cmd.name)
        except Exception as exc:
            self.counters.handler_errors += 1
            log.exception("ground link: handler failed on %s", cmd.name)
            return Reply(False, f"internal error: {exc}", self._phase())
        if reply.accepted:
            self.counters.accepted += 1
        else:
            self.counters.rejected += 1
        log.info(
            "ground link: %s from %s -> %s %s",
            cmd.name,
            cmd.client[:8],
            "accepted" if reply.accepted else "rejected",
            reply.reason,
        )
        return reply

    def _reject_bytes(self, reason: str, request_id: str | None, command: str | None) -> bytes:
        return encode_reply(Reply(False, reason, self._phase()), request_id, command)

    def _status(self) -> dict[str, Any] | None:
        try:
            status = dict(self.status_provider())
            dumps(status)
        except Exception:
            self.counters.status_errors += 1
            log.exception("ground link: status provider failed")
            return None
        return status

    def _phase(self) -> str:
        status = self._status()
        return str(status.get("phase", "unknown")) if status else "unknown"

    # ------------------------------------------------------------------ status

    async def _publish_status(self) -> None:
        assert self._pub is not None
        loop = asyncio.get_running_loop()
        period = 1.0 / self.cfg.status_rate_hz
        deadline = loop.time()
        while True:
            self.publish_status_once()
            deadline += period
            now = loop.time()
            if deadline < now:
                deadline = now
            await asyncio.sleep(deadline - now)

    def publish_status_once(self) -> bool:
        """Publish one status message now; False if the provider failed or the send did."""
        if self._pub_sync is None:
            return False
        status = self._status()
        if status is None:
            return False
        self._status_seq += 1
        msg = {**status, "v": PROTOCOL_VERSION, "seq": self._status_seq, "wall_time": time.time()}
        try:
            self._pub_sync.send_multipart([STATUS_TOPIC, dumps(msg)], flags=zmq.NOBLOCK)
        except zmq.ZMQError:
            self.counters.status_errors += 1
            return False
        self.counters.status_published += 1
        return True


def _user_id(frame: zmq.Frame) -> str:
    """The ZAP user id of a frame's sender (its z85 CURVE key), or ``anonymous``."""
    try:
        uid = frame.get("User-Id")
    except zmq.ZMQError:
        return "anonymous"
    return uid if isinstance(uid, str) and uid else "anonymous"
