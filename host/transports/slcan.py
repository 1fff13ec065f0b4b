"""python-can's SLCAN bus, reading whatever bytes are waiting instead of one byte per call.

``can.interfaces.slcan.slcanBus._read`` asks the serial port for ``in_waiting`` once and then calls
``read(1)`` per byte; for a ``socket://`` port pyserial's ``in_waiting`` says only 0 or 1, so every
byte of a reply costs one Python call, a ``select`` and a ``recv``. An ISO-TP POSE is 29 CAN frames,
about 640 SLCAN characters: measured ~10 ms p50 per INFER round trip on the host device over
SLCAN/TCP (docs/protocol.md section 7). This subclass changes only that layer: it waits on the
port's descriptor, takes everything that has arrived in one ``recv``/``read`` and splits lines out
of its own buffer; the SLCAN parsing, the sending and the bus interface stay python-can's.
"""

from __future__ import annotations

import os
import select
import time

from can import CanOperationError
from can.interfaces.slcan import slcanBus

from .serial import _tcp_socket

_CHUNK = 4096
_TERMINATORS = (0x0D, 0x07)  # "\r" ends a line or acknowledges, "\a" reports an error


class FastSlcanBus(slcanBus):
    """``slcanBus`` whose ``_read`` returns one line from a buffer filled a chunk at a time."""

    def _next_line(self) -> str | None:
        buf = self._buffer
        ends = [i for i in (buf.find(t) for t in _TERMINATORS) if i >= 0]
        if not ends:
            return None
        end = min(ends) + 1
        line = bytes(buf[:end]).decode(errors="replace")
        del buf[:end]
        return line

    def _chunk(self, timeout: float) -> bytes:
        """What has arrived within ``timeout`` seconds (b"" if nothing)."""
        port = self.serialPortOrig
        sock = _tcp_socket(port)
        try:
            fd = sock.fileno() if sock is not None else int(port.fileno())
        except (AttributeError, OSError, ValueError):
            fd = -1
        if fd < 0:  # no descriptor (e.g. a Windows COM port): pyserial's own timeout, then the rest
            port.timeout = timeout
            first = port.read(1)
            return first + port.read(port.in_waiting) if first else b""
        try:
            ready, _, _ = select.select([fd], [], [], max(0.0, timeout))
            if not ready:
                return b""
            data = sock.recv(_CHUNK) if sock is not None else os.read(fd, _CHUNK)
        except OSError as exc:
            raise CanOperationError(f"Could not read from serial device: {exc}") from exc
        if not data:
            raise CanOperationError("Could not read from serial device: the line was closed")
        return data

    def _read(self, timeout: float | None) -> str | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            line = self._next_line()
            if line is not None:
                return line
            remaining = 1.0 if deadline is None else deadline - time.monotonic()
            data = self._chunk(max(0.0, remaining))
            if data:
                self._buffer.extend(data)
            elif deadline is not None and time.monotonic() >= deadline:
                return None
