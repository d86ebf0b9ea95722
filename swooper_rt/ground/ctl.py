"""``swooper-ctl``: the ground station's command-line client for the drone's ground link.

Examples::

    swooper-ctl keys ~/.swooper --name ground          # make a key pair
    swooper-ctl --endpoint tcp://drone.local:5570 \\
        --server-key drone.key --key ~/.swooper/ground.key_secret arm
    swooper-ctl grasp --target 1.0 0.5 0.8 90          # x y z (m, world), yaw (deg)
    swooper-ctl status --watch --count 10              # follow the status publisher

Options may also come from the environment: ``SWOOPER_CTL_ENDPOINT``,
``SWOOPER_CTL_STATUS_ENDPOINT``, ``SWOOPER_CTL_SERVER_KEY``, ``SWOOPER_CTL_KEY``.
Exit status: 0 accepted, 1 rejected, 2 error or timeout.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, TextIO

import zmq
from zmq.utils.monitor import parse_monitor_message

from swooper_rt.ground.keys import (
    KeyFileError,
    create_keypair,
    load_public_key,
    load_secret_keypair,
)
from swooper_rt.ground.protocol import (
    COMMANDS,
    STATUS_TOPIC,
    GraspTarget,
    ProtocolError,
    decode_reply,
    decode_status,
    encode_request,
)

EXIT_ACCEPTED, EXIT_REJECTED, EXIT_ERROR = 0, 1, 2
DEFAULT_ENDPOINT = "tcp://127.0.0.1:5570"
DEFAULT_STATUS_ENDPOINT = "tcp://127.0.0.1:5571"

_AUTH_FAILURES = {
    zmq.EVENT_HANDSHAKE_FAILED_AUTH: "the drone refused this key (not in ground.authorized_keys)",
    zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL: "handshake failed (CURVE on one side only, or wrong"
    " server key)",
    zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL: "handshake failed (no CURVE keys given,"
    " or the wrong server key)",
}


class LinkError(Exception):
    """No usable answer from the drone: timeout, refused handshake, or a bad reply."""


class GroundClient:
    """A blocking ground-link client: one DEALER socket, CURVE if keys are given.

    ``server_key`` is the drone's z85 public key; ``client_keys`` the ground
    station's (public, secret) z85 pair. Either both or neither.
    """

    def __init__(
        self,
        endpoint: str,
        *,
        server_key: bytes | None = None,
        client_keys: tuple[bytes, bytes] | None = None,
        timeout_s: float = 2.0,
    ) -> None:
        if (server_key is None) != (client_keys is None):
            raise ValueError("CURVE needs both the server key and the client key pair")
        self.endpoint = endpoint
        self.server_key = server_key
        self.client_keys = client_keys
        self.timeout_s = timeout_s
        self._ctx = zmq.Context()
        self._sockets: list[zmq.Socket] = []

    def _socket(self, kind: int, endpoint: str) -> tuple[zmq.Socket, zmq.Socket]:
        sock = self._ctx.socket(kind)
        self._sockets.append(sock)  # closed by close() even if connect fails below
        sock.setsockopt(zmq.LINGER, 0)
        if self.server_key is not None and self.client_keys is not None:
            sock.setsockopt(zmq.CURVE_SERVERKEY, self.server_key)
            sock.setsockopt(zmq.CURVE_PUBLICKEY, self.client_keys[0])
            sock.setsockopt(zmq.CURVE_SECRETKEY, self.client_keys[1])
        monitor = sock.get_monitor_socket(
            zmq.EVENT_HANDSHAKE_FAILED_AUTH
            | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
            | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
        )
        self._sockets.append(monitor)
        try:
            sock.connect(endpoint)
        except zmq.ZMQError as exc:
            raise LinkError(f"cannot connect to {endpoint!r}: {exc}") from None
        return sock, monitor

    def _wait(self, sock: zmq.Socket, monitor: zmq.Socket, what: str) -> None:
        poller = zmq.Poller()
        poller.register(sock, zmq.POLLIN)
        poller.register(monitor, zmq.POLLIN)
        events = dict(poller.poll(self.timeout_s * 1000.0))
        if monitor in events:
            event = parse_monitor_message(monitor.recv_multipart())["event"]
            raise LinkError(_AUTH_FAILURES.get(event, f"handshake failed (event {event})"))
        if sock not in events:
            raise LinkError(
                f"no {what} within {self.timeout_s:g} s (drone down, wrong endpoint or key?)"
            )

    def request(
        self, name: str, target: GraspTarget | None = None, request_id: str | None = None
    ) -> dict[str, Any]:
        """Send command ``name`` and return the drone's reply as a dict."""
        rid = request_id or uuid.uuid4().hex
        payload = encode_request(name, rid, target)
        sock, monitor = self._socket(zmq.DEALER, self.endpoint)
        sock.send_multipart([b"", payload])
        self._wait(sock, monitor, "reply")
        frames = sock.recv_multipart()
        try:
            reply = decode_reply(frames[-1])
        except ProtocolError as exc:
            raise LinkError(f"bad reply: {exc.reason}") from None
        if reply.get("id") not in (rid, None):
            raise LinkError(f"reply for another request ({reply.get('id')!r})")
        return reply

    def watch_status(self, status_endpoint: str, count: int = 0) -> Iterator[dict[str, Any]]:
        """Status messages from the drone's publisher; ``count`` of them (0: forever)."""
        sock, monitor = self._socket(zmq.SUB, status_endpoint)
        sock.setsockopt(zmq.SUBSCRIBE, STATUS_TOPIC)
        n = 0
        while count == 0 or n < count:
            self._wait(sock, monitor, "status")
            frames = sock.recv_multipart()
            try:
                yield decode_status(frames[-1])
            except ProtocolError as exc:
                raise LinkError(f"bad status message: {exc.reason}") from None
            n += 1

    def close(self) -> None:
        for s in self._sockets:
            s.close(0)
        self._sockets.clear()
        self._ctx.term()

    def __enter__(self) -> GroundClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- CLI


MAX_TIMEOUT_S = 3600.0


def _timeout(text: str) -> float:
    """A ``--timeout``: a finite number of seconds in [0.01, 3600] (every wait is bounded)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not 0.01 <= value <= MAX_TIMEOUT_S:  # also false for NaN
        raise argparse.ArgumentTypeError(f"expected 0.01 to {MAX_TIMEOUT_S:g} s, got {text}")
    return value


def _common_options() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    s = argparse.SUPPRESS
    p.add_argument("--endpoint", default=s, help=f"command endpoint (default {DEFAULT_ENDPOINT})")
    p.add_argument(
        "--status-endpoint",
        default=s,
        help=f"status publisher endpoint (default {DEFAULT_STATUS_ENDPOINT})",
    )
    p.add_argument("--server-key", default=s, help="drone public key: z85 or .key file")
    p.add_argument("--key", default=s, help="this station's secret key file (.key_secret)")
    p.add_argument(
        "--timeout", type=_timeout, default=s, help="seconds to wait, 0.01-3600 (default 2)"
    )
    p.add_argument("--json", action="store_true", default=s, help="print the raw JSON reply")
    return p


def build_parser() -> argparse.ArgumentParser:
    common = _common_options()
    from swooper_rt.cli import OneLineParser

    parser = OneLineParser(
        prog="swooper-ctl", description="Command the Swooper drone.", parents=[common]
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    keys = sub.add_parser("keys", help="create a CURVE key pair", parents=[common])
    keys.add_argument("dir", type=Path, help="directory for NAME.key and NAME.key_secret")
    keys.add_argument("--name", default="ground", help="key pair name (default ground)")
    keys.add_argument("--force", action="store_true", help="replace an existing pair")
    status = sub.add_parser("status", help="show the drone's status", parents=[common])
    status.add_argument("--watch", action="store_true", help="follow the status publisher")
    status.add_argument("--count", type=int, default=0, help="with --watch: stop after N")
    grasp = sub.add_parser("grasp", help="start the grasp", parents=[common])
    grasp.add_argument(
        "--target",
        nargs=4,
        type=float,
        metavar=("X", "Y", "Z", "YAW_DEG"),
        help="override the object: position (m, world) and yaw (deg)",
    )
    for name in COMMANDS:
        if name not in ("status", "grasp"):
            sub.add_parser(name, help=f"send {name}", parents=[common])
    return parser


def _option(args: argparse.Namespace, name: str, env: str, default: Any) -> Any:
    return getattr(args, name, None) or os.environ.get(env) or default


def _client(args: argparse.Namespace) -> GroundClient:
    server_spec = _option(args, "server_key", "SWOOPER_CTL_SERVER_KEY", None)
    key_file = _option(args, "key", "SWOOPER_CTL_KEY", None)
    if (server_spec is None) != (key_file is None):
        raise KeyFileError("CURVE needs both --server-key and --key (or neither)")
    server_key = load_public_key(server_spec) if server_spec else None
    client_keys = load_secret_keypair(Path(key_file)) if key_file else None
    return GroundClient(
        _option(args, "endpoint", "SWOOPER_CTL_ENDPOINT", DEFAULT_ENDPOINT),
        server_key=server_key,
        client_keys=client_keys,
        timeout_s=getattr(args, "timeout", 2.0),
    )


def _target(args: argparse.Namespace) -> GraspTarget | None:
    raw = getattr(args, "target", None)
    if raw is None:
        return None
    if not all(math.isfinite(v) for v in raw):
        raise ValueError("--target values must be finite")
    x, y, z, yaw_deg = raw
    return GraspTarget(position=(x, y, z), yaw=math.radians(yaw_deg))


def _print_reply(reply: dict[str, Any], as_json: bool, out: TextIO) -> None:
    if as_json:
        print(json.dumps(reply, sort_keys=True), file=out)
        return
    verdict = "accepted" if reply["accepted"] else f"rejected: {reply['reason']}"
    print(f"{reply.get('cmd')}: {verdict} (phase {reply['phase']})", file=out)
    for key, value in sorted(reply.get("status", {}).items()):
        print(f"  {key}: {json.dumps(value)}", file=out)


def _run_keys(args: argparse.Namespace, out: TextIO) -> int:
    try:
        public, secret = create_keypair(args.dir, args.name, force=args.force)
    except OSError as exc:
        raise KeyFileError(f"cannot write keys into {args.dir}: {exc.strerror or exc}") from None
    key = load_public_key(str(public)).decode()
    if getattr(args, "json", False):
        info = {"public_key": key, "public_file": str(public), "secret_file": str(secret)}
        print(json.dumps(info), file=out)
    else:
        print(
            f"public key  {key}\npublic file {public}\nsecret file {secret} (keep private)",
            file=out,
        )
    return EXIT_ACCEPTED


def _run_watch(args: argparse.Namespace, client: GroundClient, out: TextIO) -> int:
    endpoint = _option(
        args, "status_endpoint", "SWOOPER_CTL_STATUS_ENDPOINT", DEFAULT_STATUS_ENDPOINT
    )
    try:
        for msg in client.watch_status(endpoint, args.count):
            if getattr(args, "json", False):
                print(json.dumps(msg, sort_keys=True), file=out, flush=True)
            else:
                rest = " ".join(
                    f"{k}={json.dumps(v)}"
                    for k, v in sorted(msg.items())
                    if k not in ("v", "seq", "phase")
                )
                print(f"#{msg.get('seq')} phase={msg.get('phase')} {rest}", file=out, flush=True)
    except KeyboardInterrupt:
        pass
    return EXIT_ACCEPTED


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Execute parsed ``swooper-ctl`` arguments; the exit status."""
    out = sys.stdout if out is None else out
    if args.command == "keys":
        return _run_keys(args, out)
    with _client(args) as client:
        if args.command == "status" and args.watch:
            return _run_watch(args, client, out)
        reply = client.request(args.command, _target(args))
        _print_reply(reply, getattr(args, "json", False), out)
        return EXIT_ACCEPTED if reply["accepted"] else EXIT_REJECTED


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``swooper-ctl``: 0 accepted, 1 rejected, 2 error or timeout."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        code = run(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return code
    except (LinkError, KeyFileError, ProtocolError, ValueError, zmq.ZMQError) as exc:
        print(f"swooper-ctl: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except BrokenPipeError:
        # the reader went away (``swooper-ctl status | head -2``): nothing more to say
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_ACCEPTED
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
