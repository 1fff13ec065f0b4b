"""Device commands leave the device as they found it (issue 16).

A stream ended by Ctrl-C, SIGTERM, an error or a killed client must not make the next ``verify``
report a model mismatch: ``run_stream`` stops the stream on every way out (bounded in time), and
``verify`` stops a stream left running (saying so) or names a busy device, and reports error
replies as the cause. On the in-process device (the real dispatcher, ``inproc://``) and on the host
device process over TCP (``sparsepose stream`` / ``verify`` as real processes).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from sparsepose.core.errors import SparseposeError
from sparsepose.host import emulator
from sparsepose.host import protocol as P
from sparsepose.host.client import DeviceClient, Terminated
from sparsepose.host.stream import run_stream
from sparsepose.host.transports.inproc import InprocDevice, InprocTransport

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (shutil.which("make") and shutil.which("gcc")), reason="needs make and gcc"),
]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict:
    import link_fixtures as testing

    from sparsepose.core.modelfile import load_model

    root = testing.shared_folder(tmp_path_factory)
    model = testing.tiny_model(root, "mlp")
    return {
        "root": root,
        "model": model,
        "data": testing.tiny_dataset(root),
        "lib": testing.inproc_library(model, root),
        "loaded": load_model(model),
    }


@pytest.fixture()
def device(tiny: dict) -> InprocDevice:
    return InprocDevice(tiny["lib"])


def _client(device: InprocDevice, tiny: dict, transport: type[InprocTransport] = InprocTransport) -> DeviceClient:
    return DeviceClient(transport(device, url=f"inproc://{tiny['model']}"), timeout=1.0, retries=2)


def _identity(frames: int, sensors: int) -> np.ndarray:
    q = np.zeros((frames, sensors, 4), np.int16)
    q[..., 0] = 16384
    return q


def _verify(client: DeviceClient, tiny: dict, frames: int = 12) -> dict:
    from sparsepose.host import verify as V

    return V.verify(client, tiny["loaded"], V.load_check_frames(tiny["loaded"], str(tiny["data"]), frames), pings=2)


def _is_idle(client: DeviceClient) -> bool:
    notes: list[str] = []
    return client.ensure_idle(note=notes.append) is None and not notes


# ------------------------------------------------------------------------------ in-process device
@pytest.mark.parametrize("signum, raised", [(signal.SIGINT, KeyboardInterrupt), (signal.SIGTERM, Terminated)])
def test_signal_during_stream_leaves_the_device_idle(
    device: InprocDevice, tiny: dict, signum: int, raised: type
) -> None:
    client = _client(device, tiny)
    before = signal.getsignal(signal.SIGTERM)
    seen: list[int] = []

    def hook(index: int, pose: np.ndarray, rtt: float, res: object) -> None:
        seen.append(index)
        if len(seen) == 3:
            os.kill(os.getpid(), signum)  # a real signal, delivered to this (main) thread

    t0 = time.monotonic()
    with pytest.raises(raised):
        run_stream(client, _identity(400, 5), 100.0, on_pose=hook)
    assert time.monotonic() - t0 < 3.0 and 3 <= len(seen) < 400
    assert signal.getsignal(signal.SIGTERM) is before  # the SIGTERM handler is put back
    assert _is_idle(client)  # stopped by run_stream: nothing left for ensure_idle to stop
    out = _verify(_client(device, tiny), tiny)
    assert out["passed"] and out["bit_exact"] and out["device_errors"] == 0, out["failures"]


def test_an_error_during_stream_leaves_the_device_idle(device: InprocDevice, tiny: dict) -> None:
    client = _client(device, tiny)

    def hook(index: int, pose: np.ndarray, rtt: float, res: object) -> None:
        raise RuntimeError("view crashed")

    with pytest.raises(RuntimeError, match="view crashed"):
        run_stream(client, _identity(50, 5), 100.0, on_pose=hook)
    assert _is_idle(client)


def test_stopping_on_a_dead_link_is_bounded(device: InprocDevice, tiny: dict) -> None:
    class DeadAfterStart(InprocTransport):
        """The link goes silent after the stream started: nothing reaches the device any more."""

        started = False

        def to_device(self, data: bytes) -> None:
            if not self.started:
                super().to_device(data)
            if P.cobs_decode(data.strip(b"\x00"))[1] == P.MsgType.STREAM_START:
                self.started = True

    client = _client(device, tiny, DeadAfterStart)

    def hook(index: int, pose: np.ndarray, rtt: float, res: object) -> None:
        raise AssertionError("a silent link answers nothing")

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 0.3)
    t0 = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            run_stream(client, _identity(400, 5), 50.0, on_pose=hook, reply_timeout=30.0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert time.monotonic() - t0 < 0.3 + 1.5  # two tries of 0.5 s for the STREAM_STOP, no more


def test_verify_stops_a_stream_left_running_and_says_so(
    device: InprocDevice, tiny: dict, capsys: pytest.CaptureFixture[str]
) -> None:
    killed = _client(device, tiny)  # a client that started a stream and was killed: it never stops it
    killed.stream_start(60)
    killed.close()
    out = _verify(_client(device, tiny), tiny)
    assert out["passed"] and out["bit_exact"] and out["mismatched_frames"] == 0, out["failures"]
    assert out["link"]["device_errors"] == 0  # the state probe is not a device error
    err = capsys.readouterr().err
    assert "was streaming" in err and "stopped that stream first" in err
    assert _is_idle(_client(device, tiny))


class StreamStartedByAnother(InprocTransport):
    """Before the 4th INFER, a second client on the same line starts a stream (a real STREAM_START)."""

    infers = 0

    def send(self, raw: bytes) -> None:
        if raw[1] == P.MsgType.INFER:
            self.infers += 1
            if self.infers == 4:
                super().send(P.build_raw(P.MsgType.STREAM_START, 0x7777, P.pack_stream_start(30)))
        super().send(raw)


def test_verify_names_a_device_that_became_busy_not_a_mismatch(device: InprocDevice, tiny: dict) -> None:
    client = _client(device, tiny, StreamStartedByAnother)
    with pytest.raises(SparseposeError, match="busy streaming") as info:
        _verify(client, tiny)
    assert "differ from the golden" not in str(info.value) and "ERROR BUSY" in str(info.value)


class OneBadInput(InprocTransport):
    """The 2nd INFER arrives with an all-zero quaternion (valid frame, CRC right): ERROR BAD_INPUT."""

    infers = 0

    def send(self, raw: bytes) -> None:
        f = P.parse_raw(raw)
        if f.type == P.MsgType.INFER:
            self.infers += 1
            if self.infers == 2:
                raw = P.build_raw(f.type, f.seq, bytes(len(f.payload)))
        super().send(raw)


def test_verify_reports_error_replies_as_the_cause(device: InprocDevice, tiny: dict) -> None:
    out = _verify(_client(device, tiny, OneBadInput), tiny)
    assert not out["passed"] and out["device_errors"] == 1
    assert out["mismatched_frames"] == 0 and out["bit_exact"]  # the answered frames all match
    assert not any("differ from the golden" in f for f in out["failures"])
    assert any(
        "1 of 12 INFER requests got an ERROR reply (BAD_INPUT x1; first: frame 1" in f for f in out["failures"]
    ), out["failures"]


# ------------------------------------------------------------------------------ host device process
@pytest.fixture(scope="module")
def host_binary(tiny: dict) -> Path:
    import link_fixtures as testing

    return testing.built_device(tiny["model"], "host", tiny["root"])


@pytest.fixture()
def tcp_url(host_binary: Path) -> Iterator[str]:
    with emulator.start_device(host_binary, "host", "serial", tcp=True) as dev:
        yield dev.url


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sparsepose.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def _stream_then(url: str, tiny: dict, tmp: Path, signum: int) -> tuple[int, str]:
    """Start `sparsepose stream` (8 s of frames), send ``signum`` once it streams; its status and stderr."""
    err = tmp / "stream.err"
    with open(err, "w") as fh:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sparsepose.cli",
                "stream",
                url,
                "--data",
                str(tiny["data"]),
                "--rate",
                "20",
                "--timeout",
                "2",
            ],
            stdout=subprocess.DEVNULL,
            stderr=fh,
        )
    try:
        deadline = time.monotonic() + 60
        while "frame " not in err.read_text() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        assert proc.poll() is None, err.read_text()
        t0 = time.monotonic()
        proc.send_signal(signum)
        rc = proc.wait(timeout=10)
        assert time.monotonic() - t0 < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return rc, err.read_text()


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_cli_stream_signal_then_verify_passes(
    tcp_url: str, tiny: dict, tmp_path: Path, signum: int, status: int
) -> None:
    rc, err = _stream_then(tcp_url, tiny, tmp_path, signum)
    assert rc == status and "Traceback" not in err, err
    res = _cli("verify", tcp_url, "--model", str(tiny["model"]), "--data", str(tiny["data"]), "--frames", "20")
    assert res.returncode == 0 and res.stdout.startswith("PASSED"), res.stdout + res.stderr
    assert "was streaming" not in res.stderr  # the stream had been stopped by `stream` itself


def test_cli_stream_killed_then_verify_stops_the_stream_and_passes(tcp_url: str, tiny: dict, tmp_path: Path) -> None:
    rc, _ = _stream_then(tcp_url, tiny, tmp_path, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    res = _cli("verify", tcp_url, "--model", str(tiny["model"]), "--data", str(tiny["data"]), "--frames", "20")
    assert res.returncode == 0 and res.stdout.startswith("PASSED"), res.stdout + res.stderr
    assert "was streaming" in res.stderr and "stopped that stream first" in res.stderr
