"""Serial transport: COBS frames over any pyserial URL (a COM port, /dev/tty*, a pty, socket://).

Latency matters (one request/reply per inference), so received bytes are taken in chunks, never one
byte per call, waiting for data blocks in ``select`` on the port's file descriptor where it has one,
and ``socket://`` links switch Nagle's algorithm off (TCP_NODELAY) on the host end, as the emulated
devices do on theirs.
"""

from __future__ import annotations

import select
import socket
import time

import serial as pyserial

from sparsepose.core.errors import SparseposeError

from ..protocol import Deframer, Frame, FrameError, cobs_encode
from .base import LinkClosed, LinkOptions, Transport

_CHUNK = 4096  # bytes asked for per read: more than any frame (523 + delimiter)


def _tcp_socket(port: object) -> socket.socket | None:
    """The TCP socket behind a pyserial ``socket://`` port (pyserial keeps it in ``_socket``)."""
    sock = getattr(port, "_socket", None)
    return sock if isinstance(sock, socket.socket) else None


def set_nodelay(port: object) -> bool:
    """Switch Nagle off on a ``socket://`` port (pyserial 3.5 does not); False if not a TCP port."""
    sock = _tcp_socket(port)
    if sock is None:
        return False
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return True


class SerialTransport(Transport):
    def __init__(self, url: str, baudrate: int = 115200, open_timeout: float = 5.0) -> None:
        super().__init__()
        self.url = url
        self._deframer = Deframer()
        deadline = time.monotonic() + open_timeout
        while True:
            try:
                self._port = pyserial.serial_for_url(url, baudrate=baudrate, timeout=0, write_timeout=2.0)
                break
            except (pyserial.SerialException, OSError, ValueError) as exc:
                # A qemu UART socket or a freshly created pty may need a moment to appear.
                if time.monotonic() > deadline:
                    raise SparseposeError(f"cannot open serial link {url!r}: {exc}") from exc
                time.sleep(0.05)
        self.nodelay = set_nodelay(self._port)
        try:
            self._fd: int | None = int(self._port.fileno())
        except (AttributeError, OSError, ValueError, pyserial.SerialException):
            self._fd = None  # e.g. loop:// or a Windows COM port: wait by the port's own timeout

    @classmethod
    def from_url(cls, url: str, options: LinkOptions) -> SerialTransport:
        """``serial://PATH`` or a bare path / port name; ``socket://``, ``rfc2217://``, ``loop://`` as pyserial."""
        if url.lower().startswith("serial://"):
            url = url[len("serial://") :]
        return cls(url, baudrate=options.baudrate, open_timeout=options.open_timeout)

    def send(self, raw: bytes) -> None:
        # A leading delimiter flushes any partial garbage the device holds (docs/protocol.md 2).
        self.send_bytes(b"\x00" + cobs_encode(raw) + b"\x00")

    def send_bytes(self, data: bytes) -> None:
        if self._port is None:
            raise LinkClosed(f"{self.url} is closed")
        try:
            self._port.write(data)
            self._port.flush()
        except (pyserial.SerialException, OSError) as exc:
            raise LinkClosed(f"write to {self.url} failed: {exc}") from exc

    def _read_now(self) -> bytes:
        """Whatever has arrived (up to _CHUNK bytes), without waiting."""
        try:
            return self._port.read(_CHUNK)
        except (pyserial.SerialException, OSError, TypeError, AttributeError) as exc:
            raise LinkClosed(f"read from {self.url} failed: {exc}") from exc

    def _wait(self, seconds: float) -> bytes:
        """Block up to ``seconds`` for data; returns what arrived (b"" on timeout)."""
        if self._fd is not None:
            try:
                ready, _, _ = select.select([self._fd], [], [], seconds)
            except (OSError, ValueError) as exc:
                raise LinkClosed(f"waiting on {self.url} failed: {exc}") from exc
            return self._read_now() if ready else b""
        port = self._port
        port.timeout = seconds
        try:
            first = port.read(1)
        except (pyserial.SerialException, OSError, TypeError) as exc:
            raise LinkClosed(f"read from {self.url} failed: {exc}") from exc
        finally:
            port.timeout = 0
        return first + self._read_now() if first else b""

    def recv(self, timeout: float) -> list[Frame | FrameError]:
        if self._port is None:
            raise LinkClosed(f"{self.url} is closed")
        deadline = time.monotonic() + max(0.0, timeout)
        data = self._read_now()
        while True:
            if data:
                items = self._count(self._deframer.feed(data))
                if items:
                    return items
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return []
            data = self._wait(min(remaining, 0.05))

    def close(self) -> None:
        port = getattr(self, "_port", None)
        if port is not None:
            try:
                port.close()
            except (pyserial.SerialException, OSError):
                pass
            self._port = None
