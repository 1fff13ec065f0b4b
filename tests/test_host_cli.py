"""The device-link commands as a user runs them (subprocesses of ``python -m sparsepose.cli``) against
the real host build: ``stream ... --out`` (and its refusal to overwrite), ``device start`` (URL on
stdout, clean stop on Ctrl-C/SIGTERM, no orphans) and ``device info --json``."""

from __future__ import annotations

import json
import os
import selectors
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sparsepose.host import emulator
from sparsepose.host.client import DeviceClient
from sparsepose.host.transports import open_transport

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

CLI = [sys.executable, "-m", "sparsepose.cli"]
INFO_KEYS = {
    "protocol_version",
    "max_payload",
    "firmware_version",
    "build_target",
    "model_hash",
    "kind",
    "q_frac_bits",
    "pelvis_inclination",
    "cycle_unit",
    "cpu_hz",
    "sensor_config",
    "sensor_segments",
    "halves",
    "slots",  # the slot table (docs/hub.md), null on a device without model updates
}
HALF_KEYS = {"n_features", "n_outputs", "k", "n_prototypes", "dims"}


@pytest.fixture(scope="module")
def shared(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The session's tiny NNS, toy dataset and host build (shared with test_link_integration)."""
    if shutil.which("make") is None or shutil.which("gcc") is None:
        pytest.skip("make/gcc not installed")
    import link_fixtures as testing

    root = testing.shared_folder(tmp_path_factory)
    model = testing.tiny_model(root, "nns")
    return {
        "root": root,
        "model": model,
        "data": testing.tiny_dataset(root),
        "binary": testing.built_device(model, "host", root),
    }


def run_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


# ------------------------------------------------------------------------------------------ stream
def test_stream_to_file_end_to_end_and_no_overwrite(shared: dict, tmp_path: Path) -> None:
    from sparsepose.codegen import golden
    from sparsepose.core.dataset import load
    from sparsepose.core.modelfile import load_model
    from sparsepose.core.quaternion import relative

    out = tmp_path / "poses.npz"
    frames, trial = 30, 1
    with emulator.start_device(shared["binary"], "host", "serial") as dev:
        args = [
            dev.url,
            "--data",
            str(shared["data"]),
            "--trial",
            str(trial),
            "--rate",
            "200",
            "--frames",
            str(frames),
            "--out",
            str(out),
        ]
        res = run_cli("stream", *args, "--json")
        assert res.returncode == 0, res.stderr
        report = json.loads(res.stdout)
        assert report["sent"] == report["answered"] == frames and report["lost"] == 0
        assert report["device_stats"]["received"] == frames and report["device_stats"]["dropped"] == 0
        assert report["device_stats"]["last_index"] == frames - 1 and report["device_errors"] == 0

        # the poses written are exactly the device's, i.e. the golden integer model's for that trial
        ds = load(shared["data"])
        tr = ds.trials[trial]
        world = np.asarray(ds.quat[tr.start : tr.start + frames], dtype=np.float64)
        im = golden.integer_model(load_model(shared["model"]))
        q = golden.infer(im, golden.sensors_from_world(im, world)).astype(np.float64) / 16384.0
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        with np.load(out) as saved:
            poses, reference = saved["poses"], saved["reference"]
        assert poses.shape == (frames, 23, 4) and poses.dtype == np.float32 and np.isfinite(poses).all()
        np.testing.assert_allclose(poses, q, atol=1e-6)
        np.testing.assert_allclose(reference, relative(world[:, :1], world), atol=1e-6)
        assert report["mean_angle_deg"] < 30.0  # the running error display compares with the recording

        # an existing output is never replaced without --force, and nothing is streamed
        before = out.read_bytes()
        res = run_cli("stream", *args)
        assert res.returncode == 2 and res.stderr.startswith("error: ") and "--force" in res.stderr
        assert str(out) in res.stderr and "Traceback" not in res.stderr and out.read_bytes() == before
        res = run_cli("stream", *args[:-4], "--frames", "5", "--out", str(out), "--force")
        assert res.returncode == 0, res.stderr
        assert "sent 5, answered 5, late" in res.stdout
        with np.load(out) as saved:
            assert saved["poses"].shape == (5, 23, 4)
    assert not list(tmp_path.glob(".poses.npz.*"))  # no temporary left behind


def test_stream_refuses_a_bad_trial(shared: dict, tmp_path: Path) -> None:
    with emulator.start_device(shared["binary"], "host", "serial") as dev:
        res = run_cli(
            "stream", dev.url, "--data", str(shared["data"]), "--trial", "99", "--out", str(tmp_path / "p.npz")
        )
    assert res.returncode == 2 and "error: --trial 99" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "p.npz").exists()


# ------------------------------------------------------------------------------------------ device start
def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(x) for x in path.read_text().split()] if path.exists() else []


def _gone(pid: int, within: float) -> bool:
    """True when the process has exited (no /proc entry, or only a zombie left to a reaper)."""
    deadline = time.monotonic() + within
    while True:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline, buf = time.monotonic() + timeout, b""
    while b"\n" not in buf and time.monotonic() < deadline:
        if sel.select(timeout=0.1):
            chunk = os.read(proc.stdout.fileno(), 4096)
            if not chunk:
                break
            buf += chunk
    return buf.decode().split("\n", 1)[0].strip()


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm", "sigkill"])
def test_device_start_prints_url_and_stops_cleanly(shared: dict, how: str) -> None:
    from sparsepose.core.modelfile import load_model

    # its own session, like a shell job: Ctrl-C in a terminal signals the foreground process group
    proc = subprocess.Popen(
        [*CLI, "device", "start", "--model", str(shared["model"]), "--build-dir", str(shared["root"] / "build")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        url = _read_line(proc, 60)
        assert url.startswith("/dev/"), (url, proc.poll())
        kids = _children(proc.pid)
        assert len(kids) == 1 and "device" in Path(f"/proc/{kids[0]}/cmdline").read_text()
        client = DeviceClient(open_transport(url), timeout=2.0)
        assert client.hello().model_hash == load_model(shared["model"]).content_hash
        client.close()
        if how == "ctrl-c":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            os.kill(proc.pid, signal.SIGTERM if how == "sigterm" else signal.SIGKILL)
        code = proc.wait(timeout=10)
        err = proc.stderr.read().decode() if proc.stderr else ""
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if how == "sigkill":  # no chance to clean up: the device notices its starter is gone and exits
        assert code == -signal.SIGKILL
    else:
        assert code in (0, 130), err
        assert "Traceback" not in err and "device stopped" in err
    assert _gone(kids[0], within=3.0), f"device process {kids[0]} outlived `sparsepose device start`"


def test_device_start_needs_a_model_first(tmp_path: Path) -> None:
    res = run_cli("device", "start", "--build-dir", str(tmp_path))
    assert res.returncode == 2 and "error: no device built yet for host; pass --model" in res.stderr


# ------------------------------------------------------------------------------------------ device info
def test_device_info_json_and_text(shared: dict) -> None:
    from sparsepose.core.modelfile import load_model

    model = load_model(shared["model"])
    with emulator.start_device(shared["binary"], "host", "serial") as dev:
        res = run_cli("device", "info", dev.url, "--json")
        text = run_cli("device", "info", dev.url)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert set(info) == INFO_KEYS
    assert info["model_hash"] == model.content_hash and info["kind"] == "nns"
    assert info["sensor_segments"] == list(model.config.segments) and info["sensor_config"] == "D"
    assert info["protocol_version"] == 1 and info["q_frac_bits"] == 14 and info["build_target"] == "host"
    assert info["cycle_unit"] == "us" and info["max_payload"] == 512
    assert set(info["halves"]) == {"upper", "lower"}
    for name, half in info["halves"].items():
        assert set(half) == HALF_KEYS
        hm = model.halves[name]
        assert half["n_outputs"] == len(hm.layout.outputs)
        if hm.layout.outputs:
            assert (half["n_prototypes"], half["k"]) == (len(hm.prototype_inputs), hm.k)
    assert text.returncode == 0 and model.content_hash in text.stdout and "nns" in text.stdout


def test_device_info_without_url_is_a_clear_error() -> None:
    res = run_cli("device", "info")
    assert res.returncode == 2 and res.stderr.startswith("error: no device URL given")
