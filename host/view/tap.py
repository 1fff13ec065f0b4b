"""A pass-through tap on a device link: ``sparsepose view --live`` (docs/view.md, "--live").

Serial and ISO-TP links are one-to-one, so a second program cannot just open the device's port.
Like ``socat -v`` or a CAN bus monitor, the tap opens the device link itself and offers the real
client a pass-through endpoint of the same kind: a pty it creates (``/dev/pts/N``; the default) or
a TCP port (``--listen socket://127.0.0.1:PORT``). A forwarding thread moves every byte both ways,
unchanged, as soon as it arrives: it waits in ``select`` on both sides, reads what is there
(one chunk, never one byte per call), writes it to the other side and only then hands a copy
``(direction, arrival time, bytes)`` to the decoder through a bounded queue. If the decoder falls
``QUEUE_CHUNKS`` chunks behind, chunks are dropped *for the view* (counted, and the decoder is told
there is a gap); the link never waits for the view.

Writes are non-blocking with one pending buffer per direction, so a side that stops reading holds
back only the bytes meant for it (``select`` stops reading the other side once ``HOLD_BYTES`` are
pending for it: back-pressure, as a plain serial line would give). The added delay of one chunk is
the time from its read to the end of its write, ``forward_s`` (kept for the page).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import select
import socket
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass

from sparsepose.core.errors import SparseposeError

#: chunks the decoder may fall behind before chunks are dropped for the view
QUEUE_CHUNKS = 4096
#: bytes pending for one side before the tap stops reading the other side (back-pressure)
HOLD_BYTES = 1 << 16
_CHUNK = 4096

TO_DEVICE, TO_CLIENT = 0, 1
_TCP = re.compile(r"^socket://([^:/\[\]]+|\[[0-9a-fA-F:]+\]):(\d+)/?$")


@dataclass(frozen=True)
class TapTarget:
    """The device's byte link as the tap opens it: a serial path or a TCP address, and its framing."""

    kind: str  # "serial" (a tty/pty path) or "tcp"
    where: str  # the path, or "HOST:PORT"
    framing: str  # "cobs" (docs/protocol.md 2) or "slcan" (5.2: ISO-TP and raw CAN in SLCAN lines)
    url: str  # the URL as given

    def client_url(self, endpoint: str) -> str:
        """What the real client should be given: the endpoint, inside ``can://slcan/`` for SLCAN."""
        return f"can://slcan/{endpoint}" if self.framing == "slcan" else endpoint


def parse_target(url: str) -> TapTarget:
    """The byte link a device URL names; the tap works at the byte level, so only byte links qualify."""
    if not url:
        raise SparseposeError("--live needs --device URL (the device the client would open: /dev/pts/N, socket://...)")
    low = url.lower()
    framing = "cobs"
    inner = url
    if low.startswith("can://"):
        iface, _, channel = url[len("can://") :].partition("/")
        if iface.lower() != "slcan" or not channel:
            raise SparseposeError(
                f"--live taps a byte link; {url} is a CAN interface, not a serial line (the tap reads "
                "can://slcan/CHANNEL at the SLCAN level; a SocketCAN bus can be watched with candump)"
            )
        framing, inner = "slcan", channel
    il = inner.lower()
    if il.startswith("serial://"):
        inner = inner[len("serial://") :]
        il = inner.lower()
    m = _TCP.match(inner)
    if m:
        return TapTarget("tcp", f"{m.group(1).strip('[]')}:{m.group(2)}", framing, url)
    if re.match(r"^[a-z][a-z0-9+.-]*://", il):
        raise SparseposeError(
            f"--live cannot tap {url}: the tap opens the device's byte link itself and needs a serial port "
            "path (/dev/ttyUSB0, /dev/pts/N) or socket://HOST:PORT (an inproc:// device lives inside its own "
            "process: start it with `sparsepose device start` and tap the URL it prints)"
        )
    return TapTarget("serial", inner, framing, url)


def _open_device(target: TapTarget, baudrate: int, timeout: float):
    """Open the device side; returns (file descriptor, closer). A clear error when nothing is there."""
    if target.kind == "tcp":
        host, _, port = target.where.rpartition(":")
        try:
            sock = socket.create_connection((host, int(port)), timeout=timeout)
        except OSError as exc:
            raise SparseposeError(f"no device at {target.url}: cannot connect to {target.where}: {exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        return sock.fileno(), sock.close, sock
    import serial as pyserial

    try:
        port = pyserial.serial_for_url(target.where, baudrate=baudrate, timeout=0, write_timeout=0)
    except (pyserial.SerialException, OSError, ValueError) as exc:
        raise SparseposeError(f"no device at {target.url}: cannot open serial port {target.where}: {exc}") from exc
    fd = int(port.fileno())
    os.set_blocking(fd, False)
    return fd, port.close, port


class ClientEndpoint:
    """Where the real client connects: a pty this tap creates, or a TCP port it listens on."""

    def __init__(self, listen: str | None) -> None:
        self.listen_sock: socket.socket | None = None
        self.conn: socket.socket | None = None
        self.master = self.slave = -1
        if listen is None or listen.lower() == "pty":
            self.master, self.slave = os.openpty()
            tty.setraw(self.slave)  # no echo, no CR/NL mapping: the bytes pass unchanged
            os.set_blocking(self.master, False)
            self.url = os.ttyname(self.slave)
            return
        m = _TCP.match(listen)
        if not m:
            raise SparseposeError(f"--listen {listen!r}: give pty or socket://HOST:PORT (e.g. socket://127.0.0.1:5100)")
        host, port = m.group(1).strip("[]"), int(m.group(2))
        if not 0 <= port <= 65535:
            raise SparseposeError(f"--listen {listen}: port {port} must be 0..65535")
        s = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            s.close()
            if exc.errno == errno.EADDRINUSE:
                raise SparseposeError(f"--listen {listen}: port {port} on {host} is already in use") from exc
            raise SparseposeError(f"--listen {listen}: cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
        s.listen(1)
        s.setblocking(False)
        self.listen_sock = s
        shown = f"[{host}]" if ":" in host else host
        self.url = f"socket://{shown}:{s.getsockname()[1]}"

    @property
    def fd(self) -> int:
        """The descriptor the client's bytes come from (-1 while a TCP endpoint has no client)."""
        if self.master >= 0:
            return self.master
        return self.conn.fileno() if self.conn is not None else -1

    def accept(self) -> str:
        """Take a waiting TCP client; a second one is refused (the link is one-to-one). Returns what happened."""
        assert self.listen_sock is not None
        try:
            conn, peer = self.listen_sock.accept()
        except BlockingIOError:
            return ""
        if self.conn is not None:
            conn.close()
            return "refused a second client (the link takes one)"
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self.conn = conn
        return f"client connected from {peer[0]}:{peer[1]}"

    def drop_client(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def close(self) -> None:
        self.drop_client()
        if self.listen_sock is not None:
            self.listen_sock.close()
            self.listen_sock = None
        for fd in (self.master, self.slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = -1


class TapStats:
    """What the forwarding thread counts (read by the page; plain ints, written by one thread)."""

    def __init__(self) -> None:
        self.bytes = [0, 0]  # to device, to client
        self.chunks = [0, 0]
        self.chunks_dropped = 0  # chunks the decoder was too far behind for (view only)
        self.forward_s: deque[float] = deque(maxlen=600)  # read -> written, per chunk
        self.client = "waiting for a client"
        self.refused = 0


class Tap(threading.Thread):
    """The forwarding thread: device link <-> client endpoint, and a copy of each chunk to ``chunks``."""

    def __init__(self, target: TapTarget, listen: str | None, baudrate: int = 115200, timeout: float = 2.0) -> None:
        super().__init__(name="sparsepose-tap", daemon=True)
        self.target = target
        self.endpoint = ClientEndpoint(listen)
        try:
            self._dev_fd, self._dev_close, self._dev_obj = _open_device(target, baudrate, timeout)
        except BaseException:
            self.endpoint.close()
            raise
        self.client_url = target.client_url(self.endpoint.url)
        self.stats = TapStats()
        #: (direction, arrival time (perf_counter), bytes, gap before it) for the decoder
        self.chunks: deque[tuple[int, float, bytes, bool]] = deque()
        self.wake = threading.Event()
        self._gap = [False, False]
        self._halt = threading.Event()
        self._stop_r, self._stop_w = os.pipe()
        self.error: str | None = None

    def stop(self, timeout: float = 5.0) -> None:
        self._halt.set()
        with contextlib.suppress(OSError):
            os.write(self._stop_w, b"x")
        if self.is_alive():
            self.join(timeout)
        self._close()

    def _close(self) -> None:
        with contextlib.suppress(OSError):
            self._dev_close()
        self.endpoint.close()
        for fd in (self._stop_r, self._stop_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._stop_r = self._stop_w = -1

    def run(self) -> None:
        try:
            self._loop()
        except OSError as exc:  # a link error the loop does not expect: say so on the page
            self.error = f"the tap stopped: {exc}"
        finally:
            self.wake.set()

    def _offer(self, direction: int, t: float, data: bytes) -> None:
        if len(self.chunks) >= QUEUE_CHUNKS:
            self.stats.chunks_dropped += 1
            self._gap[direction] = True
            return
        self.chunks.append((direction, t, data, self._gap[direction]))
        self._gap[direction] = False
        self.wake.set()

    def _loop(self) -> None:
        ep, st = self.endpoint, self.stats
        dev = self._dev_fd
        pending = [bytearray(), bytearray()]  # bytes waiting for: device, client
        while not self._halt.is_set():
            cli = ep.fd
            rd = [self._stop_r]
            if len(pending[TO_CLIENT]) < HOLD_BYTES:
                rd.append(dev)
            if cli >= 0 and len(pending[TO_DEVICE]) < HOLD_BYTES:
                rd.append(cli)
            if ep.listen_sock is not None:
                rd.append(ep.listen_sock.fileno())
            wr = [dev] if pending[TO_DEVICE] else []
            if pending[TO_CLIENT] and cli >= 0:
                wr.append(cli)
            readable, writable, _ = select.select(rd, wr, [])
            if self._stop_r in readable:
                return
            if ep.listen_sock is not None and ep.listen_sock.fileno() in readable:
                what = ep.accept()
                if what.startswith("refused"):
                    st.refused += 1
                elif what:
                    st.client = what
                    pending[TO_CLIENT].clear()  # bytes for a client that left are not the new one's
                continue
            for src, dst, d in ((dev, cli, TO_CLIENT), (cli, dev, TO_DEVICE)):
                if src < 0 or src not in readable:
                    continue
                t = time.perf_counter()
                data = self._read(src, d)
                if data is None:
                    return
                if not data:
                    continue
                st.bytes[d] += len(data)
                st.chunks[d] += 1
                if dst >= 0 or d == TO_DEVICE:
                    pending[d] += data
                    if not self._flush(dst, pending[d], d):
                        return
                    if not pending[d]:
                        st.forward_s.append(time.perf_counter() - t)
                self._offer(d, t, data)
            for dst, d in ((dev, TO_DEVICE), (ep.fd, TO_CLIENT)):
                if dst >= 0 and dst in writable and pending[d] and not self._flush(dst, pending[d], d):
                    return

    def _read(self, fd: int, direction: int) -> bytes | None:
        """What is waiting on ``fd``; b"" for nothing; None when the device side is gone (the tap ends)."""
        try:
            data = os.read(fd, _CHUNK)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if direction == TO_CLIENT:
                self.error = f"the device link {self.target.url} closed: {exc.strerror or exc}"
                return None
            data = b""  # a pty client hung up (EIO) is the same as a closed TCP client
        if data:
            return data
        if direction == TO_CLIENT:
            self.error = f"the device link {self.target.url} closed (the device went away)"
            return None
        self._client_gone()
        return b""

    def _client_gone(self) -> None:
        if self.endpoint.conn is not None:
            self.endpoint.drop_client()
            self.stats.client = "client disconnected; waiting for a client"

    def _flush(self, fd: int, buf: bytearray, direction: int) -> bool:
        """Write what ``fd`` takes now; False when the device side failed (the tap ends)."""
        try:
            n = os.write(fd, buf)
        except BlockingIOError:
            return True
        except OSError as exc:
            if direction == TO_DEVICE:
                self.error = f"writing to the device link {self.target.url} failed: {exc.strerror or exc}"
                return False
            self._client_gone()
            buf.clear()
            return True
        del buf[:n]
        return True
