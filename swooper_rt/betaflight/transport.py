"""MSP requests over a serial device or ``socket://host:port``, one in flight at a time.

Transport: pyserial-asyncio-fast (``create_serial_connection``), so the serial device (or
the SITL's TCP socket) is watched by the event loop itself; no reader thread, no executor
hop per frame, and a pty works as well as a UART.

The FC handles one MSP command per serial-task run, so :meth:`MspTransport.request` holds
a lock until the reply, an error reply or the timeout; a reply that arrives after its
timeout is still taken when the parser resynchronises. What the commands mean is
:mod:`swooper_rt.betaflight.link`'s business; the bytes are :mod:`swooper_rt.betaflight.msp`'s.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Mapping

import serial
import serial_asyncio_fast

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.msp import MspFrame
from swooper_rt.drivers.base import DriverError


class MspError(DriverError):
    """The FC answered with an MSP error reply, or did not answer in time."""


class MspTimeout(MspError):
    """No reply within the timeout, after all retries."""


class _Protocol(asyncio.Protocol):
    """Feeds received bytes to the transport's parser."""

    def __init__(self, transport: MspTransport) -> None:
        self.transport = transport
        self.lost = asyncio.Event()

    def data_received(self, data: bytes) -> None:
        self.transport.feed(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.lost.set()
        self.transport.connection_lost(exc)


class MspTransport:
    """Request/reply over one port: ``request_timeout_s`` per attempt, ``retries`` more
    attempts after a timeout; counts what it sent, got and missed (:attr:`stats`)."""

    def __init__(self, port: str, baudrate: int, request_timeout_s: float, retries: int) -> None:
        self.port = port
        self.baudrate = baudrate
        self.request_timeout_s = request_timeout_s
        self.retries = retries
        self._parser = msp.MspParser()
        self._transport: asyncio.Transport | None = None
        self._protocol: _Protocol | None = None
        self._lock = asyncio.Lock()
        self._pending: tuple[int, asyncio.Future[MspFrame]] | None = None
        self._closed = False
        self._counts: dict[str, int] = {
            "requests": 0,
            "replies": 0,
            "timeouts": 0,
            "retries": 0,
            "error_replies": 0,
            "unexpected_frames": 0,
        }

    async def open(self) -> None:
        """Open the serial device or socket (DriverError when it cannot be opened)."""
        if self._transport is not None:
            return
        loop = asyncio.get_running_loop()
        try:
            self._transport, _ = await serial_asyncio_fast.create_serial_connection(
                loop, lambda: _Protocol(self), self.port, baudrate=self.baudrate
            )
        except (OSError, serial.SerialException, ValueError) as e:
            raise DriverError(f"fc: cannot open {self.port}: {e}") from e
        self._protocol = self._transport.get_protocol()  # type: ignore[assignment]
        self._closed = False

    @property
    def connected(self) -> bool:
        """Whether the port is open (False after :meth:`close` or when the device went away)."""
        return self._transport is not None

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called (and no :meth:`open` since)."""
        return self._closed

    def feed(self, data: bytes) -> None:
        """Bytes from the port: a frame that answers the pending request completes it; any
        other frame is counted (``unexpected_frames``) and dropped."""
        for frame in self._parser.feed(data):
            self._on_frame(frame)

    def _on_frame(self, frame: MspFrame) -> None:
        pending = self._pending
        if pending is not None and frame.cmd == pending[0] and frame.direction != "<":
            fut = pending[1]
            if not fut.done():
                fut.set_result(frame)
                return
        self._counts["unexpected_frames"] += 1

    def connection_lost(self, exc: Exception | None) -> None:
        """The port went away: the pending request fails with DriverError."""
        self._transport = None
        if self._pending is not None and not self._pending[1].done():
            self._pending[1].set_exception(DriverError(f"fc: connection lost ({exc})"))

    async def request(
        self,
        cmd: int,
        payload: bytes = b"",
        timeout_s: float | None = None,
        retries: int | None = None,
    ) -> MspFrame:
        """Send one MSP v1 command and return its reply; one request in flight at a time.

        Retries on timeout; raises :class:`MspTimeout` when every attempt timed
        out, :class:`MspError` on an error reply, DriverError when not connected.
        """
        timeout_s = self.request_timeout_s if timeout_s is None else timeout_s
        retries = self.retries if retries is None else retries
        wire = msp.encode(cmd, payload)
        async with self._lock:
            loop = asyncio.get_running_loop()
            for attempt in range(retries + 1):
                if self._transport is None:
                    raise DriverError(f"fc: not connected to {self.port}")
                fut: asyncio.Future[MspFrame] = loop.create_future()
                self._pending = (cmd, fut)
                self._transport.write(wire)
                self._counts["requests"] += 1
                if attempt:
                    self._counts["retries"] += 1
                try:
                    frame = await asyncio.wait_for(fut, timeout_s)
                except TimeoutError:
                    self._counts["timeouts"] += 1
                    for late in self._parser.resync():
                        self._on_frame(late)
                    if fut.done() and not fut.cancelled() and fut.exception() is None:
                        frame = fut.result()
                    else:
                        continue
                finally:
                    self._pending = None
                self._counts["replies"] += 1
                if frame.direction == "!":
                    self._counts["error_replies"] += 1
                    raise MspError(f"fc: MSP command {cmd} refused (error reply)")
                return frame
            raise MspTimeout(f"fc: no reply to MSP command {cmd} after {retries + 1} attempts")

    async def close(self) -> None:
        """Close the port (safe to call twice); waits up to 1 s for the close to complete."""
        self._closed = True
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()
            if self._protocol is not None:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._protocol.lost.wait(), 1.0)

    @property
    def stats(self) -> Mapping[str, int]:
        """Request counters plus the parser's (prefixed ``msp_``)."""
        out = dict(self._counts)
        out.update({f"msp_{k}": v for k, v in self._parser.stats.items()})
        return out
