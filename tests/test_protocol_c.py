"""The C codec (firmware/src) against the Python codec (host/protocol.py), property by property.

The C files are built by the firmware Makefile into a small shared library (APP=fuzz/codec_shim:
firmware/fuzz/codec_shim/codec_shim.c over the PROTOCOL part of firmware/sources.mk) and driven
through ctypes with the same inputs as the Python side.
"""

from __future__ import annotations

import ctypes
import shutil
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sparsepose.codegen import build
from sparsepose.host import protocol as P


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> ctypes.CDLL:
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("gcc/make not installed")
    out = build.make("host", "fuzz/codec_shim", tmp_path_factory.mktemp("shim"), options={"OPT": "-O1"})
    assert out.name == "libcodec_shim.so"
    so = ctypes.CDLL(str(out))
    so.shim_crc16.restype = ctypes.c_uint16
    so.shim_cobs_encode.restype = ctypes.c_size_t
    so.shim_cobs_decode.restype = ctypes.c_long
    so.shim_frame_build.restype = ctypes.c_size_t
    for name in ("shim_rx_stream", "shim_slcan_stream", "shim_isotp_session"):
        getattr(so, name).restype = ctypes.c_long
    so.shim_slcan_encode.restype = ctypes.c_size_t
    return so


def records(buf: bytes, n: int) -> list[tuple[int, int, bytes]]:
    out, i = [], 0
    while i < n:
        kind, code, length = buf[i], buf[i + 1], struct.unpack_from("<H", buf, i + 2)[0]
        out.append((kind, code, bytes(buf[i + 4 : i + 4 + length])))
        i += 4 + length
    return out


def c_rx(lib: ctypes.CDLL, data: bytes) -> list[tuple[int, int, bytes]]:
    cap = 8 * len(data) + 4096
    out = ctypes.create_string_buffer(cap)
    n = lib.shim_rx_stream(data, ctypes.c_size_t(len(data)), out, ctypes.c_size_t(cap))
    assert n >= 0
    return records(out.raw, n)


def py_rx(data: bytes) -> list[tuple[int, int, bytes]]:
    res = []
    for item in P.Deframer().feed(data):
        if isinstance(item, P.FrameError):
            res.append((2, int(item.code), b""))
        else:
            res.append((1, 0, P.build_raw(item.type, item.seq, item.payload, item.version)))
    return res


@given(st.binary(max_size=1200))
def test_crc_matches(lib: ctypes.CDLL, data: bytes) -> None:
    assert lib.shim_crc16(data, ctypes.c_size_t(len(data))) == P.crc16(data)


@given(st.binary(max_size=1200))
def test_cobs_matches(lib: ctypes.CDLL, data: bytes) -> None:
    cap = len(data) + len(data) // 254 + 2
    out = ctypes.create_string_buffer(cap)
    n = lib.shim_cobs_encode(data, ctypes.c_size_t(len(data)), out, ctypes.c_size_t(cap))
    assert out.raw[:n] == P.cobs_encode(data)
    dec = ctypes.create_string_buffer(len(data) + 1)
    m = lib.shim_cobs_decode(out.raw[:n], ctypes.c_size_t(n), dec, ctypes.c_size_t(len(data) + 1))
    assert dec.raw[:m] == data


@given(st.binary(max_size=600))
def test_cobs_decode_agrees_on_garbage(lib: ctypes.CDLL, data: bytes) -> None:
    dec = ctypes.create_string_buffer(len(data) + 1)
    m = lib.shim_cobs_decode(data, ctypes.c_size_t(len(data)), dec, ctypes.c_size_t(len(data) + 1))
    try:
        expect = P.cobs_decode(data)
    except P.CobsError:
        assert m == -1
    else:
        assert dec.raw[:m] == expect


@given(st.binary(max_size=P.MAX_PAYLOAD), st.integers(0, 255), st.integers(0, 0xFFFF))
def test_frame_build_matches(lib: ctypes.CDLL, payload: bytes, msg_type: int, seq: int) -> None:
    out = ctypes.create_string_buffer(P.MAX_RAW_FRAME)
    n = lib.shim_frame_build(msg_type, seq, payload, ctypes.c_size_t(len(payload)), out, P.MAX_RAW_FRAME)
    assert out.raw[:n] == P.build_raw(msg_type, seq, payload)


stream_parts = st.one_of(
    st.binary(max_size=80),
    st.builds(
        lambda t, s, p: P.encode_frame(t, s, p), st.integers(0, 255), st.integers(0, 0xFFFF), st.binary(max_size=300)
    ),
    st.just(b"\x00"),
    st.just(b"\x07" * 600),  # an overrun
)


@settings(max_examples=150)
@given(st.lists(stream_parts, max_size=8))
def test_stream_receiver_matches(lib: ctypes.CDLL, parts: list[bytes]) -> None:
    """Same frames and the same error codes, in the same order, for any byte stream."""
    data = b"".join(parts)
    assert c_rx(lib, data) == py_rx(data)


def test_spec_examples_in_c(lib: ctypes.CDLL) -> None:
    wire = bytes.fromhex("04 01 02 01 02 03 01 05 68 69 48 55 00")
    ((kind, code, raw),) = c_rx(lib, wire)
    assert (kind, code) == (1, 0) and raw == bytes.fromhex("01 02 01 00 03 00 00 68 69 48 55")
    assert lib.shim_crc16(b"123456789", ctypes.c_size_t(9)) == 0x29B1


# ------------------------------------------------------------------------------------------ SLCAN


def c_slcan(lib: ctypes.CDLL, text: bytes) -> list[tuple[int, int, bytes]]:
    cap = 16 * len(text) + 64
    out = ctypes.create_string_buffer(cap)
    n = lib.shim_slcan_stream(text, ctypes.c_size_t(len(text)), out, ctypes.c_size_t(cap))
    assert n >= 0
    return records(out.raw, n)


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_slcan_frames_roundtrip(lib: ctypes.CDLL, can_id: int, data: bytes) -> None:
    import can
    from can.interfaces.slcan import slcanBus  # noqa: F401 - the host side's encoder is python-can's

    text = f"t{can_id:03X}{len(data)}{data.hex().upper()}".encode()
    recs = c_slcan(lib, b"O\r" + text + b"\r")
    assert recs[0] == (3, 0, b"\r")
    assert recs[1] == (1, 0, struct.pack("<HB", can_id, len(data)) + data)
    assert recs[2] == (3, 0, b"z\r")
    out = ctypes.create_string_buffer(32)
    n = lib.shim_slcan_encode(can_id, len(data), data.ljust(8, b"\0"), out, 32)
    assert out.raw[:n] == text + b"\r"
    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
    assert msg.dlc == len(data)


def test_slcan_commands_and_errors(lib: ctypes.CDLL) -> None:
    recs = c_slcan(lib, b"t1230\rC\rS6\rV\rN\rO\rS8\rXYZ\rt12\r" + b"t" * 40 + b"\rT123456782AABB\r")
    replies = [r[2] for r in recs if r[0] == 3]
    assert replies == [b"\a", b"\r", b"\r", b"V0101\r", b"NSP01\r", b"\r", b"\a", b"\a", b"\a", b"\a", b"Z\r"]
    assert not [r for r in recs if r[0] == 1]  # no frame while closed, none from the extended one


@given(st.binary(max_size=400))
def test_slcan_survives_garbage(lib: ctypes.CDLL, data: bytes) -> None:
    recs = c_slcan(lib, data)
    for kind, _, body in recs:
        assert kind in (1, 3)
        if kind == 1:
            assert body[2] <= 8 and len(body) == 3 + body[2]


# ------------------------------------------------------------------------------------------ ISO-TP


def frame_rec(can_id: int, data: bytes, t_ms: int = 0) -> bytes:
    return struct.pack("<HB", can_id, len(data)) + data.ljust(8, b"\0") + struct.pack("<I", t_ms)


def isotp_frames(msg: bytes) -> list[bytes]:
    """Reference segmentation (what can-isotp sends with no padding)."""
    if len(msg) <= 7:
        return [bytes([len(msg)]) + msg]
    out = [bytes([0x10 | (len(msg) >> 8), len(msg) & 0xFF]) + msg[:6]]
    sn, i = 1, 6
    while i < len(msg):
        out.append(bytes([0x20 | sn]) + msg[i : i + 7])
        sn, i = (sn + 1) & 0xF, i + 7
    return out


def c_isotp(lib: ctypes.CDLL, frames: list[bytes], tx: bytes = b"") -> list[tuple[int, int, bytes]]:
    blob = b"".join(frames)
    cap = 64 * (len(frames) + 80) + 4096
    out = ctypes.create_string_buffer(cap)
    n = lib.shim_isotp_session(
        blob, ctypes.c_size_t(len(frames)), tx, ctypes.c_size_t(len(tx)), out, ctypes.c_size_t(cap)
    )
    assert n >= 0
    return records(out.raw, n)


@given(st.binary(min_size=1, max_size=P.MAX_RAW_FRAME))
def test_isotp_receive(lib: ctypes.CDLL, msg: bytes) -> None:
    recs = c_isotp(lib, [frame_rec(0x6A0, f) for f in isotp_frames(msg)])
    assert (1, 0, msg) in recs
    if len(msg) > 7:  # flow control: continue, BS 0, STmin 0
        assert recs[0] == (4, 0, struct.pack("<HB", 0x6A8, 3) + b"\x30\x00\x00")


def test_isotp_oversize_and_bad_sequence(lib: ctypes.CDLL) -> None:
    recs = c_isotp(lib, [frame_rec(0x6A0, b"\x1f\xff" + b"\0" * 6)])  # 4095 bytes announced
    assert recs == [(4, 0, struct.pack("<HB", 0x6A8, 3) + b"\x32\x00\x00"), (2, 2, b"")]
    frames = isotp_frames(bytes(range(30)))
    frames[2] = bytes([0x23]) + frames[2][1:]  # wrong sequence number
    recs = c_isotp(lib, [frame_rec(0x6A0, f) for f in frames])
    assert (2, 3, b"") in recs and not [r for r in recs if r[0] == 1]


def test_isotp_timeout_abandons_reception(lib: ctypes.CDLL) -> None:
    frames = isotp_frames(bytes(range(20)))
    recs = c_isotp(
        lib, [frame_rec(0x6A0, frames[0], 0), frame_rec(0x6A0, frames[1], 1500), frame_rec(0x6A0, frames[2], 1501)]
    )
    assert not [r for r in recs if r[0] == 1]  # the late consecutive frames are stray


@given(st.binary(min_size=8, max_size=P.MAX_RAW_FRAME), st.integers(0, 4))
def test_isotp_send_segments_with_flow_control(lib: ctypes.CDLL, msg: bytes, bs: int) -> None:
    """The device's sender against the reference segmentation, honouring the block size."""
    fcs = [frame_rec(0x6A0, bytes([0x30, bs, 0])) for _ in range(len(msg) // 7 + 2)]
    recs = c_isotp(lib, fcs, tx=msg)
    sent = [r[2][3:] for r in recs if r[0] == 4]
    assert sent == isotp_frames(msg)


@given(st.lists(st.binary(min_size=0, max_size=8), max_size=40))
def test_isotp_survives_garbage(lib: ctypes.CDLL, frames: list[bytes]) -> None:
    recs = c_isotp(lib, [frame_rec(0x6A0, f) for f in frames])
    for kind, _, body in recs:
        assert kind in (1, 2, 4) and len(body) <= P.MAX_RAW_FRAME
