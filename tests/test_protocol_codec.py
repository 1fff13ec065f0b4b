"""Property tests of the host codec (host/protocol.py): CRC, COBS, frames and the stream receiver."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sparsepose.host import protocol as P

payloads = st.binary(min_size=0, max_size=P.MAX_PAYLOAD)


def test_crc_check_value() -> None:
    assert P.crc16(b"123456789") == 0x29B1
    assert P.crc16(b"") == 0xFFFF


def test_spec_example_frames() -> None:
    # docs/protocol.md section 2.2
    assert P.encode_frame(P.MsgType.PING, 1, b"\x00hi").hex(" ") == "04 01 02 01 02 03 01 05 68 69 48 55 00"
    q = np.array([[16384, 0, 0, 0]], dtype=np.int16)
    assert P.encode_frame(P.MsgType.INFER, 7, P.pack_quats(q)).hex(" ") == (
        "04 01 03 07 02 08 01 02 40 01 01 01 01 01 03 42 82 00"
    )


@given(st.binary(max_size=2000))
def test_cobs_roundtrip_has_no_zero(data: bytes) -> None:
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + len(data) // 254 + 1
    assert P.cobs_decode(enc) == data


@given(payloads, st.integers(0, 255), st.integers(0, 0xFFFF))
def test_frame_roundtrip(payload: bytes, msg_type: int, seq: int) -> None:
    wire = P.encode_frame(msg_type, seq, payload)
    assert len(wire) - 1 <= P.MAX_ENCODED_FRAME
    (item,) = P.Deframer().feed(wire)
    assert item == P.Frame(msg_type, seq, payload)


@given(
    st.lists(st.tuples(st.integers(1, 8), st.integers(0, 0xFFFE), st.binary(max_size=64)), max_size=6),
    st.binary(max_size=300),
    st.integers(1, 64),
)
def test_resync_after_garbage(frames: list, garbage: bytes, chunk: int) -> None:
    """Garbage before the frames costs at most one frame; every later frame arrives intact."""
    wire = garbage + b"\x00" + b"".join(P.encode_frame(t, s, p) for t, s, p in frames)
    d = P.Deframer()
    got = []
    for i in range(0, len(wire), chunk):  # arbitrary splits
        got += d.feed(wire[i : i + chunk])
    good = [g for g in got if isinstance(g, P.Frame)]
    expect = [P.Frame(t, s, p) for t, s, p in frames]
    assert good[-len(expect) :] == expect if expect else True
    assert len(good) <= len(expect) + 1  # garbage may (very rarely) decode to one valid frame


@given(payloads, st.integers(0, 2000), st.integers(0, 7))
def test_single_bit_flip_never_yields_a_wrong_frame(payload: bytes, pos: int, bit: int) -> None:
    wire = bytearray(P.encode_frame(P.MsgType.INFER, 5, payload))
    i = pos % (len(wire) - 1)  # not the delimiter
    wire[i] ^= 1 << bit
    out = P.Deframer().feed(bytes(wire) + b"\x00")
    frames = [o for o in out if isinstance(o, P.Frame)]
    assert all(f == P.Frame(P.MsgType.INFER, 5, payload) for f in frames) and not frames
    assert any(isinstance(o, P.FrameError) for o in out)


def test_receiver_errors_named() -> None:
    d = P.Deframer()
    raw = bytearray(P.build_raw(P.MsgType.PING, 3, b"abc"))
    raw[-1] ^= 0xFF
    (e,) = d.feed(P.cobs_encode(bytes(raw)) + b"\x00")
    assert isinstance(e, P.FrameError) and e.code == P.ErrorCode.BAD_CRC
    (e,) = d.feed(b"\x05\x01\x00")  # code points past the end
    assert e.code == P.ErrorCode.BAD_FRAME
    (e,) = d.feed(b"\x01" * (P.MAX_ENCODED_FRAME + 10) + b"\x00")
    assert e.code == P.ErrorCode.OVERRUN
    # wrong length field with a good CRC
    body = bytes([1, 2, 1, 0, 9, 0]) + b"abc"
    bad = body + P.crc16(body).to_bytes(2, "little")
    (e,) = d.feed(P.cobs_encode(bad) + b"\x00")
    assert e.code == P.ErrorCode.BAD_LENGTH
    assert d.feed(b"\x00\x00\x00") == []  # empty frames are ignored
    assert d.errors["BAD_CRC"] == 1 and d.errors["OVERRUN"] == 1


@settings(max_examples=50)
@given(st.lists(st.integers(0, 22), min_size=1, max_size=23, unique=True), st.binary(min_size=32, max_size=32))
def test_info_roundtrip(segs: list[int], digest: bytes) -> None:
    from sparsepose.core.body import SEGMENTS

    info = P.DeviceInfo(
        protocol_version=1,
        max_payload=512,
        firmware_version="0.1.0",
        build_target="host",
        model_hash=digest.hex(),
        kind="mlp",
        q_frac_bits=14,
        pelvis_inclination=False,
        cycle_unit="us",
        cpu_hz=0,
        sensor_segments=tuple(SEGMENTS[i] for i in segs),
        config_name="D",
        halves={"upper": P.HalfShape(2, 11, 0, 0, (8, 250, 100, 44)), "lower": P.HalfShape(2, 6, 0, 0, ())},
    )
    payload = P.pack_info(info)
    assert len(payload) == P.INFO_SIZE == 162
    assert P.unpack_info(payload) == info


def test_pose_and_error_layouts() -> None:
    pose = np.arange(92, dtype=np.int16).reshape(23, 4)
    payload = (1234).to_bytes(4, "little") + P.pack_quats(pose)
    got = P.unpack_pose(payload)
    assert got.cycles == 1234 and np.array_equal(got.pose, pose)
    with pytest.raises(P.FrameError):
        P.unpack_pose(payload[:-1])
    err = P.unpack_error(P.pack_error(P.ErrorCode.BAD_INPUT, P.MsgType.INFER, -2))
    assert err == P.DeviceError(4, 3, -2) and "BAD_INPUT" in err.describe()


def test_error_details_agree_with_the_firmware() -> None:
    """The STREAM_START details and the raw-CAN incomplete code are the C headers' values."""
    import re
    from pathlib import Path

    fw = Path(__file__).resolve().parents[1] / "firmware"
    proto = (fw / "src" / "sp_protocol.h").read_text()
    details = {int(v): name for name, v in re.findall(r"#define SP_DETAIL_STREAM_(\w+)\s+(\d+)", proto)}
    assert sorted(details) == sorted(P.STREAM_START_ERROR_TEXT) == [1, 2, 3]
    dev = (fw / "include" / "sp_protocol_device.h").read_text()
    assert re.search(r"#define SP_CAN_RAW_INCOMPLETE\s+\((-\d+)\)", dev).group(1) == str(P.RAW_INCOMPLETE)
    text = P.DeviceError(P.ErrorCode.BAD_INPUT, P.MsgType.STREAM_START, 2).describe()
    assert "flag bits 3-7 and the reserved byte must be 0, bit 2 only with bit 1" in text
    assert "expects a 40-byte payload" in P.DeviceError(P.ErrorCode.BAD_LENGTH, P.MsgType.INFER, 40).describe()
