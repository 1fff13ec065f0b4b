"""End to end over the real firmware binaries: verify over a pty, over SLCAN + ISO-TP, and the
Cortex-M4 build under qemu over TCP; plus the device's handling of faults and streams, on the
in-process device (the same device code as a library, inproc://) where no process or port is
needed. Each test is bounded in time; the toolchains are skipped cleanly when missing (CI installs
them)."""

from __future__ import annotations

import json
import shutil
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from sparsepose.core.errors import SparseposeError
from sparsepose.host import emulator
from sparsepose.host import protocol as P
from sparsepose.host.client import DeviceClient, DeviceRejected
from sparsepose.host.transports import open_transport

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow


def _need(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"missing {', '.join(missing)}")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The session's tiny MLP (16-8, configuration D) and toy dataset (shared with test_host_*)."""
    import link_fixtures as testing

    root = testing.shared_folder(tmp_path_factory)
    return {"root": root, "model": testing.tiny_model(root, "mlp"), "data": testing.tiny_dataset(root)}


@pytest.fixture(scope="module")
def host_binary(tiny: dict) -> Path:
    _need("make", "gcc")
    import link_fixtures as testing

    return testing.built_device(tiny["model"], "host", tiny["root"])


def _verify_cli(url_args: list[str], tiny: dict, tmp: Path, frames: int = 40, model: Path | None = None) -> dict:
    import subprocess
    import sys

    junit = tmp / "verify.xml"
    cmd = [
        sys.executable,
        "-m",
        "sparsepose.cli",
        "verify",
        *url_args,
        "--model",
        str(model or tiny["model"]),
        "--data",
        str(tiny["data"]),
        "--frames",
        str(frames),
        "--json",
        "--junit",
        str(junit),
        "--timeout",
        "3",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr + res.stdout
    out = json.loads(res.stdout)
    assert junit.read_text().count("<testcase") == 4
    return out


def _check(out: dict, frames: int) -> None:
    assert out["passed"] and out["bit_exact"] and out["frames"] == frames
    assert out["max_quat_angle_deg"] < 5.0 and out["mean_quat_angle_deg"] <= out["max_quat_angle_deg"]
    assert out["timeouts"] == 0 and out["crc_errors"] == 0
    assert out["latency_ms"]["p50"] > 0 and out["latency_ms"]["p99"] >= out["latency_ms"]["p50"]
    for key in ("joint_position_delta_cm", "device_cycles", "throughput_hz", "device"):
        assert key in out


def test_verify_host_over_pty(tiny: dict, host_binary: Path, tmp_path: Path) -> None:
    with emulator.start_device(host_binary, "host", "serial") as dev:
        assert dev.url.startswith("/dev/")
        _check(_verify_cli([dev.url], tiny, tmp_path), 40)


def test_verify_host_over_slcan_isotp(tiny: dict, host_binary: Path, tmp_path: Path) -> None:
    with emulator.start_device(host_binary, "host", "can", tcp=True) as dev:
        chan = dev.serial_url
        out = _verify_cli(["--can-interface", "slcan", "--can-channel", chan], tiny, tmp_path, frames=20)
        _check(out, 20)
        assert out["device"]["build_target"] == "host"


def test_verify_cortex_m4_under_qemu(tiny: dict, tmp_path: Path) -> None:
    _need("make", "arm-none-eabi-gcc", "qemu-system-arm")
    import link_fixtures as testing

    elf = testing.built_device(tiny["model"], "mps2-an386", tiny["root"])
    with emulator.start_device(elf, "mps2-an386", "serial") as dev:
        out = _verify_cli([dev.url], tiny, tmp_path, frames=30)
        _check(out, 30)
        assert out["device"]["build_target"] == "mps2-an386" and out["device_cycles"]["unit"] == "cycles"


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (/proc/PID/stat fields 14 and 15)."""
    import os

    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _qemu_boards() -> list[str]:
    from sparsepose.codegen import build

    return [b for b in build.emulated_boards() if b != "host"]


@pytest.mark.parametrize("board", _qemu_boards())
def test_idle_board_sleeps_until_input(tiny: dict, board: str) -> None:
    """Every emulated board waits for input in WFI (sp_port_wait_input), not in a busy poll: idle
    for 2 s between requests, qemu uses a few % of a CPU (a polling guest takes all the CPU it
    gets: measured 33-35 % on a 2-core machine at load average 16, ~100 % when quiet), and the
    board still answers at once."""
    _need("make", "arm-none-eabi-gcc", "qemu-system-arm")
    if not Path("/proc/self/stat").exists():
        pytest.skip("needs Linux /proc for the CPU time")
    import link_fixtures as testing

    elf = testing.built_device(tiny["model"], board, tiny["root"])
    with emulator.start_device(elf, board, "serial", tcp=True, timeout=20) as dev:
        client = DeviceClient(open_transport(dev.url), timeout=3.0)
        try:
            client.hello()
            cpu0, t0 = _cpu_seconds(dev.process.pid), time.monotonic()
            time.sleep(2.0)
            share = (_cpu_seconds(dev.process.pid) - cpu0) / (time.monotonic() - t0)
            assert share < 0.1, f"{board}: qemu used {share:.0%} of a CPU while the device was idle"
            assert client.ping(b"awake") < 1.0
        finally:
            client.close()


@pytest.fixture(scope="module")
def nns(tiny: dict) -> dict:
    """A small NNS (64 prototypes per half, k = 8) and its host build (shared with test_host_*)."""
    _need("make", "gcc")
    import link_fixtures as testing

    model = testing.tiny_model(tiny["root"], "nns")
    return {"model": model, "binary": testing.built_device(model, "host", tiny["root"])}


def test_verify_nns_over_pty(tiny: dict, nns: dict, tmp_path: Path) -> None:
    with emulator.start_device(nns["binary"], "host", "serial") as dev:
        out = _verify_cli([dev.url], tiny, tmp_path, frames=40, model=nns["model"])
    _check(out, 40)
    assert out["mismatched_frames"] == 0 and out["device"]["kind"] == "nns"
    assert "held-out subjects toy2" in out["source"]
    for half in out["device"]["halves"].values():  # the NNS shape travels in INFO
        assert (half["n_prototypes"], half["k"], half["dims"]) in ((64, 8, []), (0, 0, []))
    assert any(h["n_prototypes"] == 64 for h in out["device"]["halves"].values())


def test_can_id_overrides(tiny: dict, host_binary: Path, tmp_path: Path) -> None:
    """A device on non-default ISO-TP ids: matching host ids pass verify; the defaults time out, clearly."""
    import subprocess
    import sys

    with emulator.start_device(host_binary, "host", "can", tcp=True, can_rx_id=0x321, can_tx_id=0x329) as dev:
        chan = ["--can-interface", "slcan", "--can-channel", dev.serial_url]
        out = _verify_cli([*chan, "--can-tx-id", "0x321", "--can-rx-id", "0x329"], tiny, tmp_path, frames=10)
        _check(out, 10)
        t0 = time.monotonic()
        res = subprocess.run(
            [sys.executable, "-m", "sparsepose.cli", "device", "info", *chan, "--timeout", "0.3", "--retries", "1"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        elapsed = time.monotonic() - t0
        assert dev.alive()
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert "error: no valid INFO reply" in res.stderr and "2 tries of 0.3 s" in res.stderr
    assert "sends on 0x6A0 and listens on 0x6A8" in res.stderr  # names the ids to check
    assert elapsed < 6.0  # 2 x 0.3 s of waiting + interpreter start-up and CAN set-up


def test_device_refuses_bad_can_ids(host_binary: Path) -> None:
    with pytest.raises(SparseposeError, match="must differ"):
        emulator.start_device(host_binary, "host", "can", can_rx_id=0x6A8)
    with pytest.raises(SparseposeError, match="not an 11-bit"):
        emulator.start_device(host_binary, "host", "can", can_tx_id=0x800)


def test_verify_refuses_another_model(tiny: dict, host_binary: Path, tmp_path: Path) -> None:
    from sparsepose.core.modelfile import load_model, save_model

    other = load_model(tiny["model"])
    other.halves["upper"].layers[0].bias[0] += 0.5
    from sparsepose.core.modelfile import content_hash

    other.content_hash = content_hash(other)
    path = save_model(other, tmp_path / "other.spz")
    from sparsepose.host.verify import load_check_frames, verify

    with emulator.start_device(host_binary, "host", "serial") as dev:
        client = DeviceClient(open_transport(dev.url), timeout=2)
        with pytest.raises(SparseposeError, match="another model.*model hash"):
            verify(client, load_model(path), load_check_frames(load_model(path), None, 5))
        client.close()


# ------------------------------------------------------------------------------------------ faults


@pytest.fixture()
def device(tiny: dict):
    """A client on a fresh in-process device (the real device code, no process; inproc://)."""
    _need("make", "gcc")
    import link_fixtures as testing

    from sparsepose.host.transports.inproc import InprocDevice, InprocTransport

    lib = testing.inproc_library(tiny["model"], tiny["root"])
    client = DeviceClient(InprocTransport(InprocDevice(lib), url=f"inproc://{tiny['model']}"), timeout=1.0, retries=2)
    yield None, client
    client.close()


@pytest.fixture()
def tcp_device(host_binary: Path):
    with emulator.start_device(host_binary, "host", "serial", tcp=True) as dev:
        client = DeviceClient(open_transport(dev.url), timeout=1.0, retries=2)
        yield dev, client
        client.close()


def _identity(n: int) -> np.ndarray:
    q = np.zeros((n, 4), np.int16)
    q[:, 0] = 16384
    return q


def _exchange(client: DeviceClient, wire: bytes, timeout: float = 1.0) -> list:
    client.transport.send_bytes(wire)
    out, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        out += client.transport.recv(0.1)
        if out:
            time.sleep(0.05)
            out += client.transport.recv(0.05)
            break
    return out


def _error_codes(items: list) -> list[tuple[int, int]]:
    return [
        (P.unpack_error(f.payload).code, f.seq) for f in items if isinstance(f, P.Frame) and f.type == P.MsgType.ERROR
    ]


def test_faults_are_answered_and_counted(device) -> None:
    _, c = device
    info = c.hello()
    good = c.infer(_identity(info.n_sensors)).pose
    # garbage, a truncated frame, a flipped bit, a wrong length, an unknown type, a wrong version
    assert _error_codes(_exchange(c, b"\x00garbage\xff\x00")) == [(P.ErrorCode.BAD_FRAME, 0xFFFF)]
    raw = P.build_raw(P.MsgType.PING, 77, b"hello")
    assert _error_codes(_exchange(c, b"\x00" + P.cobs_encode(raw)[:-3] + b"\x00"))[0][1] == 0xFFFF
    flipped = bytearray(raw)
    flipped[7] ^= 0x10
    got = _error_codes(_exchange(c, b"\x00" + P.cobs_encode(bytes(flipped)) + b"\x00"))
    assert got == [(P.ErrorCode.BAD_CRC, 0xFFFF)]
    body = struct.pack("<BBHH", 1, P.MsgType.PING, 78, 9) + b"abc"
    bad_len = body + struct.pack("<H", P.crc16(body))
    assert _error_codes(_exchange(c, P.cobs_encode(bad_len) + b"\x00")) == [(P.ErrorCode.BAD_LENGTH, 78)]
    assert _error_codes(_exchange(c, P.encode_frame(0x42, 79))) == [(P.ErrorCode.UNKNOWN_TYPE, 79)]
    got = _error_codes(_exchange(c, P.encode_frame(P.MsgType.PING, 80, version=2)))
    assert got == [(P.ErrorCode.WRONG_VERSION, 80)]
    got = _error_codes(_exchange(c, P.encode_frame(P.MsgType.INFER, 81, b"\x00" * 8)))
    assert got == [(P.ErrorCode.BAD_LENGTH, 81)]
    assert _error_codes(_exchange(c, b"\x01" * 2000 + b"\x00")) == [(P.ErrorCode.OVERRUN, 0xFFFF)]
    # bad input values: a NaN-like sentinel
    bad = _identity(info.n_sensors)
    bad[1, 2] = -32768
    with pytest.raises(DeviceRejected, match="BAD_INPUT") as exc:
        c.infer(bad)
    assert exc.value.error.detail == -1
    # the device keeps serving, identically
    assert np.array_equal(c.infer(_identity(info.n_sensors)).pose, good)
    stats = c.stats()
    assert stats["crc_errors"] >= 1 and stats["bad_length"] >= 2 and stats["unknown_type"] == 1
    assert stats["overruns"] == 1 and stats["wrong_version"] == 1 and stats["bad_input"] == 1


def test_host_retries_a_damaged_request(device) -> None:
    _, c = device
    c.hello()
    c.transport.send_bytes(b"\x05\x05\x05")  # a partial frame in front of the next request
    c.ping(b"abc")
    assert c.counters.timeouts == 0


def test_silent_device_times_out_bounded(host_binary: Path) -> None:
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    client = DeviceClient(open_transport(f"socket://127.0.0.1:{port}"), timeout=0.2, retries=1)
    t0 = time.monotonic()
    with pytest.raises(SparseposeError, match="no valid INFO reply.*2 tries"):
        client.hello()
    assert time.monotonic() - t0 < 2.0 and client.counters.timeouts == 2
    client.close()
    srv.close()


def test_reset_mid_stream_is_noticed_and_recovered(device) -> None:
    from sparsepose.host.stream import run_stream

    _, c = device
    info = c.hello()
    sensors = np.repeat(_identity(info.n_sensors)[None], 30, axis=0)
    c.stream_start(100)
    c.reset()  # the device forgets the stream
    with pytest.raises(DeviceRejected, match="NOT_STREAMING"):
        c.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(0, sensors[0]))
    res = run_stream(c, sensors, 100)
    assert res.answered == 30 and res.lost == 0 and res.device_stats["received"] == 30
    assert res.device_stats["dropped"] == 0


def test_stream_counts_dropped_frames(device) -> None:
    _, c = device
    info = c.hello()
    q = _identity(info.n_sensors)
    c.stream_start(60)
    for idx in (0, 1, 5, 3, 6):
        c.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(idx, q))
    with pytest.raises(DeviceRejected, match="BUSY"):
        c.infer(q)
    st = c.stream_stop()
    assert st == {"received": 5, "answered": 5, "dropped": 3, "out_of_order": 1, "bad_input": 0, "last_index": 6}


def test_link_closing_is_reported_and_device_keeps_serving(tcp_device) -> None:
    dev, c = tcp_device
    c.hello()
    c.transport.send_bytes(P.encode_frame(P.MsgType.PING, 5, b"x")[:4])  # half a frame, then hang up
    c.close()
    c2 = DeviceClient(open_transport(dev.url), timeout=1.0)
    assert c2.hello().model_hash
    c2.close()
    dev.stop()
    c3_transport = None
    with pytest.raises(SparseposeError):
        c3_transport = open_transport(dev.url, open_timeout=0.3)
        DeviceClient(c3_transport, timeout=0.3, retries=0).hello()
    if c3_transport is not None:
        c3_transport.close()


def test_oversized_isotp_message_is_rejected(tiny: dict, host_binary: Path) -> None:
    import can

    with emulator.start_device(host_binary, "host", "can", tcp=True) as dev:
        tr = open_transport(can_interface="slcan", can_channel=dev.serial_url)
        client = DeviceClient(tr, timeout=2.0)
        client.hello()
        tr.send_can(0x6A0, b"\x1f\xff" + b"\0" * 6)  # first frame announcing 4095 bytes
        deadline, frames = time.monotonic() + 2.0, []
        while time.monotonic() < deadline and not frames:
            frames = [f for f in tr.recv(0.2) if isinstance(f, P.Frame)]
        assert frames and frames[0].type == P.MsgType.ERROR
        assert P.unpack_error(frames[0].payload).code == P.ErrorCode.OVERRUN
        assert client.stats()["isotp_errors"] >= 1
        assert client.ping(b"still here") > 0  # keeps serving
        # raw streaming mode: one frame per sensor in, one per segment out
        info = client.info
        expected = client.infer(_identity(info.n_sensors)).pose
        client.stream_start(60, raw_can=True)
        for i in range(info.n_sensors):
            tr.send_can(0x100 + i, struct.pack("<4h", 16384, 0, 0, 0))
        got = {}
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and 0x140 not in got:
            m = tr.recv_can(0.2)
            if isinstance(m, can.Message):
                got[m.arbitration_id] = bytes(m.data)
        assert all(0x120 + s in got for s in range(23)) and 0x140 in got
        pose = np.array([struct.unpack("<4h", got[0x120 + s]) for s in range(23)])
        assert np.array_equal(pose, expected)
        st = client.stream_stop()
        assert st["received"] == 1 and st["answered"] == 1
        client.close()


def test_stream_over_slcan_raw_and_windowed_isotp(tiny: dict, host_binary: Path) -> None:
    """Both CAN streaming modes of ``run_stream`` give the device's INFER poses, frame by frame."""
    import link_fixtures as testing

    from sparsepose.codegen import golden
    from sparsepose.core.dataset import load
    from sparsepose.core.modelfile import load_model
    from sparsepose.host.stream import run_stream
    from sparsepose.host.transports.inproc import InprocDevice, InprocTransport

    im = golden.integer_model(load_model(tiny["model"]))
    world = np.asarray(load(tiny["data"]).quat[:24], dtype=np.float64)
    sensors = golden.sensors_from_world(im, world).astype(np.int16)
    expected = golden.infer(im, sensors).astype(np.float64) / 16384.0
    expected /= np.linalg.norm(expected, axis=-1, keepdims=True)
    with emulator.start_device(host_binary, "host", "can", tcp=True) as dev:
        client = DeviceClient(open_transport(dev.url), timeout=2.0)
        try:
            info = client.hello()
            for raw in (True, False):
                res = run_stream(client, sensors, 60, raw=raw, window=2)
                assert res.sent == res.answered == 24 and res.lost == 0 and res.device_errors == 0, res.to_json()
                np.testing.assert_allclose(res.poses, expected, atol=1e-6)
                assert res.device_stats["received"] == 24 and res.device_stats["dropped"] == 0
            assert info.n_sensors == sensors.shape[1]
        finally:
            client.close()
    c = DeviceClient(InprocTransport(InprocDevice(testing.inproc_library(tiny["model"], tiny["root"]))))
    with pytest.raises(SparseposeError, match="raw CAN streaming needs a CAN link"):
        run_stream(c, sensors[:1], 60, raw=True)
    c.close()
