"""python-can's SLCAN bus, reading whatever bytes are waiting instead of one byte per call.

``can.interfaces.slcan.slcanBus._read`` asks the serial port for ``in_waiting`` once and then calls
``read(1)`` per byte; for a ``socket://`` port pyserial's ``in_waiting`` says only 0 or 1, so every
byte of a reply costs one Python call, a ``select`` and a ``recv``. An ISO-TP POSE is 29 CAN frames,
about 640 SLCAN characters: measured ~10 ms p50 per INFER round trip on the host device over
SLCAN/TCP (docs/protocol.md section 7). This subclass changes only that layer: it waits on the
port's descriptor, takes everything that has arrived in one ``recv``/``read`` and splits lines out
of its own buffer; the SLCAN parsing, the sending and the bus interface stay python-can's.

Message timestamps: python-can's ``slcanBus`` stamps a message with ``time.time()`` when it has
parsed the line, i.e. after the reader thread was scheduled. On a ``socket://`` channel under Linux
this bus asks the kernel for the time each chunk reached the socket (``SO_TIMESTAMPNS``: every
``recvmsg`` carries an ``SCM_TIMESTAMPNS`` struct timespec, CLOCK_REALTIME like ``time.time()``)
and gives a message the stamp of the chunk that held the end of its line, as python-can's
socketcan interface does with the kernel's stamp. Where TCP merged several segments that waited
unread, the kernel's stamp is that of the newest, so a stamp is the arrival of the line's end or
later, never later than the read (bench/bench_isotp_timing.py separates the device's STmin from
the reader's delay this way). Elsewhere, and for what arrives in the moment after the bus opened
before Linux has switched stamping on (``net_enable_timestamp`` defers it), the stamp stays
python-can's.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import sys
import time
from collections import deque

import can
from can import CanOperationError
from can.interfaces.slcan import slcanBus

from .serial import _tcp_socket

_CHUNK = 4096
_TERMINATORS = (0x0D, 0x07)  # "\r" ends a line or acknowledges, "\a" reports an error
#: SO_TIMESTAMPNS (= SCM_TIMESTAMPNS) of <asm-generic/socket.h>; Python's socket module has no name for it
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
_TIMESPEC = struct.Struct("@qq")  # struct timespec on a 64-bit Linux: tv_sec, tv_nsec


def _enable_stamps(sock: socket.socket | None) -> bool:
    """Ask the kernel to stamp what arrives on ``sock``; False where it cannot."""
    if sock is None or _SO_TIMESTAMPNS is None:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


class FastSlcanBus(slcanBus):
    """``slcanBus`` whose ``_read`` returns one line from a buffer filled a chunk at a time."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self._stamping: bool | None = None  # kernel receive stamps: on as soon as the socket exists
        self._stamps: deque[list] = deque()  # [bytes of the chunk still in _buffer, its stamp], in order
        self._line_time: float | None = None  # the stamp of the line _read returned last
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        if self._stamping is None:  # (a read during the set-up may have decided already)
            # now, not at the first read: the kernel stamps only what arrives after this
            self._stamping = _enable_stamps(_tcp_socket(self.serialPortOrig))

    def _next_line(self) -> str | None:
        buf = self._buffer
        ends = [i for i in (buf.find(t) for t in _TERMINATORS) if i >= 0]
        if not ends:
            return None
        end = min(ends) + 1
        line = bytes(buf[:end]).decode(errors="replace")
        del buf[:end]
        self._line_time = self._take_stamp(end) if self._stamping else None
        return line

    def _take_stamp(self, n: int) -> float | None:
        """The stamp of the chunk that held the n-th byte of the buffer; forgets those n bytes."""
        stamp = None
        while n > 0 and self._stamps:
            left, stamp = self._stamps[0]
            used = min(n, left)
            n -= used
            if used == left:
                self._stamps.popleft()
            else:
                self._stamps[0][0] = left - used
        return stamp

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._line_time = None  # a line python-can had queued carries no stamp of ours
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None and self._line_time is not None:
            msg.timestamp = self._line_time
        return msg, filtered

    def _recv_stamped(self, sock: socket.socket) -> bytes:
        """One ``recvmsg``; its bytes' kernel stamp (or now, if the kernel gave none) is queued."""
        data, ancillary, _, _ = sock.recvmsg(_CHUNK, socket.CMSG_SPACE(_TIMESPEC.size))
        stamp = time.time()
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                stamp = sec + nsec * 1e-9
        if data:
            self._stamps.append([len(data), stamp])
        return data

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
        if self._stamping is None:
            self._stamping = _enable_stamps(sock)
        try:
            ready, _, _ = select.select([fd], [], [], max(0.0, timeout))
            if not ready:
                return b""
            if sock is not None and self._stamping:
                data = self._recv_stamped(sock)
            else:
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
