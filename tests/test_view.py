"""Skeleton drawings: a dataset frame and side-by-side poses."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sparsepose.core import body, kinematics
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data import synth, view

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def ds():
    return synth.generate(subjects=1, minutes=0.2, rate=60.0, seed=5)


def test_draw_frame_writes_png_and_refuses_overwrite(ds, tmp_path):
    out = tmp_path / "f.png"
    assert view.draw_frame(ds, 10, out, overwrite=False) == out
    assert out.read_bytes()[:8] == PNG
    before = out.read_bytes()
    with pytest.raises(SparseposeError, match="already exists"):
        view.draw_frame(ds, 20, out, overwrite=False)
    assert out.read_bytes() == before
    view.draw_frame(ds, ds.frames - 1, out, overwrite=True)
    assert out.read_bytes() != before
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]  # no temporary files left


def test_unknown_image_format_is_a_clean_error(ds, tmp_path):
    with pytest.raises(SparseposeError, match="cannot draw"):
        view.draw_frame(ds, 0, tmp_path / "pose.xyz")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("frame", [-1, 10**9])
def test_bad_frame_names_the_range(ds, tmp_path, frame):
    with pytest.raises(SparseposeError, match=rf"0\.\.{ds.frames - 1}"):
        view.draw_frame(ds, frame, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_draw_poses_side_by_side(ds, tmp_path):
    q = np.asarray(ds.quat[[5, 500]], dtype=float)
    p = kinematics.joint_positions(q, ds.offsets[0], ds.ends[0])
    assert p.shape == (2, body.NUM_SEGMENTS + len(body.LEAVES), 3)
    out = view.draw_poses([p[0], p[1]], ["true", "estimated"], tmp_path / "cmp.png")
    assert out.read_bytes()[:8] == PNG
    # Without ends (23 joints) works too; bad shapes and mismatched titles are clean errors.
    view.draw_poses([p[0, :23]], None, tmp_path / "one.png", views=("front", "side", "top"))
    with pytest.raises(SparseposeError):
        view.draw_poses([np.zeros((5, 3))], None, tmp_path / "bad.png")
    with pytest.raises(SparseposeError):
        view.draw_poses([p[0]], ["a", "b"], tmp_path / "bad.png")
    with pytest.raises(SparseposeError, match="already exists"):
        view.draw_poses([p[0]], None, tmp_path / "cmp.png", overwrite=False)


def test_bones_cover_the_tree_with_side_colours():
    assert len(view.BONES) == body.NUM_SEGMENTS - 1 + len(body.LEAVES)
    names = {n for _, _, n in view.BONES}
    assert view._colour("LeftForeArm") == view.LEFT_COLOUR
    assert view._colour("RightToe") == view.RIGHT_COLOUR
    assert view._colour("T8") == view.MID_COLOUR
    assert "Head" in names


# ------------------------------------------------------------------ view --live: tap, decoders, feed
# The pass-through tap of ``sparsepose view --live`` (host/view/tap.py) and what it decodes from the
# copies (tapdecode.py, livefeed.py): on real sockets and ptys, without a device or a browser (the
# whole command against the host device and chromium is in tests/test_view_live.py).
def _device_info(
    segments: tuple[str, ...] = ("Pelvis", "LeftForeArm", "RightForeArm", "LeftLowerLeg", "RightLowerLeg"),
):
    from link_fixtures import sample_device_info

    from sparsepose.host import protocol as P

    half = P.HalfShape(len(segments), 4, 0, 0, ())
    return sample_device_info(sensor_segments=segments, config_name="D", halves={"upper": half, "lower": half})


def _quats(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return np.round(q / np.linalg.norm(q, axis=-1, keepdims=True) * 16384).astype(np.int16)


def test_cobs_decoder_takes_frames_split_anywhere_and_names_bad_ones():
    from sparsepose.host import protocol as P
    from sparsepose.host.view.tapdecode import CobsDecoder, Message, Undecodable

    q = _quats(5, 1)
    good = [P.encode_frame(P.MsgType.INFER, s, P.pack_quats(q)) for s in (1, 2, 3)]
    bad = bytearray(P.encode_frame(P.MsgType.INFER, 4, P.pack_quats(q)))
    bad[10] ^= 0x01  # a flipped bit: the CRC (or COBS) no longer holds
    stream = b"\x00" + good[0] + bytes(bad) + good[1] + good[2]
    dec = CobsDecoder(0)
    events = []
    for k in range(0, len(stream), 7):  # 7-byte chunks: frames cross chunk boundaries
        events += dec.feed(float(k), stream[k : k + 7])
    msgs = [e for e in events if isinstance(e, Message)]
    assert [m.frame.seq for m in msgs] == [1, 2, 3]
    assert all(np.array_equal(P.unpack_quats(m.frame.payload, 5), q) for m in msgs)
    assert [e.reason for e in events if isinstance(e, Undecodable)] == ["BAD_CRC"]
    # A gap (chunks dropped for the view) discards the partial frame: the next one decodes cleanly.
    half = good[0][:20]
    assert dec.feed(0.0, half) == []
    out = dec.feed(1.0, good[1], gap=True)
    assert [e.frame.seq for e in out if isinstance(e, Message)] == [2] and len(out) == 1


def _slcan(can_id: int, data: bytes) -> bytes:
    return f"t{can_id:03X}{len(data)}{data.hex().upper()}\r".encode()


def _isotp_lines(can_id: int, raw: bytes) -> bytes:
    """ISO 15765-2 segmentation written out here (single / first + consecutive frames) as SLCAN lines."""
    if len(raw) <= 7:
        return _slcan(can_id, bytes([len(raw)]) + raw)
    out = _slcan(can_id, bytes([0x10 | (len(raw) >> 8), len(raw) & 0xFF]) + raw[:6])
    sn, rest = 1, raw[6:]
    while rest:
        out += _slcan(can_id, bytes([0x20 | sn]) + rest[:7])
        sn, rest = (sn + 1) & 0x0F, rest[7:]
    return out


def test_slcan_decoder_reassembles_isotp_and_raw_can_sets():
    from sparsepose.host import protocol as P
    from sparsepose.host.view.tapdecode import Message, RawPose, RawSensors, SlcanDecoder, Undecodable

    q = _quats(5, 2)
    raw = P.build_raw(P.MsgType.STREAM_FRAME, 9, P.pack_stream_frame(41, q))
    text = b"\rS6\rO\r" + _isotp_lines(0x6A0, raw) + _slcan(0x6A0, bytes([0x30, 0, 0]))  # + flow control
    text += _isotp_lines(0x6A0, P.build_raw(P.MsgType.HELLO, 10))  # a single frame
    dec = SlcanDecoder(0, 5, 0x6A0)
    events = []
    for k in range(0, len(text), 5):
        events += dec.feed(0.0, text[k : k + 5])
    msgs = [e for e in events if isinstance(e, Message)]
    assert [(m.frame.type, m.frame.seq) for m in msgs] == [(P.MsgType.STREAM_FRAME, 9), (P.MsgType.HELLO, 10)]
    assert np.array_equal(P.unpack_quats(msgs[0].frame.payload[4:], 5), q)
    # A lost consecutive frame is a sequence error, not a wrong message.
    lines = _isotp_lines(0x6A0, raw).split(b"\r")
    broken = b"\r".join(lines[:2] + lines[3:])
    assert [e.reason for e in dec.feed(0.0, broken) if isinstance(e, Undecodable)] == ["ISOTP_SEQUENCE"]
    # Raw CAN (docs/protocol.md 5.3): sensor frames 0x100+i, complete when sensor n-1 arrives ...
    sets = SlcanDecoder(0, 5, 0x6A0).feed(
        0.0, b"".join(_slcan(0x100 + i, q[i].astype("<i2").tobytes()) for i in (1, 0, 2, 3, 4))
    )
    assert len(sets) == 1 and isinstance(sets[0], RawSensors) and np.array_equal(sets[0].quats, q)
    # ... and the 23 segments closed by 0x140 from the device.
    pose = _quats(23, 3)
    reply = b"".join(_slcan(0x120 + s, pose[s].astype("<i2").tobytes()) for s in range(23))
    reply += _slcan(0x140, (7).to_bytes(4, "little") + (123).to_bytes(4, "little"))
    (ev,) = SlcanDecoder(1, 5, 0x6A8).feed(0.0, reply + b"z\r")
    assert isinstance(ev, RawPose) and ev.counter == 7 and np.array_equal(ev.pose, pose)


def test_live_feed_matches_replies_by_seq_and_counts_the_rest():
    from sparsepose.host import protocol as P
    from sparsepose.host.view.livefeed import LiveFeed
    from sparsepose.host.view.tap import TO_CLIENT, TO_DEVICE
    from sparsepose.host.view.tapdecode import Message, Undecodable

    feed = LiveFeed(_device_info())
    q, pose = _quats(5, 4), _quats(23, 5)
    body = (1234).to_bytes(4, "little") + P.pack_quats(pose)
    seen = [
        Message(TO_DEVICE, 1.000, P.Frame(P.MsgType.INFER, 5, P.pack_quats(q))),
        Message(TO_DEVICE, 1.001, P.Frame(P.MsgType.CALIBRATE, 6, b"\x00" * 4)),
        Message(TO_DEVICE, 1.002, P.Frame(0x0B, 7, b"\x00" * 8)),  # MODEL_DATA (docs/protocol.md 3.12)
        Message(TO_CLIENT, 1.004, P.Frame(P.MsgType.POSE, 5, body)),
        Message(TO_CLIENT, 1.005, P.Frame(P.MsgType.ERROR, 6, P.pack_error(18, 9))),
        Undecodable(TO_CLIENT, 1.006, "BAD_CRC"),
        Message(TO_CLIENT, 1.007, P.Frame(P.MsgType.POSE, 99, body)),  # answers nothing seen
    ]
    for ev in seen:
        feed.handle(ev)
    f = feed.snapshot()
    assert f["requests"] == {"INFER": 1, "CALIBRATE": 1, "model update": 1}
    assert f["replies"] == {"POSE": 2, "ERROR": 1}
    assert f["answered"] == 1 and f["device_errors"] == 1 and f["unmatched"] == 1
    assert f["undecodable"] == [{}, {"BAD_CRC": 1}]
    assert abs(f["latency_ms_p50"] - 4.0) < 1e-6
    lp = feed.slot.take()
    assert lp is not None and np.array_equal(lp.inputs, q) and np.array_equal(lp.pose, pose) and lp.index is None


def _tcp_device():
    """A listening socket standing in for a device's TCP UART (the tap connects to it)."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    return srv, f"socket://127.0.0.1:{srv.getsockname()[1]}"


def _read_exactly(fd: int, n: int, timeout: float = 10.0) -> bytes:
    import os
    import select

    out = b""
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        if select.select([fd], [], [], 0.2)[0]:
            out += os.read(fd, 65536)
    return out


def _drain(t, done, copies: list[bytes] | None = None, timeout: float = 10.0) -> None:
    """Read the tap's copies (into ``copies`` by direction) until ``done()`` or the timeout."""
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        for d, _, data, gap in t.read(0.2):
            assert not gap
            if copies is not None:
                copies[d] += data


def test_tap_forwards_every_byte_both_ways_unchanged_and_copies_them():
    import os
    import termios
    import tty

    from sparsepose.host.view import tap as T

    srv, url = _tcp_device()
    t = T.Tap(T.parse_target(url), None)
    dev, _ = srv.accept()
    client = os.open(t.client_url, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(client, termios.TCSANOW)
    t.start()
    try:
        rng = np.random.default_rng(7)
        up = rng.integers(0, 256, 50_000, dtype=np.uint8).tobytes()  # every byte value, 0x00 and CR included
        down = rng.integers(0, 256, 50_000, dtype=np.uint8).tobytes()
        for k in range(0, len(up), 997):
            os.write(client, up[k : k + 997])
            dev.sendall(down[k : k + 997])
        got_dev = _read_exactly(dev.fileno(), len(up))
        got_client = _read_exactly(client, len(down))
        assert got_dev == up and got_client == down
        copies = [b"", b""]  # what the forwarding process sent the view, in order
        _drain(t, lambda: (len(copies[0]), len(copies[1])) == (len(up), len(down)), copies)
        assert copies == [up, down] and t.stats.bytes == [len(up), len(down)]
        assert t.stats.chunks_dropped == 0 and len(t.stats.forward_s) > 0
        dev.close()  # the device goes away: the forwarding process ends and says so
        _drain(t, lambda: not t.reading)
        assert not t.reading and "device went away" in (t.error or "")
    finally:
        t.close()
        os.close(client)
        srv.close()
    assert t.pid == 0 and not t.is_alive()  # the forwarding process is reaped


def test_tap_tcp_endpoint_takes_one_client_and_refuses_a_busy_port():
    import socket

    from sparsepose.host.view import tap as T

    srv, url = _tcp_device()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(SparseposeError, match=f"port {port} on 127.0.0.1 is already in use"):
            T.Tap(T.parse_target(url), f"socket://127.0.0.1:{port}")
    srv.settimeout(0.5)
    with pytest.raises(TimeoutError):
        srv.accept()  # the endpoint is checked first: the refused tap never touched the device
    srv.settimeout(None)
    t = T.Tap(T.parse_target(url), "socket://127.0.0.1:0")
    dev, _ = srv.accept()
    t.start()
    try:
        host, port = t.client_url[len("socket://") :].split(":")
        first = socket.create_connection((host, int(port)))
        second = socket.create_connection((host, int(port)))
        first.sendall(b"\x00hello\x00")
        assert _read_exactly(dev.fileno(), 7) == b"\x00hello\x00"
        second.settimeout(5)
        assert second.recv(10) == b""  # closed at once: the link is one-to-one
        _drain(t, lambda: t.stats.refused == 1)
        assert t.stats.refused == 1 and t.stats.client.startswith("client connected")
        first.close()
        _drain(t, lambda: "disconnected" in t.stats.client)
        second.close()
    finally:
        t.close()
        dev.close()
        srv.close()


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("inproc:///m.spz", "needs a serial port path"),
        ("can://socketcan/can0", "a CAN interface, not a serial line"),
        ("rfc2217://host:1", "needs a serial port path"),
        ("", "--live needs --device URL"),
    ],
)
def test_tap_refuses_links_it_cannot_tap(url, why):
    from sparsepose.host.view import tap as T

    with pytest.raises(SparseposeError, match=why):
        T.parse_target(url)


def test_tap_target_of_slcan_gives_the_client_an_slcan_url():
    from sparsepose.host.view import tap as T

    target = T.parse_target("can://slcan/socket://127.0.0.1:5000")
    assert (target.kind, target.where, target.framing) == ("tcp", "127.0.0.1:5000", "slcan")
    assert target.client_url("/dev/pts/9") == "can://slcan//dev/pts/9"
    with pytest.raises(SparseposeError, match="no device at /dev/nonexistent-tty"):
        T.Tap(T.parse_target("/dev/nonexistent-tty"), None)
