"""Which ERROR each malformed input gets, and in which order the checks run (docs/protocol.md 3.10),
on every link the tests reach: the in-process device, the host binary over TCP (COBS) and over
SLCAN + ISO-TP, and the Cortex-M4 build under qemu (automatic link: COBS and SLCAN on one UART).

One table of cases (``FRAME_CASES``: raw frames, valid on every link; ``COBS_CASES``: byte-stream
framing, serial links only) and one sequence of stream-state cases; each link runs all that apply.
Every expectation is (code, seq, request type, detail) of the single ERROR the device must send,
or the reply type for inputs that are accepted."""

from __future__ import annotations

import shutil
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from sparsepose.host import emulator
from sparsepose.host import protocol as P
from sparsepose.host.transports import open_transport
from sparsepose.host.transports.base import Transport

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

E = P.ErrorCode
T = P.MsgType
FFFF = P.SEQ_UNSOLICITED
ONE = struct.pack("<4h", 16384, 0, 0, 0)


def _need(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"missing {', '.join(missing)}")


def _raw_with_length(msg_type: int, seq: int, payload: bytes, length: int, version: int = 1) -> bytes:
    body = struct.pack("<BBHH", version, msg_type, seq, length) + payload
    return body + struct.pack("<H", P.crc16(body))


def _bad_crc(seq: int) -> bytes:
    raw = bytearray(P.build_raw(T.PING, seq, b"abc"))
    raw[-1] ^= 0x40
    return bytes(raw)


@dataclass(frozen=True)
class Case:
    """One malformed (or edge) input and the device's single answer to it."""

    name: str
    build: Callable[[int, int], bytes]  # (n_sensors, seq) -> raw frame (FRAME_CASES) or wire bytes
    expect: tuple[int, int, int, int | str] | int  # ERROR (code, seq, type, detail), or an accepted reply's type
    serial_only: bool = False  # the case needs the serial link (raw mode is refused there)


#: raw frames, in the receiver's check order (docs/protocol.md 2.1 / 3.10); seq -1 = the frame's own
FRAME_CASES = [
    Case("short frame (5 bytes)", lambda n, s: b"\x01\x02\x03\x04\x05", (E.BAD_LENGTH, FFFF, 0, 5)),
    Case("bad CRC", lambda n, s: _bad_crc(s), (E.BAD_CRC, FFFF, 0, 0)),
    Case(
        "length field 9, payload 3", lambda n, s: _raw_with_length(T.PING, s, b"abc", 9), (E.BAD_LENGTH, -1, T.PING, 3)
    ),
    Case(
        "version 2 of an unknown type",
        lambda n, s: P.build_raw(0x42, s, b"", version=2),
        (E.WRONG_VERSION, -1, 0x42, 1),
    ),
    Case("unknown type 0x42", lambda n, s: P.build_raw(0x42, s), (E.UNKNOWN_TYPE, -1, 0x42, 0)),
    Case("a device->host type (0x81)", lambda n, s: P.build_raw(0x81, s), (E.UNKNOWN_TYPE, -1, 0x81, 0)),
    Case("HELLO with a payload", lambda n, s: P.build_raw(T.HELLO, s, b"x"), (E.BAD_LENGTH, -1, T.HELLO, 0)),
    Case(
        "INFER one quaternion short",
        lambda n, s: P.build_raw(T.INFER, s, ONE * (n - 1)),
        (E.BAD_LENGTH, -1, T.INFER, "8n"),
    ),
    Case(
        "STREAM_FRAME wrong size, no stream",
        lambda n, s: P.build_raw(T.STREAM_FRAME, s, b"\0" * 4 + ONE),
        (E.BAD_LENGTH, -1, T.STREAM_FRAME, "4+8n"),
    ),
    Case(
        "STREAM_FRAME, no stream",
        lambda n, s: P.build_raw(T.STREAM_FRAME, s, b"\0" * 4 + ONE * n),
        (E.NOT_STREAMING, -1, T.STREAM_FRAME, 0),
    ),
    Case("STREAM_STOP, no stream", lambda n, s: P.build_raw(T.STREAM_STOP, s), (E.NOT_STREAMING, -1, T.STREAM_STOP, 0)),
    Case(
        "STREAM_START rate 0",
        lambda n, s: P.build_raw(T.STREAM_START, s, b"\0\0\0\0"),
        (E.BAD_INPUT, -1, T.STREAM_START, 1),
    ),
    Case(
        "STREAM_START rate 1001, bad flags",
        lambda n, s: P.build_raw(T.STREAM_START, s, b"\xe9\x03\x02\0"),
        (E.BAD_INPUT, -1, T.STREAM_START, 1),
    ),
    Case(
        "STREAM_START flag bit 2",
        lambda n, s: P.build_raw(T.STREAM_START, s, b"\x3c\0\x04\0"),
        (E.BAD_INPUT, -1, T.STREAM_START, 2),
    ),
    Case(
        "STREAM_START reserved byte 1",
        lambda n, s: P.build_raw(T.STREAM_START, s, b"\x3c\0\0\x01"),
        (E.BAD_INPUT, -1, T.STREAM_START, 2),
    ),
    Case(
        "STREAM_START raw mode on serial",
        lambda n, s: P.build_raw(T.STREAM_START, s, b"\x3c\0\x01\0"),
        (E.BAD_INPUT, -1, T.STREAM_START, 3),
        serial_only=True,
    ),
    Case(
        "INFER a -32768 component",
        lambda n, s: P.build_raw(T.INFER, s, ONE + struct.pack("<4h", 0, -32768, 0, 0) + ONE * (n - 2)),
        (E.BAD_INPUT, -1, T.INFER, -1),
    ),
    Case(
        "INFER (32767, 0, 0, 0): range before norm",
        lambda n, s: P.build_raw(T.INFER, s, ONE * (n - 1) + struct.pack("<4h", 32767, 0, 0, 0)),
        (E.BAD_INPUT, -1, T.INFER, -3),
    ),
    Case(
        "INFER (8192, 0, 0, 0): not unit",
        lambda n, s: P.build_raw(T.INFER, s, struct.pack("<4h", 8192, 0, 0, 0) + ONE * (n - 1)),
        (E.BAD_INPUT, -1, T.INFER, -2),
    ),
    Case("PING with seq 0xFFFF is answered with it", lambda n, s: P.build_raw(T.PING, FFFF, b"q"), T.PONG),
]


def _ping_of_size(raw_size: int, seq: int) -> bytes:
    """A PING whose raw frame is ``raw_size`` bytes, payload all zeros (COBS adds exactly 1 byte)."""
    return (
        P.build_raw(T.PING, seq, b"\0" * (raw_size - 8))
        if raw_size <= 520
        else _raw_with_length(T.PING, seq, b"\0" * (raw_size - 8), raw_size - 8)
    )


def _ends_in_254_run(seq: int) -> bytes:
    """A PING whose raw frame ends in exactly 254 non-zero bytes after a zero (a final 0xFF block)."""
    for fill in range(1, 256):
        raw = P.build_raw(T.PING, seq, b"\0" + bytes([fill]) * 252)
        if 0 not in raw[-2:]:
            return raw
    raise AssertionError("every fill byte gave a CRC with a zero byte")


def _wire(raw: bytes) -> bytes:
    return b"\x00" + P.cobs_encode(raw) + b"\x00"


def _cobs_without_final_empty_block(raw: bytes) -> bytes:
    enc = P.cobs_encode(raw)
    assert enc.endswith(b"\x01") and enc[-256] == 0xFF
    return enc[:-1]


#: byte-stream framing (serial links): wire bytes as sent
COBS_CASES = [
    Case("invalid COBS (code past the end)", lambda n, s: b"\x00\x05ab\x00", (E.BAD_FRAME, FFFF, 0, 0)),
    Case(
        "5000 non-zero bytes, then 0x00: one OVERRUN",
        lambda n, s: b"\x00" + b"\x01" * 5000 + b"\x00",
        (E.OVERRUN, FFFF, 0, 0),
    ),
    Case("524 encoded bytes (raw 523)", lambda n, s: _wire(_ping_of_size(523, s)), (E.OVERRUN, FFFF, 0, 0)),
    Case("523 encoded bytes, decoded 522 > 520", lambda n, s: _wire(_ping_of_size(522, s)), (E.OVERRUN, FFFF, 0, 0)),
    Case("522 encoded bytes, decoded 521 > 520", lambda n, s: _wire(_ping_of_size(521, s)), (E.OVERRUN, FFFF, 0, 0)),
    Case("521 encoded bytes, decoded 520: accepted", lambda n, s: _wire(_ping_of_size(520, s)), T.PONG),
    Case("final 0xFF block with the empty block 0x01", lambda n, s: _wire(_ends_in_254_run(s)), T.PONG),
    Case(
        "final 0xFF block without it",
        lambda n, s: b"\x00" + _cobs_without_final_empty_block(_ends_in_254_run(s)) + b"\x00",
        T.PONG,
    ),
    Case("empty frames are ignored", lambda n, s: b"\x00\x00\x00", 0),
]


# ------------------------------------------------------------------------------------------ links


class Link:
    """One way to reach a device: send a case's bytes, collect everything the device answers."""

    def __init__(self, transport: Transport, can: bool) -> None:
        self.transport, self.can, self.seq = transport, can, 100

    def send(self, data: bytes, wire: bool = False) -> None:
        if wire:
            self.transport.send_bytes(data)
        elif self.can:
            self.transport.send(data)  # ISO-TP message = the raw frame
        else:
            self.transport.send_bytes(b"\x00" + P.cobs_encode(data) + b"\x00")

    def replies(self, settle: float = 0.15, timeout: float = 2.0) -> list[P.Frame | P.FrameError]:
        """Everything that arrives until ``settle`` s pass without a byte (at most ``timeout`` s)."""
        out: list[P.Frame | P.FrameError] = []
        deadline = time.monotonic() + timeout
        wait = timeout
        while time.monotonic() < deadline:
            got = self.transport.recv(min(wait, max(0.0, deadline - time.monotonic())))
            if not got:
                if out:
                    break
                continue
            out += got
            wait = settle
        return out

    def ask(self, msg_type: int, payload: bytes = b"") -> P.Frame:
        self.seq += 1
        self.send(P.build_raw(msg_type, self.seq, payload))
        got = self.replies()
        assert len(got) == 1 and isinstance(got[0], P.Frame) and got[0].seq == self.seq, got
        return got[0]

    def n_sensors(self) -> int:
        return P.unpack_info(self.ask(T.HELLO).payload).n_sensors


def _check(link: Link, case: Case, n: int, wire: bool) -> None:
    link.seq += 1
    seq = link.seq
    link.send(case.build(n, seq), wire=wire)
    got = link.replies(timeout=0.6 if case.expect == 0 else 2.0)
    if case.expect == 0:
        assert got == [], (case.name, got)
        return
    assert len(got) == 1 and isinstance(got[0], P.Frame), (case.name, got)
    frame = got[0]
    if isinstance(case.expect, int):
        assert frame.type == case.expect, (case.name, frame)
        return
    code, want_seq, req, detail = case.expect
    if isinstance(detail, str):  # a size in sensors: "8n" = INFER's, "4+8n" = STREAM_FRAME's
        detail = 8 * n if detail == "8n" else 4 + 8 * n
    assert frame.type == T.ERROR, (case.name, frame)
    err = P.unpack_error(frame.payload)
    assert (err.code, frame.seq, err.request_type, err.detail) == (
        code,
        seq if want_seq == -1 else want_seq,
        req,
        detail,
    ), case.name


def _stream_cases(link: Link, n: int) -> None:
    """The stream-state rules: sizes before state, BUSY, restart, raw mode, the u32 index wrap."""

    def err(msg_type: int, payload: bytes = b"") -> tuple[int, int]:
        f = link.ask(msg_type, payload)
        assert f.type == T.ERROR, f
        e = P.unpack_error(f.payload)
        return e.code, e.detail

    frame = lambda i: struct.pack("<I", i) + ONE * n  # noqa: E731
    assert link.ask(T.STREAM_START, P.pack_stream_start(60)).type == T.STREAM_STARTED
    assert err(T.INFER, ONE) == (E.BAD_LENGTH, 8 * n)  # the size check comes before BUSY
    assert err(T.INFER, ONE * n) == (E.BUSY, 0)
    assert err(T.STREAM_FRAME, ONE) == (E.BAD_LENGTH, 4 + 8 * n)
    for i in (0xFFFFFFFE, 0xFFFFFFFF, 0, 2, 1):  # over the wrap: one gap (1), one late frame (1)
        assert link.ask(T.STREAM_FRAME, frame(i)).type == T.STREAM_POSE
    assert link.ask(T.STREAM_START, P.pack_stream_start(30)).type == T.STREAM_STARTED  # restarts
    assert link.ask(T.STREAM_FRAME, frame(7)).type == T.STREAM_POSE
    stats = P.unpack_stream_stats(link.ask(T.STREAM_STOP).payload)
    assert stats == {"received": 1, "answered": 1, "dropped": 0, "out_of_order": 0, "bad_input": 0, "last_index": 7}
    assert link.ask(T.STREAM_START, P.pack_stream_start(60)).type == T.STREAM_STARTED
    for i in (0xFFFFFFFE, 0xFFFFFFFF, 0, 2, 1):
        link.ask(T.STREAM_FRAME, frame(i))
    stats = P.unpack_stream_stats(link.ask(T.STREAM_STOP).payload)
    assert stats == {"received": 5, "answered": 5, "dropped": 1, "out_of_order": 1, "bad_input": 0, "last_index": 2}
    if link.can:  # raw mode: INFER and STREAM_FRAME are BUSY, everything else is served
        assert link.ask(T.STREAM_START, P.pack_stream_start(60, raw_can=True)).type == T.STREAM_STARTED
        assert err(T.INFER, ONE * n) == (E.BUSY, 0)
        assert err(T.STREAM_FRAME, frame(0)) == (E.BUSY, 0)
        assert err(T.STREAM_FRAME, ONE) == (E.BAD_LENGTH, 4 + 8 * n)
        for t in (T.HELLO, T.STATS):
            assert link.ask(t).type == P.REPLY_OF[t]
        assert link.ask(T.PING, b"p").type == T.PONG
        assert link.ask(T.STREAM_START, P.pack_stream_start(60)).type == T.STREAM_STARTED  # leaves raw mode
        assert link.ask(T.STREAM_FRAME, frame(1)).type == T.STREAM_POSE
        assert link.ask(T.STREAM_START, P.pack_stream_start(60, raw_can=True)).type == T.STREAM_STARTED
        assert link.ask(T.RESET).type == T.RESET_ACK  # RESET stops the raw stream
        assert err(T.STREAM_STOP) == (E.NOT_STREAMING, 0)


def run_all(link: Link) -> None:
    n = link.n_sensors()
    for case in FRAME_CASES:
        if case.serial_only and link.can:
            continue
        _check(link, case, n, wire=False)
    if not link.can:
        for case in COBS_CASES:
            _check(link, case, n, wire=True)
    _stream_cases(link, n)
    assert link.ask(T.PING, b"still here").type == T.PONG


# ------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict:
    import link_fixtures as testing

    root = testing.shared_folder(tmp_path_factory)
    return {"root": root, "model": testing.tiny_model(root, "mlp")}


@pytest.fixture(scope="module")
def host_binary(tiny: dict) -> Path:
    _need("make", "gcc")
    import link_fixtures as testing

    return testing.built_device(tiny["model"], "host", tiny["root"])


@pytest.fixture(scope="module")
def qemu_elf(tiny: dict) -> Path:
    _need("make", "arm-none-eabi-gcc", "qemu-system-arm")
    import link_fixtures as testing

    return testing.built_device(tiny["model"], "mps2-an386", tiny["root"])


@pytest.fixture(scope="module")
def qemu_device(qemu_elf: Path) -> Iterator[emulator.EmulatedDevice]:
    with emulator.start_device(qemu_elf, "mps2-an386", "serial") as dev:
        yield dev


def _inproc(tiny: dict, link: str = "serial") -> Transport:
    import link_fixtures as testing

    from sparsepose.host.transports.inproc import InprocDevice, InprocTransport

    _need("make", "gcc")
    return InprocTransport(InprocDevice(testing.inproc_library(tiny["model"], tiny["root"]), link=link))


def test_errors_inproc(tiny: dict) -> None:
    with _inproc(tiny) as tr:
        run_all(Link(tr, can=False))


def test_errors_host_tcp(host_binary: Path) -> None:
    with emulator.start_device(host_binary, "host", "serial", tcp=True) as dev, open_transport(dev.url) as tr:
        run_all(Link(tr, can=False))


def test_errors_host_slcan(host_binary: Path) -> None:
    with (
        emulator.start_device(host_binary, "host", "can", tcp=True) as dev,
        open_transport(can_interface="slcan", can_channel=dev.serial_url) as tr,
    ):
        run_all(Link(tr, can=True))


def test_errors_cortex_m4_serial(qemu_device: emulator.EmulatedDevice) -> None:
    with open_transport(qemu_device.serial_url) as tr:
        run_all(Link(tr, can=False))


def test_errors_cortex_m4_slcan(qemu_device: emulator.EmulatedDevice) -> None:
    with open_transport(can_interface="slcan", can_channel=qemu_device.serial_url) as tr:
        run_all(Link(tr, can=True))


# ------------------------------------------------------------------------------------------ SLCAN lines, auto link


class RawLine:
    """Bytes to and from a device's serial line (a socket, or the in-process device)."""

    def __init__(self, write: Callable[[bytes], None], read: Callable[[float], bytes]) -> None:
        self.write, self.read = write, read

    def talk(self, data: bytes, settle: float = 0.15, timeout: float = 2.0) -> bytes:
        self.write(data)
        out, deadline = b"", time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.read(settle if out else min(0.2, deadline - time.monotonic()))
            if not got and out:
                break
            out += got
        return out


def _socket_line(url: str) -> tuple[RawLine, Callable[[], None]]:
    import select
    import socket

    host, port = url[len("socket://") :].split(":")
    s = socket.create_connection((host, int(port)), timeout=5)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def read(timeout: float) -> bytes:
        r, _, _ = select.select([s], [], [], max(0.0, timeout))
        return s.recv(65536) if r else b""

    return RawLine(s.sendall, read), s.close


def _inproc_line(tiny: dict, link: str) -> RawLine:
    import link_fixtures as testing

    from sparsepose.host.transports.inproc import InprocDevice

    _need("make", "gcc")
    dev = InprocDevice(testing.inproc_library(tiny["model"], tiny["root"]), link=link)

    def read(timeout: float) -> bytes:
        time.sleep(min(timeout, 0.01))
        dev.poll()
        return dev.drain()

    return RawLine(dev.feed, read)


def _pong(wire: bytes, seq: int) -> bool:
    frames = P.Deframer().feed(wire)
    return len(frames) == 1 and isinstance(frames[0], P.Frame) and frames[0].type == T.PONG and frames[0].seq == seq


def _ping(seq: int) -> bytes:
    return b"\x00" + P.cobs_encode(P.build_raw(T.PING, seq, b"\rV\r")) + b"\x00"  # CRs inside: still COBS


def check_slcan_lines(line: RawLine) -> None:
    """SLCAN's replies: an empty line (and a lone LF) gets nothing, a bad line BEL, V its version."""
    assert line.talk(b"C\r") == b"\r"
    assert line.talk(b"\r", timeout=0.5) == b""
    assert line.talk(b"\n\r", timeout=0.5) == b""
    assert line.talk(b"XYZ\r") == b"\a"
    assert line.talk(b"V\r") == b"V0101\r"


def check_auto_switching(line: RawLine, reconnect: Callable[[], RawLine] | None = None) -> None:
    """The automatic link follows the peer both ways, repeatedly (docs/protocol.md 5.2)."""
    assert _pong(line.talk(_ping(1)), 1)
    assert line.talk(b"V\r") == b"V0101\r"  # COBS -> SLCAN on the first valid command line
    assert _pong(line.talk(_ping(2)), 2)  # SLCAN -> COBS on the first frame with a good CRC
    assert line.talk(b"\x01\x02garbage\r", timeout=0.5) == b""  # in COBS use: no BEL
    assert line.talk(b"N\r") == b""  # a line after binary bytes does not switch ...
    assert line.talk(b"V\r") == b"V0101\r"  # ... the next valid one does
    check_slcan_lines(line)
    assert _pong(line.talk(_ping(3)), 3)
    if reconnect is not None:  # across reconnects: the device cannot tell, the peer decides
        line = reconnect()
        assert line.talk(b"V\r") == b"V0101\r"
        line = reconnect()
        assert _pong(line.talk(_ping(4)), 4)


def test_auto_link_inproc(tiny: dict) -> None:
    check_auto_switching(_inproc_line(tiny, "auto"))


def test_slcan_lines_host(host_binary: Path) -> None:
    with emulator.start_device(host_binary, "host", "can", tcp=True) as dev:
        line, close = _socket_line(dev.serial_url)
        try:
            check_slcan_lines(line)
        finally:
            close()


def test_auto_link_cortex_m4(qemu_device: emulator.EmulatedDevice) -> None:
    closers: list[Callable[[], None]] = []

    def connect() -> RawLine:
        for close in closers:
            close()
        closers.clear()
        line, close = _socket_line(qemu_device.serial_url)
        closers.append(close)
        return line

    try:
        check_auto_switching(connect(), reconnect=connect)
    finally:
        for close in closers:
            close()
