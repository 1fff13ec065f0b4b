"""Serial transport: COBS frames over any pyserial URL (a COM port, /dev/tty*, a pty, socket://)."""

from __future__ import annotations

import time

import serial as pyserial
from sparsepose.trainer.errors import SparseposeError

from ..protocol import Deframer, Frame, FrameError, cobs_encode
from .base import LinkClosed, Transport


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

    def send(self, raw: bytes) -> None:
        # A leading delimiter flushes any partial garbage the device holds (docs/protocol.md 2).
        self.send_bytes(b"\x00" + cobs_encode(raw) + b"\x00")

    def send_bytes(self, data: bytes) -> None:
        try:
            self._port.write(data)
            self._port.flush()
        except (pyserial.SerialException, OSError) as exc:
            raise LinkClosed(f"write to {self.url} failed: {exc}") from exc

    def recv(self, timeout: float) -> list[Frame | FrameError]:
        deadline = time.monotonic() + max(0.0, timeout)
        port = self._port
        while True:
            try:
                waiting = port.in_waiting
                data = port.read(max(1, waiting))
            except (pyserial.SerialException, OSError, TypeError) as exc:
                raise LinkClosed(f"read from {self.url} failed: {exc}") from exc
            if data:
                items = self._count(self._deframer.feed(data))
                if items:
                    return items
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return []
            # Block briefly for the next byte instead of spinning.
            port.timeout = min(remaining, 0.05)
            try:
                data = port.read(1)
            except (pyserial.SerialException, OSError, TypeError) as exc:
                raise LinkClosed(f"read from {self.url} failed: {exc}") from exc
            finally:
                port.timeout = 0
            if data:
                items = self._count(self._deframer.feed(data))
                if items:
                    return items

    def close(self) -> None:
        port = getattr(self, "_port", None)
        if port is not None:
            try:
                port.close()
            except (pyserial.SerialException, OSError):
                pass
            self._port = None  # type: ignore[assignment]
