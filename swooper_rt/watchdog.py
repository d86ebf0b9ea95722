"""systemd service notification (sd_notify) and the service watchdog fed by the control loop.

The protocol (``man sd_notify``): newline-separated ``KEY=VALUE`` assignments
in one datagram on the ``AF_UNIX``/``SOCK_DGRAM`` socket named by
``$NOTIFY_SOCKET``; a name starting with ``@`` is in the abstract namespace.
With ``WatchdogSec=`` set, systemd passes ``WATCHDOG_USEC`` (and
``WATCHDOG_PID``) and kills the service if no ``WATCHDOG=1`` arrives within
that time. Outside systemd every call here is a silent no-op.

The control tick calls :meth:`Watchdog.kick` every tick; it sends at most
one ``WATCHDOG=1`` per quarter of the timeout, so a tick that stops running
stops the kicks and systemd restarts the service.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, Mapping
from typing import Literal

log = logging.getLogger(__name__)


def notify_address(env: Mapping[str, str] | None = None) -> str | bytes | None:
    """The socket address from ``$NOTIFY_SOCKET`` (abstract ``@name`` as ``\\0name``), or None."""
    env = os.environ if env is None else env
    name = env.get("NOTIFY_SOCKET", "")
    if not name:
        return None
    if name.startswith("@"):
        return "\0" + name[1:]
    if name.startswith("/"):
        return name
    return None


class Notifier:
    """Sends sd_notify datagrams; never raises, counts failures, no-op without a socket."""

    def __init__(self, address: str | bytes | None) -> None:
        self.address = address
        self.sent = 0
        self.failures = 0
        self._sock: socket.socket | None = None

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> Notifier:
        return cls(notify_address(env))

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def send(self, message: str) -> bool:
        """Send one notification (e.g. ``"READY=1"``); True if the datagram went out."""
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(message.encode("utf-8"), self.address)
        except OSError as exc:
            self.failures += 1
            if self.failures == 1:
                log.warning("sd_notify to %r failed: %s", self.address, exc)
            self.close()
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        """Tell systemd start-up is complete (``Type=notify`` leaves 'activating')."""
        return self.send("READY=1" + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def status(self, text: str) -> bool:
        """Set the one-line status shown by ``systemctl status``."""
        return self.send(f"STATUS={_one_line(text)}")

    def watchdog(self) -> bool:
        """One watchdog keep-alive."""
        return self.send("WATCHDOG=1")

    def stopping(self, status: str = "") -> bool:
        """Tell systemd the service is shutting down."""
        return self.send("STOPPING=1" + (f"\nSTATUS={_one_line(status)}" if status else ""))

    def extend_timeout(self, seconds: float) -> bool:
        """Ask for ``seconds`` more before the start-up/shutdown timeout fires."""
        return self.send(f"EXTEND_TIMEOUT_USEC={max(0, round(seconds * 1e6))}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    return " ".join(text.split())


_default: Notifier | None = None


def _notifier() -> Notifier:
    global _default
    if _default is None:
        _default = Notifier.from_env()
    return _default


def ready(status: str = "") -> bool:
    """``READY=1`` to the service manager of this process (no-op outside systemd)."""
    return _notifier().ready(status)


def status(text: str) -> bool:
    """``STATUS=text`` to the service manager of this process."""
    return _notifier().status(text)


def watchdog() -> bool:
    """``WATCHDOG=1`` to the service manager of this process."""
    return _notifier().watchdog()


def stopping(status: str = "") -> bool:
    """``STOPPING=1`` to the service manager of this process."""
    return _notifier().stopping(status)


def watchdog_timeout_s(
    env: Mapping[str, str] | None = None, pid: int | None = None
) -> float | None:
    """systemd's watchdog timeout for this process (s), or None if none applies.

    Like ``sd_watchdog_enabled``: ``WATCHDOG_USEC`` must be a positive integer
    and ``WATCHDOG_PID``, when set, must be this process.
    """
    env = os.environ if env is None else env
    usec = env.get("WATCHDOG_USEC", "")
    if not usec.isdigit() or int(usec) <= 0:
        return None
    wpid = env.get("WATCHDOG_PID", "")
    if wpid and (not wpid.isdigit() or int(wpid) != (os.getpid() if pid is None else pid)):
        return None
    return int(usec) / 1e6


class Watchdog:
    """The service watchdog, fed from the control loop.

    Without arguments it reads ``$NOTIFY_SOCKET`` and ``$WATCHDOG_USEC``.
    ``interval_s`` is how often the caller must call :meth:`kick` at least
    (half the systemd timeout); :meth:`kick` itself may be called every tick
    and sends at most once per ``interval_s / 2``. Disabled (kicks are free
    no-ops) when systemd set no watchdog.
    """

    def __init__(
        self,
        notifier: Notifier | None = None,
        timeout_s: float | Literal["env"] | None = "env",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.notifier = Notifier.from_env() if notifier is None else notifier
        if timeout_s == "env":
            timeout_s = watchdog_timeout_s()
        self.timeout_s = timeout_s if self.notifier.enabled else None
        self.clock = clock
        self._last: float | None = None

    @classmethod
    def from_env(
        cls, env: Mapping[str, str] | None = None, clock: Callable[[], float] = time.monotonic
    ) -> Watchdog:
        return cls(Notifier.from_env(env), watchdog_timeout_s(env), clock)

    @property
    def enabled(self) -> bool:
        return self.timeout_s is not None

    @property
    def interval_s(self) -> float | None:
        """Longest allowed time between calls to :meth:`kick` (s), or None if disabled."""
        return None if self.timeout_s is None else self.timeout_s / 2.0

    def ready(self, status: str = "") -> bool:
        """``READY=1`` (and a status line) to systemd."""
        return self.notifier.ready(status)

    def status(self, text: str) -> bool:
        """``STATUS=text`` to systemd."""
        return self.notifier.status(text)

    def stopping(self, status: str = "") -> bool:
        """``STOPPING=1`` to systemd."""
        return self.notifier.stopping(status)

    def kick(self) -> bool:
        """Keep the watchdog alive; True if a ``WATCHDOG=1`` was sent now."""
        if self.timeout_s is None:
            return False
        now = self.clock()
        if self._last is not None and now - self._last < self.timeout_s / 4.0:
            return False
        if not self.notifier.watchdog():
            return False
        self._last = now
        return True
