"""Transports by URL scheme (host/transports/registry.py) and the in-process device (inproc://).

The in-process device is the real device code (firmware/src/protocol_device.c, sp_infer, a
codegen'd model) built by the firmware Makefile as firmware/app/inproc/libinproc.so; its answers are
checked against the golden integer model, and opened by URL, by codegen folder and from the CLI.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sparsepose.core.errors import SparseposeError
from sparsepose.host import protocol as P
from sparsepose.host.client import DeviceClient, DeviceRejected
from sparsepose.host.transports import BACKENDS, LinkClosed, open_transport, register
from sparsepose.host.transports.inproc import InprocDevice, InprocTransport
from sparsepose.host.transports.registry import backend, scheme_of
from sparsepose.host.transports.serial import SerialTransport

CLI = [sys.executable, "-m", "sparsepose.cli"]


@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The session's tiny MLP and toy data; URL opens build under its folder (SPARSEPOSE_BUILD_DIR)."""
    if shutil.which("make") is None or shutil.which("gcc") is None:
        pytest.skip("make/gcc not installed")
    import link_fixtures as testing

    root = testing.shared_folder(tmp_path_factory)
    model = testing.tiny_model(root, "mlp")
    return {
        "root": root,
        "model": model,
        "data": testing.tiny_dataset(root),
        "library": testing.inproc_library(model, root),
        "build": root / "build",
    }


@pytest.fixture()
def build_env(shared: dict, monkeypatch: pytest.MonkeyPatch) -> dict:
    monkeypatch.setenv("SPARSEPOSE_BUILD_DIR", str(shared["build"]))
    return shared


def identity(n: int) -> np.ndarray:
    q = np.zeros((n, 4), np.int16)
    q[:, 0] = 16384
    return q


# ------------------------------------------------------------------------------------------ registry
def test_scheme_of_urls_and_paths() -> None:
    assert scheme_of("/dev/ttyUSB0") == "serial" and scheme_of("COM3") == "serial"
    assert scheme_of("serial:///dev/pts/3") == "serial" and scheme_of("Socket://127.0.0.1:5") == "socket"
    assert scheme_of("can://slcan/socket://127.0.0.1:5") == "can" and scheme_of("inproc:///m.spz") == "inproc"
    for scheme in ("serial", "socket", "loop", "can", "inproc"):
        assert scheme in BACKENDS
    assert backend("socket") is SerialTransport and backend("inproc") is InprocTransport


def test_unknown_scheme_names_the_known_ones() -> None:
    with pytest.raises(SparseposeError, match=r"unknown link scheme bogus:// \(known: can://, inproc://.*socket://"):
        open_transport("bogus://somewhere")
    res = subprocess.run([*CLI, "device", "info", "bogus://somewhere"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr.startswith("error: unknown link scheme bogus://")
    assert "inproc://" in res.stderr and "Traceback" not in res.stderr


def test_url_and_can_flags_together_are_refused() -> None:
    with pytest.raises(SparseposeError, match="either a device URL"):
        open_transport("/dev/null", can_interface="slcan", can_channel="/dev/null")
    with pytest.raises(SparseposeError, match="both --can-interface and --can-channel"):
        open_transport(can_interface="slcan")


def test_a_registered_scheme_opens_its_backend(build_env: dict) -> None:
    with pytest.raises(ValueError, match="not a URL scheme"):
        register("no spaces", "x", "y")
    register("sptest", "sparsepose.host.transports.inproc", "InprocTransport")
    register("spbroken", "sparsepose.host.transports.base", "LinkOptions")
    try:
        tr = open_transport(f"sptest://{build_env['model']}")
        assert isinstance(tr, InprocTransport)
        assert DeviceClient(tr, timeout=1.0).ping(b"registered") > 0
        tr.close()
        with pytest.raises(SparseposeError, match="is not a Transport"):
            open_transport("spbroken://x")
    finally:
        del BACKENDS["sptest"], BACKENDS["spbroken"]


def test_serial_transport_does_not_import_python_can() -> None:
    code = (
        "import sys; from sparsepose.host.transports import open_transport; t = open_transport('loop://'); "
        "t.close(); print('can' in sys.modules)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stdout.strip() == "False", res.stderr


# ------------------------------------------------------------------------------------------ inproc
def test_inproc_answers_like_the_golden_model(build_env: dict) -> None:
    from sparsepose.codegen import golden
    from sparsepose.core.dataset import load
    from sparsepose.core.modelfile import load_model

    c = DeviceClient(open_transport(f"inproc://{build_env['model']}"), timeout=1.0)
    try:
        info = c.hello()
        model = load_model(build_env["model"])
        assert info.model_hash == model.content_hash and info.build_target == "host-inproc"
        assert info.cycle_unit == "us" and c.url == f"inproc://{build_env['model']}"
        im = golden.integer_model(model)
        world = np.asarray(load(build_env["data"]).quat[:25], dtype=np.float64)
        sensors = golden.sensors_from_world(im, world)
        expected = golden.infer(im, sensors)
        got = np.stack([c.infer(s).pose for s in sensors])
        assert np.array_equal(got, expected)
        assert c.stats()["inferences"] == 25 and c.counters.timeouts == 0
    finally:
        c.close()


def test_inproc_from_a_codegen_folder(build_env: dict) -> None:
    from sparsepose.core.modelfile import load_model

    model_dir = build_env["library"].parents[1] / "model"  # where library_for generated the model
    assert (model_dir / "sp_model.h").exists()
    c = DeviceClient(open_transport(f"inproc://{model_dir}?link=auto"), timeout=1.0)
    try:
        assert c.hello().model_hash == load_model(build_env["model"]).content_hash
    finally:
        c.close()


def test_inproc_devices_are_independent(shared: dict) -> None:
    a = DeviceClient(InprocTransport(InprocDevice(shared["library"])), timeout=1.0)
    b = DeviceClient(InprocTransport(InprocDevice(shared["library"])), timeout=1.0)
    n = a.hello().n_sensors
    a.stream_start(60)
    with pytest.raises(DeviceRejected, match="BUSY"):
        a.infer(identity(n))
    assert b.infer(identity(n)).pose.shape == (23, 4)  # b has no stream running
    assert b.stats()["inferences"] == 1 and a.stats()["inferences"] == 0
    a.stream_stop()
    a.close()
    with pytest.raises(LinkClosed):
        a.transport.send(P.build_raw(P.MsgType.PING, 1, b""))
    with pytest.raises(LinkClosed):
        a.transport.recv(0.01)
    b.close()


def test_inproc_silent_wait_is_bounded(shared: dict) -> None:
    """Nothing asked, nothing answered: recv waits out its timeout and returns empty."""
    import time

    tr = InprocTransport(InprocDevice(shared["library"]))
    t0 = time.monotonic()
    assert tr.recv(0.1) == []
    assert 0.09 <= time.monotonic() - t0 < 0.5
    assert tr.device.lost == 0
    tr.close()


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("inproc://", "needs a model"),
        ("inproc:///no/such/model.spz", "does not exist"),
        ("inproc://{root}", "has no sp_model.h"),
        ("inproc://{model}?speed=fast", "unknown option 'speed'"),
        ("inproc://{model}?link=can", "link='can'; use one of auto, serial"),
    ],
)
def test_inproc_bad_urls_are_clear_errors(build_env: dict, url: str, message: str) -> None:
    with pytest.raises(SparseposeError, match=message):
        open_transport(url.format(root=build_env["root"], model=build_env["model"]))


def test_verify_cli_over_inproc(shared: dict, tmp_path: Path) -> None:
    env = {**os.environ, "SPARSEPOSE_BUILD_DIR": str(shared["build"])}
    cmd = [
        *CLI,
        "verify",
        f"inproc://{shared['model']}",
        "--model",
        str(shared["model"]),
        "--data",
        str(shared["data"]),
        "--frames",
        "20",
        "--json",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["passed"] and out["bit_exact"] and out["frames"] == 20 and out["timeouts"] == 0
    assert out["device"]["build_target"] == "host-inproc" and out["url"] == f"inproc://{shared['model']}"


# ------------------------------------------------------------------------------------------ SLCAN
def test_fast_slcan_reads_whole_chunks_and_splits_lines() -> None:
    """FastSlcanBus over a real TCP line: lines split anywhere, or many in one segment, arrive intact."""
    import socket
    import threading
    import time

    import can

    from sparsepose.host.transports.slcan import FastSlcanBus

    srv = socket.create_server(("127.0.0.1", 0))
    lines = [f"t1{i:02X}8{bytes(range(i, i + 8)).hex().upper()}\r".encode() for i in range(29)]
    burst = b"".join(lines)
    got_commands = bytearray()
    done = threading.Event()

    def device() -> None:
        conn, _ = srv.accept()
        with conn:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            while b"O\r" not in got_commands:  # the bus opens the channel first
                got_commands.extend(conn.recv(64))
            conn.sendall(burst[:7])  # a line cut in the middle ...
            time.sleep(0.02)
            conn.sendall(burst[7:])  # ... then the rest of the 29 in one segment
            conn.sendall(b"\x07t7FF0\r")  # an error bell, then a frame without data
            # Read until the bus hangs up: closing with unread bytes (its "C\r") would send a reset,
            # and the bus's own close would then fail on a dead socket.
            conn.settimeout(5)
            while not done.is_set():
                chunk = conn.recv(64)
                if not chunk:
                    break
                got_commands.extend(chunk)

    t = threading.Thread(target=device, daemon=True)
    t.start()
    bus = FastSlcanBus(channel=f"socket://127.0.0.1:{srv.getsockname()[1]}", bitrate=500000, sleep_after_open=0)
    try:
        msgs = []
        deadline = time.monotonic() + 5
        while len(msgs) < 30 and time.monotonic() < deadline:
            m = bus.recv(0.5)
            if isinstance(m, can.Message):
                msgs.append(m)
        assert [m.arbitration_id for m in msgs] == [0x100 + i for i in range(29)] + [0x7FF]
        assert all(bytes(m.data) == bytes(range(i, i + 8)) for i, m in enumerate(msgs[:29]))
        assert msgs[29].dlc == 0 and bus.recv(0.05) is None  # nothing left, and the wait is bounded
        assert b"S6\r" in got_commands  # the bit rate went out through python-can's own writer
    finally:
        bus.shutdown()  # while the device still listens
        done.set()
        t.join(timeout=5)
        srv.close()


def test_fast_slcan_stamps_a_message_when_it_arrived_not_when_it_was_read() -> None:
    """On a socket:// channel under Linux a message's timestamp is the kernel's receive time of its
    line (SO_TIMESTAMPNS), so a reader that comes late still sees when the frame came."""
    import socket
    import sys
    import threading
    import time

    import can

    from sparsepose.host.transports.slcan import FastSlcanBus

    if sys.platform != "linux":
        pytest.skip("kernel receive stamps are read on Linux")
    srv = socket.create_server(("127.0.0.1", 0))
    go, done = threading.Event(), threading.Event()
    sent_at: list[float] = []

    def device() -> None:
        conn, _ = srv.accept()
        with conn:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            got = bytearray()
            while b"O\r" not in got:
                got.extend(conn.recv(64))
            go.wait(5)
            sent_at.append(time.time())
            conn.sendall(b"t1238" + bytes(8).hex().encode() + b"\r")
            done.wait(5)

    t = threading.Thread(target=device, daemon=True)
    t.start()
    bus = FastSlcanBus(channel=f"socket://127.0.0.1:{srv.getsockname()[1]}", bitrate=500000, sleep_after_open=0)
    try:
        time.sleep(0.1)  # Linux switches stamping on a moment after the request (net_enable_timestamp defers it)
        go.set()
        time.sleep(0.3)  # the frame waits in the socket, unread
        read_at = time.time()
        msg = bus.recv(2.0)
        assert isinstance(msg, can.Message) and msg.arbitration_id == 0x123
        assert sent_at and sent_at[0] - 0.005 <= msg.timestamp <= sent_at[0] + 0.1, (sent_at, msg.timestamp)
        assert msg.timestamp < read_at - 0.15  # python-can's own stamp would be the read time
    finally:
        bus.shutdown()  # before the peer hangs up: shutdown writes "C"
        done.set()
        t.join(timeout=5)
        srv.close()
