"""A pass-through tap on a device link: ``sparsepose view --live`` (docs/view.md, "--live").

Serial and ISO-TP links are one-to-one, so a second program cannot just open the device's port.
Like ``socat -v`` or a CAN bus monitor, the tap opens the device link itself and offers the real
client a pass-through endpoint of the same kind: a pty it creates (``/dev/pts/N``; the default) or
a TCP port (``--listen socket://127.0.0.1:PORT``).

The forwarding runs in a **child process** of its own (forked before the page's server starts), so
no thread of the view — viser's server, the render loop, the decoder — can hold the interpreter lock
it needs: it waits in ``select`` on both sides, reads what is there (one chunk, never one byte per
call), writes it to the other side, and only then sends a copy ``(direction, arrival time, bytes)``
to the view as one datagram on a non-blocking ``SOCK_SEQPACKET`` socket pair. When the view is
``SNDBUF_BYTES`` behind, the send would block: the copy is dropped *for the view* instead (counted,
and the next copy of that direction says there was a gap); the link never waits for the view.

Writes are non-blocking with one pending buffer per direction, so a side that stops reading holds
back only the bytes meant for it (``select`` stops reading the other side once ``HOLD_BYTES`` are
pending for it: back-pressure, as a plain serial line would give). The delay one chunk spends in
the tap is the time from its read to the end of its write, ``forward_s`` (sent with each copy).
The child exits when the view closes its end of the pair (or dies), when the device link closes,
or on a link error, which it reports first.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import select
import signal
import socket
import struct
import time
import tty
from collections import deque
from dataclasses import dataclass

from sparsepose.core.errors import SparseposeError

#: bytes of copies the view may fall behind (the socket pair's send buffer) before copies are dropped
SNDBUF_BYTES = 1 << 20
#: bytes pending for one side before the tap stops reading the other side (back-pressure)
HOLD_BYTES = 1 << 16
_CHUNK = 4096
#: how much lower the forwarding process's nice value is than the view's (where it is allowed)
PRIORITY_BOOST = 10

TO_DEVICE, TO_CLIENT = 0, 1
#: record kinds from the forwarding process: a copied chunk, the client's state, a refused client, an error
CHUNK, CLIENT, REFUSED, ERROR = 0, 1, 2, 3
#: kind, direction, gap before this chunk, copies dropped so far, bytes to device, bytes to client,
#: arrival time (time.perf_counter: CLOCK_MONOTONIC, the same clock in both processes), forward delay
_RECORD = struct.Struct("<BBBxIQQdd")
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
    """What the forwarding process reports, as the view last heard it."""

    def __init__(self) -> None:
        self.bytes = [0, 0]  # to device, to client
        self.chunks = [0, 0]
        self.chunks_dropped = 0  # copies the view was too far behind for (the link got them all)
        self.forward_s: deque[float] = deque(maxlen=600)  # read -> written, per chunk
        self.client = "waiting for a client"
        self.refused = 0


class Tap:
    """The tap: endpoint and device link opened here, forwarded by a child process, copies read back."""

    def __init__(self, target: TapTarget, listen: str | None, baudrate: int = 115200, timeout: float = 2.0) -> None:
        self.target = target
        self.endpoint = ClientEndpoint(listen)
        try:
            self._dev_fd, self._dev_close, self._dev_obj = _open_device(target, baudrate, timeout)
        except BaseException:
            self.endpoint.close()
            raise
        self.client_url = target.client_url(self.endpoint.url)
        self.stats = TapStats()
        self.error: str | None = None
        self.pid = 0
        self.copies, self._child_end = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._child_end.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SNDBUF_BYTES)
        self._child_end.setblocking(False)
        self._open = True

    # -- the view's side ------------------------------------------------------------------------
    def start(self) -> None:
        """Fork the forwarding process; this process keeps only its end of the copies' socket pair."""
        pid = os.fork()
        if pid == 0:  # the child: forward until told otherwise, never return into the caller
            code = 0
            try:
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the view, which stops us
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                self.copies.close()
                _close_fds_but(self._child_fds())
                _raise_priority()
                _Forwarder(self).loop()
            except BaseException:  # noqa: BLE001 - the child must never run the parent's code after fork
                code = 1
            finally:
                os._exit(code)
        self.pid = pid
        self._child_end.close()
        self._close_links()

    def _child_fds(self) -> set[int]:
        ep = self.endpoint
        fds = {0, 1, 2, self._dev_fd, self._child_end.fileno(), ep.master, ep.slave}
        if ep.listen_sock is not None:
            fds.add(ep.listen_sock.fileno())
        return fds

    def is_alive(self) -> bool:
        if not self.pid:
            return False
        try:
            done, _ = os.waitpid(self.pid, os.WNOHANG)
        except ChildProcessError:
            return False
        if done:
            self.pid = 0
        return not done

    def read(self, timeout: float) -> list[tuple[int, float, bytes, bool]]:
        """Copies that arrived within ``timeout`` s as (direction, time, bytes, gap); updates the stats.

        Returns [] on timeout; sets :attr:`error` (and returns what it had) when the forwarding ended.
        """
        out: list[tuple[int, float, bytes, bool]] = []
        if not self._open:
            return out
        wait = timeout
        while True:
            if not select.select([self.copies], [], [], wait)[0]:
                return out
            try:
                rec = self.copies.recv(_RECORD.size + _CHUNK + 512)
            except OSError as exc:
                rec = b""
                self.error = self.error or f"the tap stopped: {exc}"
            if not rec:
                self._open = False
                self.error = self.error or "the tap's forwarding process ended"
                return out
            kind, direction, gap, dropped, b0, b1, t, fwd = _RECORD.unpack_from(rec)
            body = rec[_RECORD.size :]
            st = self.stats
            st.chunks_dropped, st.bytes = dropped, [b0, b1]
            if kind == CHUNK:
                st.chunks[direction] += 1
                if fwd >= 0:
                    st.forward_s.append(fwd)
                out.append((direction, t, body, bool(gap)))
            elif kind == CLIENT:
                st.client = body.decode()
            elif kind == REFUSED:
                st.refused += 1
            elif kind == ERROR:
                self.error = body.decode()
            wait = 0.0  # take whatever else is waiting, then return

    @property
    def reading(self) -> bool:
        """False once the forwarding process has ended and every copy it sent has been read."""
        return self._open

    def stop(self, timeout: float = 5.0) -> None:
        """End the forwarding process (both links close with it); its last copies stay readable."""
        with contextlib.suppress(OSError):
            self.copies.shutdown(socket.SHUT_WR)  # the child sees EOF and exits
        if self.pid:
            deadline = time.monotonic() + timeout
            while self.is_alive() and time.monotonic() < deadline:
                time.sleep(0.02)
            if self.pid:
                with contextlib.suppress(OSError):
                    os.kill(self.pid, signal.SIGKILL)
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(self.pid, 0)
                self.pid = 0
        with contextlib.suppress(OSError):
            self._child_end.close()
        self._close_links()

    def close(self) -> None:
        """:meth:`stop`, then drop the copies not read yet."""
        self.stop()
        self._open = False
        with contextlib.suppress(OSError):
            self.copies.close()

    def _close_links(self) -> None:
        with contextlib.suppress(OSError):
            self._dev_close()
        self.endpoint.close()


def _raise_priority() -> int:
    """In the forked child: ask to be scheduled before the view's process (nice ``PRIORITY_BOOST`` lower).

    The forwarding process sleeps in ``select`` and uses about 1 % of a core at 60 Hz, but on a loaded
    machine each wake-up waits for a time slice; a lower nice value makes the scheduler run it first
    when bytes arrive. Allowed for root or with CAP_SYS_NICE; otherwise it keeps the view's priority.
    Returns the nice value it runs at.
    """
    now = os.getpriority(os.PRIO_PROCESS, 0)
    for target in range(max(-20, now - PRIORITY_BOOST), now):
        try:
            os.setpriority(os.PRIO_PROCESS, 0, target)
            return target
        except OSError:
            continue
    return now


def _close_fds_but(keep: set[int]) -> None:
    """In the forked child: close every descriptor it inherited but ``keep`` (as ``close_fds`` does for
    subprocesses), so that a link the view's process closes is really closed, not held open here."""
    try:
        fds = [int(n) for n in os.listdir("/proc/self/fd")]
    except OSError:
        fds = list(range(3, 1024))
    for fd in fds:
        if fd not in keep:
            with contextlib.suppress(OSError):
                os.close(fd)


class _Forwarder:
    """The loop of the forwarding process (runs only in the child :meth:`Tap.start` forks)."""

    def __init__(self, tap: Tap) -> None:
        self.target, self.endpoint, self.out = tap.target, tap.endpoint, tap._child_end
        self.dev = tap._dev_fd
        self.bytes = [0, 0]
        self.dropped = 0
        self._gap = [False, False]

    def _send(self, kind: int, direction: int, t: float, fwd: float, body: bytes) -> bool:
        """One record to the view, never waiting: False when the view was too far behind."""
        rec = _RECORD.pack(kind, direction, self._gap[direction], self.dropped, *self.bytes, t, fwd) + body
        try:
            self.out.send(rec)
        except BlockingIOError:
            return False
        self._gap[direction] = False
        return True

    def _note(self, kind: int, text: str) -> None:
        with contextlib.suppress(OSError):
            self.out.setblocking(True)  # rare and small: these must arrive
            self.out.settimeout(1.0)
            self.out.send(
                _RECORD.pack(kind, 0, 0, self.dropped, *self.bytes, time.perf_counter(), -1.0) + text.encode()
            )
            self.out.setblocking(False)

    def loop(self) -> None:
        ep, dev, out = self.endpoint, self.dev, self.out.fileno()
        pending = [bytearray(), bytearray()]  # bytes waiting for: device, client
        while True:
            cli = ep.fd
            rd = [out]  # readable only when the view closed its end: EOF, stop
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
            if out in readable:
                return
            if ep.listen_sock is not None and ep.listen_sock.fileno() in readable:
                what = ep.accept()
                if what.startswith("refused"):
                    self._note(REFUSED, what)
                elif what:
                    pending[TO_CLIENT].clear()  # bytes for a client that left are not the new one's
                    self._note(CLIENT, what)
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
                self.bytes[d] += len(data)
                fwd = -1.0
                if dst >= 0:
                    pending[d] += data
                    if not self._flush(dst, pending[d], d):
                        return
                    if not pending[d]:
                        fwd = time.perf_counter() - t
                if not self._send(CHUNK, d, t, fwd, data):
                    self.dropped += 1
                    self._gap[d] = True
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
                self._note(ERROR, f"the device link {self.target.url} closed: {exc.strerror or exc}")
                return None
            data = b""  # a pty client hung up (EIO) is the same as a closed TCP client
        if data:
            return data
        if direction == TO_CLIENT:
            self._note(ERROR, f"the device link {self.target.url} closed (the device went away)")
            return None
        self._client_gone()
        return b""

    def _client_gone(self) -> None:
        if self.endpoint.conn is not None:
            self.endpoint.drop_client()
            self._note(CLIENT, "client disconnected; waiting for a client")

    def _flush(self, fd: int, buf: bytearray, direction: int) -> bool:
        """Write what ``fd`` takes now; False when the device side failed (the tap ends)."""
        try:
            n = os.write(fd, buf)
        except BlockingIOError:
            return True
        except OSError as exc:
            if direction == TO_DEVICE:
                self._note(ERROR, f"writing to the device link {self.target.url} failed: {exc.strerror or exc}")
                return False
            self._client_gone()
            buf.clear()
            return True
        del buf[:n]
        return True
