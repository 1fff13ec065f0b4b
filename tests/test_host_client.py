"""Unit tests of the host client's logic (host/client.py) against the real device code.

Most run on the in-process device (``inproc://``: firmware/src/protocol_device.c, sp_infer and a
codegen'd model built as a shared library), so no firmware process or port is involved. Faults the
real device never makes on its own (a damaged reply, a wrong sequence number, a reply of another
type or protocol version, a malformed payload, garbage on the line) are injected by ``FaultLink``,
which sits on the in-process transport's byte seams: it splits both byte streams into frames at the
0x00 delimiter and rewrites the next frame(s) of a direction, as a man-in-the-middle on a serial
line would. What needs a process or a port (a stopped or dying device, TCP options, a talker of
another protocol, pyserial's echoing ``loop://``) runs against the real host binary or a socket.
Every wait is bounded; the timing assertions leave room for a loaded 2-core machine.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from sparsepose.core.errors import SparseposeError
from sparsepose.host import emulator
from sparsepose.host import protocol as P
from sparsepose.host.client import DeviceClient, DeviceRejected
from sparsepose.host.transports import open_transport
from sparsepose.host.transports.inproc import InprocDevice, InprocTransport
from sparsepose.host.transports.serial import SerialTransport

Fault = Callable[[bytes], bytes]  # encoded frame (no delimiter) -> bytes to forward (b"" = drop)


# ------------------------------------------------------------------------------------------ faults
def drop(_seg: bytes) -> bytes:
    return b""


def flip_bit(bit: int) -> Fault:
    """Flip one bit of the raw frame (so its CRC fails), keep the COBS framing valid."""

    def fault(seg: bytes) -> bytes:
        raw = bytearray(P.cobs_decode(seg))
        raw[bit // 8] ^= 1 << (bit % 8)
        return P.cobs_encode(bytes(raw)) + b"\x00"

    return fault


def rewrite(**changes: object) -> Fault:
    """Re-encode the frame with some header fields or the payload changed (and a valid CRC)."""

    def fault(seg: bytes) -> bytes:
        f = P.parse_raw(P.cobs_decode(seg))
        fields = {"msg_type": f.type, "seq": f.seq, "payload": f.payload, "version": f.version}
        for key, value in changes.items():
            fields[key] = value(fields[key]) if callable(value) else value
        return P.encode_frame(**fields)  # type: ignore[arg-type]

    return fault


def prefix(garbage: bytes) -> Fault:
    return lambda seg: garbage + seg + b"\x00"


class FaultLink(InprocTransport):
    """The in-process transport with queued faults applied frame by frame, in both directions."""

    def __init__(self, device: InprocDevice, url: str) -> None:
        super().__init__(device, url)
        self.faults: dict[str, deque[Fault]] = {"to_device": deque(), "to_host": deque()}
        self.drop_all_to_device = False
        self.log: list[tuple[str, P.Frame]] = []  # frames as each side sent them (before faults)
        self._partial = {"to_device": bytearray(), "to_host": bytearray()}

    def sent(self, direction: str) -> list[P.Frame]:
        return [f for d, f in self.log if d == direction]

    def _apply(self, direction: str, seg: bytes) -> bytes:
        if not seg:
            return b"\x00"
        item = P.Deframer._decode(seg)
        if isinstance(item, P.Frame):
            self.log.append((direction, item))
        if self.faults[direction]:
            return self.faults[direction].popleft()(seg)
        if direction == "to_device" and self.drop_all_to_device:
            return b""
        return seg + b"\x00"

    def _split(self, direction: str, data: bytes) -> bytes:
        buf, out = self._partial[direction], bytearray()
        buf += data
        while 0 in buf:
            i = buf.index(0)
            seg = bytes(buf[:i])
            del buf[: i + 1]
            out += self._apply(direction, seg)
        return bytes(out)

    def to_device(self, data: bytes) -> None:
        out = self._split("to_device", data)
        if out:
            super().to_device(out)

    def from_device(self) -> bytes:
        return self._split("to_host", super().from_device())


# ------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The session's tiny NNS (shared with test_link_integration) and its pytest folder."""
    if shutil.which("make") is None or shutil.which("gcc") is None:
        pytest.skip("make/gcc not installed")
    import link_fixtures as testing

    root = testing.shared_folder(tmp_path_factory)
    return {"root": root, "model": testing.tiny_model(root, "nns")}


@pytest.fixture(scope="module")
def binary(shared: dict) -> Path:
    """The host build of the tiny NNS (a firmware process: for the tests of processes and ports)."""
    import link_fixtures as testing

    return testing.built_device(shared["model"], "host", shared["root"])


@pytest.fixture(scope="module")
def library(shared: dict) -> Path:
    """The in-process build of the tiny NNS (firmware/app/inproc)."""
    import link_fixtures as testing

    return testing.inproc_library(shared["model"], shared["root"])


@pytest.fixture()
def device(library: Path, shared: dict) -> Iterator[DeviceClient]:
    """A client on a fresh in-process device."""
    c = DeviceClient(InprocTransport(InprocDevice(library), url=f"inproc://{shared['model']}"), timeout=1.0, retries=2)
    yield c
    c.close()


@pytest.fixture()
def tcp_device(binary: Path) -> Iterator[emulator.EmulatedDevice]:
    with emulator.start_device(binary, "host", "serial", tcp=True) as dev:
        yield dev


@pytest.fixture()
def proxied(library: Path, shared: dict) -> Iterator[tuple[FaultLink, DeviceClient]]:
    link = FaultLink(InprocDevice(library), url=f"inproc://{shared['model']}")
    client = DeviceClient(link, timeout=0.3, retries=2)
    try:
        yield link, client
    finally:
        client.close()


def identity(n: int) -> np.ndarray:
    q = np.zeros((n, 4), np.int16)
    q[:, 0] = 16384
    return q


# ------------------------------------------------------------------------------------------ sequence numbers
def test_sequence_numbers_increment_wrap_and_are_echoed(proxied) -> None:
    link, c = proxied
    for payload in (b"a", b"bb", b"ccc"):
        c.ping(payload)
    c._seq = 0xFFFD  # the next ones are 0xFFFE, then 0 and 1: 0xFFFF is the device's "unsolicited" mark
    for _ in range(3):
        c.ping(b"w")
    requests = [f.seq for f in link.sent("to_device")]
    replies = [f.seq for f in link.sent("to_host")]
    assert requests == [1, 2, 3, 0xFFFE, 0, 1]
    assert replies == requests  # the real device copies each request's seq into its reply
    assert [f.type for f in link.sent("to_host")] == [P.MsgType.PONG] * 6
    assert c.counters.requests == 6 and c.counters.retries == 0 and c.counters.stale_replies == 0


def test_lost_request_is_retried_with_the_same_seq(proxied) -> None:
    link, c = proxied
    link.faults["to_device"].append(drop)
    t0 = time.monotonic()
    assert c.ping(b"again") > 0
    elapsed = time.monotonic() - t0
    seqs = [f.seq for f in link.sent("to_device")]
    assert len(seqs) == 2 and seqs[0] == seqs[1]  # one request, sent twice
    assert c.counters.timeouts == 1 and c.counters.retries == 1
    assert 0.3 <= elapsed < 1.3  # one timeout, then the answer


def test_retries_are_limited_and_bounded_in_time(proxied) -> None:
    link, c = proxied
    c.hello()
    link.drop_all_to_device = True
    t0 = time.monotonic()
    with pytest.raises(SparseposeError, match=r"no valid PONG reply .* after 3 tries of 0\.3 s") as exc:
        c.ping(b"x")
    elapsed = time.monotonic() - t0
    assert 0.9 <= elapsed < 2.0
    assert "is the device running" in str(exc.value) and link.url in str(exc.value)
    pings = [f for f in link.sent("to_device") if f.type == P.MsgType.PING]
    assert len(pings) == 3 and len({f.seq for f in pings}) == 1
    assert c.counters.timeouts == 3 and c.counters.retries == 2


def test_stale_reply_is_skipped(device: DeviceClient) -> None:
    c = device
    c.retries = 0
    c.transport.send_bytes(P.encode_frame(P.MsgType.PING, 0x1234, b"old"))  # its PONG arrives first
    assert c.ping(b"mine") > 0  # the echo is checked: the stale PONG "old" was not taken
    assert c.counters.stale_replies == 1 and c.counters.timeouts == 0


def test_reply_with_a_wrong_seq_is_never_accepted(proxied) -> None:
    link, c = proxied
    link.faults["to_host"].append(rewrite(seq=lambda s: (s + 1) & 0xFFFF))
    c.ping(b"p")
    assert c.counters.stale_replies == 1 and c.counters.timeouts == 1 and c.counters.retries == 1


# ------------------------------------------------------------------------------------------ damaged frames
def test_crc_error_in_a_reply_is_counted_and_retried(proxied) -> None:
    link, c = proxied
    info = c.hello()
    expected = c.infer(identity(info.n_sensors)).pose
    link.faults["to_host"].append(flip_bit(8 * 20 + 3))  # inside the POSE payload
    pose = c.infer(identity(info.n_sensors)).pose
    assert np.array_equal(pose, expected)
    assert c.counters.crc_errors == 1 and c.transport.rx_errors["BAD_CRC"] == 1
    assert c.counters.timeouts == 1 and c.counters.retries == 1


def test_damaged_request_is_retried_at_once(proxied) -> None:
    link, c = proxied
    c.timeout = 3.0
    link.faults["to_device"].append(flip_bit(8 * 7))  # the device answers ERROR BAD_CRC, seq 0xFFFF
    t0 = time.monotonic()
    assert c.ping(b"hello") > 0
    assert time.monotonic() - t0 < 1.5  # no timeout was waited for
    errors = [f for f in link.sent("to_host") if f.type == P.MsgType.ERROR]
    assert len(errors) == 1 and errors[0].seq == P.SEQ_UNSOLICITED
    assert P.unpack_error(errors[0].payload).code == P.ErrorCode.BAD_CRC
    assert c.counters.damaged_reports == 1 and c.counters.resends == 1 and c.counters.timeouts == 0
    assert c.counters.retries == 0  # an immediate resend does not use up a try
    assert c.stats()["crc_errors"] == 1  # the device counted it too


def test_stale_damage_reports_do_not_use_up_tries(device: DeviceClient) -> None:
    """ERRORs (seq 0xFFFF) for garbage sent before a request arrive while it is pending: the host
    resends at once within the same try, so even with no retries the request is answered."""
    device.hello()
    device.retries = 0
    device.transport.send_bytes(b"\x00\x05ab\x00\x00\x07cd\x00")  # two BAD_FRAMEs, not yet read
    assert device.ping(b"after garbage") > 0
    assert device.counters.damaged_reports == 2 and device.counters.resends == 2
    assert device.counters.timeouts == 0 and device.counters.retries == 0


def test_resync_after_garbage_before_a_reply(proxied) -> None:
    link, c = proxied
    info = c.hello()
    # garbage ended by a delimiter: one undecodable frame, the reply after it is received normally
    link.faults["to_host"].append(prefix(b"\x17garbage\xff\xfe\x00"))
    c.infer(identity(info.n_sensors))
    assert c.counters.decode_errors + c.counters.crc_errors == 1 and c.counters.retries == 0
    # garbage glued to the reply (no delimiter): that reply is lost; the retry brings the next one
    link.faults["to_host"].append(prefix(b"\x03\x99"))
    c.infer(identity(info.n_sensors))
    assert c.counters.decode_errors + c.counters.crc_errors == 2
    assert c.counters.retries == 1 and c.counters.timeouts == 1


def test_garbage_towards_the_device_never_breaks_the_link(device: DeviceClient) -> None:
    rng = np.random.default_rng(7)
    c = device
    info = c.hello()
    expected = c.infer(identity(info.n_sensors)).pose
    for size in (1, 7, 100, 523, 524, 2000):
        c.transport.send_bytes(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
        t0 = time.monotonic()
        assert np.array_equal(c.infer(identity(info.n_sensors)).pose, expected)
        assert time.monotonic() - t0 < 1.5
    assert c.counters.timeouts == 0


# ------------------------------------------------------------------------------------------ wrong devices
def test_reply_of_another_type_is_a_clear_error(proxied) -> None:
    link, c = proxied
    link.faults["to_host"].append(rewrite(msg_type=P.MsgType.POSE))
    with pytest.raises(SparseposeError, match="answered PING with message type 0x83, expected PONG"):
        c.ping(b"t")


def test_reply_in_another_protocol_version_is_a_clear_error(proxied) -> None:
    link, c = proxied
    link.faults["to_host"].append(rewrite(version=2))
    with pytest.raises(SparseposeError, match="answered HELLO in protocol version 2, this host speaks version 1"):
        c.hello()


@pytest.mark.parametrize(
    ("request_name", "reply_fix", "message"),
    [
        ("hello", rewrite(payload=lambda p: p[:-1]), "malformed INFO"),
        ("infer", rewrite(payload=lambda p: p[:100]), "malformed POSE"),
        ("stats", rewrite(payload=lambda p: p + b"\x00"), "malformed LINK_STATS"),
        ("reset", rewrite(payload=b""), "malformed RESET_ACK"),
        ("bad_infer", rewrite(payload=lambda p: p[:3]), "malformed ERROR"),
    ],
)
def test_malformed_reply_payloads_are_clear_errors(proxied, request_name: str, reply_fix: Fault, message: str) -> None:
    link, c = proxied
    n = c.hello().n_sensors
    bad = identity(n)
    bad[0, 1] = -32768
    call = {
        "hello": c.hello,
        "infer": lambda: c.infer(identity(n)),
        "stats": c.stats,
        "reset": c.reset,
        "bad_infer": lambda: c.infer(bad),
    }[request_name]
    link.faults["to_host"].append(reply_fix)
    with pytest.raises(SparseposeError, match=message):
        call()


def test_echoing_line_is_a_clear_error() -> None:
    """pyserial's loop:// gives back every byte sent: a 'device' that echoes (e.g. a loopback plug)."""
    c = DeviceClient(open_transport("loop://"), timeout=0.2, retries=0)
    with pytest.raises(SparseposeError, match="answered HELLO with message type 0x01.*protocol version 1"):
        c.hello()
    c.close()


def test_talker_of_another_protocol_times_out_bounded() -> None:
    """Something else on the port (an NMEA GPS streaming text): a timeout error, never a hang."""
    srv = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def talk() -> None:
        conn, _ = srv.accept()
        with conn:
            while not stop.is_set():
                try:
                    conn.sendall(b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n")
                except OSError:
                    return
                time.sleep(0.005)

    t = threading.Thread(target=talk, daemon=True)
    t.start()
    c = DeviceClient(open_transport(f"socket://127.0.0.1:{srv.getsockname()[1]}"), timeout=0.25, retries=1)
    t0 = time.monotonic()
    try:
        with pytest.raises(SparseposeError, match="no valid INFO reply.*2 tries"):
            c.hello()
        assert time.monotonic() - t0 < 1.5
    finally:
        c.close()
        stop.set()
        t.join(timeout=5)
        srv.close()


# ------------------------------------------------------------------------------------------ ERROR replies
def test_error_replies_map_to_clear_errors(proxied) -> None:
    link, c = proxied
    n = c.hello().n_sensors
    bad = identity(n)
    bad[2, 3] = -32768
    with pytest.raises(DeviceRejected) as exc:
        c.infer(bad)
    assert isinstance(exc.value, SparseposeError) and exc.value.error.detail == -1
    text = str(exc.value)
    assert link.url in text and "ERROR BAD_INPUT" in text and "for INFER" in text and "NaN-like" in text
    half = identity(n)
    half[0, 0] = 8192  # |q| = 0.5
    with pytest.raises(DeviceRejected, match="norm is not 1") as exc:
        c.infer(half)
    assert exc.value.error.detail == -2
    with pytest.raises(DeviceRejected, match=f"BAD_LENGTH.*for INFER.*expects a {8 * n}-byte payload"):
        c.request(P.MsgType.INFER, b"\x00" * 8)
    with pytest.raises(DeviceRejected, match="NOT_STREAMING"):
        c.stream_stop()
    c.stream_start(50)
    with pytest.raises(DeviceRejected, match="BUSY.*for INFER"):
        c.infer(identity(n))
    assert c.stream_stop()["received"] == 0
    link.faults["to_device"].append(rewrite(version=3))  # the real device answers WRONG_VERSION
    with pytest.raises(DeviceRejected, match="WRONG_VERSION.*speaks protocol version 1"):
        c.ping(b"v3")
    assert c.counters.device_errors == 6 and c.counters.retries == 0  # rejections are not retried
    assert c.ping(b"still fine") > 0


# ------------------------------------------------------------------------------------------ dead or silent devices
def test_silent_device_times_out_bounded_and_recovers(binary: Path) -> None:
    with emulator.start_device(binary, "host", "serial") as dev:  # pty
        c = DeviceClient(open_transport(dev.url), timeout=0.25, retries=1)
        try:
            c.hello()
            os.kill(dev.process.pid, signal.SIGSTOP)
            t0 = time.monotonic()
            try:
                with pytest.raises(SparseposeError, match="no valid PONG reply.*2 tries of 0.25 s"):
                    c.ping(b"anyone?")
                elapsed = time.monotonic() - t0
            finally:
                os.kill(dev.process.pid, signal.SIGCONT)
            assert 0.5 <= elapsed < 1.5
            assert c.ping(b"back") > 0  # the two queued PONGs of the old request are skipped as stale
            assert c.counters.stale_replies >= 1
        finally:
            c.close()


@pytest.mark.parametrize("tcp", [False, True], ids=["pty", "tcp"])
def test_device_dying_is_reported_at_once(binary: Path, tcp: bool) -> None:
    with emulator.start_device(binary, "host", "serial", tcp=tcp) as dev:
        c = DeviceClient(open_transport(dev.url), timeout=5.0, retries=2)
        try:
            c.hello()
            dev.process.kill()
            dev.process.wait(timeout=5)
            t0 = time.monotonic()
            with pytest.raises(SparseposeError, match="link to the device.*closed"):
                c.ping(b"x")
                c.ping(b"y")  # a TCP write into a freshly closed socket may still succeed once
            assert time.monotonic() - t0 < 2.0  # noticed from the link, not by waiting 3 x 5 s
        finally:
            c.close()


def test_tcp_transport_switches_nagle_off(tcp_device: emulator.EmulatedDevice) -> None:
    tr = open_transport(tcp_device.url)
    try:
        assert isinstance(tr, SerialTransport) and tr.nodelay
        sock = tr._port._socket
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
    finally:
        tr.close()


# ------------------------------------------------------------------------------------------ stream timeout
def test_stream_counts_a_reply_not_there_within_reply_timeout_as_lost(proxied) -> None:
    """``run_stream(reply_timeout=T)`` (``stream --timeout T``): a frame whose reply is dropped is
    lost once T has passed, and the stream goes on; the others are answered."""
    from sparsepose.host.stream import run_stream

    link, c = proxied
    info = c.hello()
    frames = np.repeat(identity(info.n_sensors)[None], 12, axis=0)
    keep = lambda seg: seg + b"\x00"  # noqa: E731
    link.faults["to_host"].extend([keep, keep, keep, drop, drop])  # STARTED, poses 0-1, drop 2-3
    t0 = time.monotonic()
    res = run_stream(c, frames, 100.0, reply_timeout=0.15, window=1)
    elapsed = time.monotonic() - t0
    assert res.sent == 12 and res.lost == 2 and res.answered == 10, res.to_json()
    assert elapsed < 2.0  # two waits of 0.15 s, not the default second each


def test_stream_cli_passes_timeout_as_the_reply_timeout(shared: dict, library: Path, monkeypatch) -> None:
    """``sparsepose stream URL --timeout 0.25`` reaches run_stream as its reply_timeout."""
    import link_fixtures as testing

    from sparsepose import cli
    from sparsepose.host import stream

    seen: dict[str, float] = {}
    real = stream.run_stream

    def spy(*args, **kwargs):
        seen["reply_timeout"] = kwargs["reply_timeout"]
        return real(*args, **kwargs)

    monkeypatch.setattr(stream, "run_stream", spy)
    data = testing.tiny_dataset(shared["root"])
    url = f"inproc://{shared['model']}"
    argv = ["stream", url, "--data", str(data), "--frames", "3", "--rate", "200", "--timeout", "0.25", "--json"]
    code = cli.main(argv)
    assert code == 0 and seen == {"reply_timeout": 0.25}
