"""The stream output smoother on the device (STREAM_START flag bit 1): bit-exact with the golden
smoother on the in-process device (firmware/app/inproc: protocol_device.c with sp_smooth.c) for an
MLP, an ``mlp+nns`` and a motion model; INFER and unsmoothed streams unchanged; a restart, RESET and
a refused frame; ``verify --smooth`` and ``stream --smooth`` from the CLI. The qemu mps2-an386 run is
the same check on the Cortex-M4 build (slow).
"""

from __future__ import annotations

import json
from pathlib import Path

import link_fixtures as lf
import numpy as np
import pytest

from sparsepose.codegen import golden, golden_history, golden_smooth
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import load_model
from sparsepose.host import protocol as P
from sparsepose.host import verify as V
from sparsepose.host.client import DeviceClient, DeviceRejected


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return lf.shared_folder(tmp_path_factory)


@pytest.fixture(scope="module", params=["mlp", "mlp+nns", "nns-motion"])
def model_path(request, folder: Path) -> Path:
    return lf.tiny_model(folder, request.param)


@pytest.fixture(scope="module")
def im(model_path: Path):
    return golden.integer_model(load_model(model_path))


@pytest.fixture(scope="module")
def trial(model_path: Path, folder: Path):
    return V.load_check_frames(load_model(model_path), str(lf.tiny_dataset(folder)), 60)


@pytest.fixture(scope="module")
def client(model_path: Path, folder: Path):
    c = lf.inproc_client(model_path, folder)
    yield c
    c.close()


def stream(client: DeviceClient, frames: np.ndarray, rate: int, smooth: int) -> np.ndarray:
    client.stream_start(rate, smooth=smooth)
    got = [
        P.unpack_stream_pose(client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(i, q), retries=0).payload).pose
        for i, q in enumerate(frames)
    ]
    client.stream_stop()
    return np.asarray(got)


def test_verify_smooth_is_bit_exact(client, model_path: Path, trial) -> None:
    r = V.verify(client, load_model(model_path), trial, pings=1, smooth=True)
    assert r["passed"], r["failures"]
    st = r["stream"]
    assert st["smoothed"] and st["bit_exact"] and st["answered"] == 60
    assert "smoothed" in V.summary_text(r) and "+ smoother: yes" in V.summary_text(r)


def test_smoothed_answers_are_the_golden_smoother_and_differ_from_raw(client, im, trial) -> None:
    s = golden.sensors_from_world(im, trial.trial[:30]).astype(np.int64)
    raw = golden_history.infer_stream(im, s, 30)
    want = golden_smooth.smooth_stream(raw, 30, golden_smooth.smoothed_segments(im))
    got = stream(client, s, 30, smooth=True)
    np.testing.assert_array_equal(got, want)
    assert np.any(got != raw)  # the check above would see a device that ignored the flag
    np.testing.assert_array_equal(stream(client, s, 30, smooth=False), raw)  # flag off: unchanged
    np.testing.assert_array_equal(got[0], raw[0])  # the first frame passes
    twice = stream(client, s, 30, smooth=2)  # flag bit 2: the second filter on the first one's answers
    np.testing.assert_array_equal(twice, golden_smooth.smooth_stream(want, 30, golden_smooth.smoothed_segments(im)))
    assert np.any(twice != got)


def test_restart_reset_and_refused_frames(client, im, trial) -> None:
    s = golden.sensors_from_world(im, trial.trial[:12]).astype(np.int64)
    want = golden_smooth.smooth_stream(golden_history.infer_stream(im, s, 30), 30, golden_smooth.smoothed_segments(im))
    client.stream_start(30, smooth=True)
    for i in range(5):
        client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(i, s[i + 3]), retries=0)
    client.stream_start(30, smooth=True)  # restarted: the smoother forgets the stream
    got = []
    for i, q in enumerate(s):
        if i == 6:  # a refused frame changes nothing
            with pytest.raises(DeviceRejected):
                client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(99, np.zeros_like(q)), retries=0)
        got.append(P.unpack_stream_pose(client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(i, q)).payload).pose)
    client.stream_stop()
    np.testing.assert_array_equal(np.asarray(got), want)
    client.reset()
    np.testing.assert_array_equal(client.infer(s[3]).pose, golden.infer(im, s[3:4])[0])  # INFER: stateless


def test_stream_start_flags(client) -> None:
    client.stream_start(30, smooth=True)
    client.stream_stop()
    client.request(P.MsgType.STREAM_START, bytes([30, 0, 6, 0]))  # bits 1 + 2: two filters
    client.stream_stop()
    for flags in (4, 8, 0x80):  # bit 2 without the smoother; bits 3-7: unknown, refused
        with pytest.raises(DeviceRejected) as exc:
            client.request(P.MsgType.STREAM_START, bytes([30, 0, flags, 0]))
        assert exc.value.error.code == P.ErrorCode.BAD_INPUT and exc.value.error.detail == 2
        assert "bits 3-7" in str(exc.value) and "bit 2 only with bit 1" in str(exc.value)
    with pytest.raises(SparseposeError, match="1..2 stages"):
        P.pack_stream_start(30, smooth=3)


def test_cli_verify_and_stream_smooth(model_path: Path, folder: Path, capsys) -> None:
    from sparsepose.cli import main

    url = f"inproc://{model_path}"
    data = str(lf.tiny_dataset(folder))
    argv = ["verify", url, "--model", str(model_path), "--data", data, "--frames", "40", "--json"]
    assert main([*argv, "--smooth"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["stream"]["smoothed"] and r["stream"]["bit_exact"] and r["stream"]["smoother_stages"] == 1
    assert main([*argv, "--smooth-stages", "2"]) == 0  # implies --smooth
    r = json.loads(capsys.readouterr().out)
    assert r["stream"]["smoothed"] and r["stream"]["bit_exact"] and r["stream"]["smoother_stages"] == 2
    out = folder / f"smoothed-{model_path.stem}.npz"
    args = ["stream", url, "--data", data, "--frames", "30", "--rate", "30", "--json", "--out", str(out)]
    assert main([*args, "--smooth", "--force"]) == 0
    capsys.readouterr()
    with np.load(out) as z:
        smoothed = z["poses"]
    assert main([*args, "--force"]) == 0
    with np.load(out) as z:
        raw = z["poses"]
    assert np.isfinite(smoothed).all() and np.any(smoothed != raw)


@pytest.mark.slow
def test_smoothed_stream_bit_exact_on_qemu_an386(folder: Path) -> None:
    """One model kind (the combination: both kernels and the smoother) on the Cortex-M4 build."""
    import shutil

    from sparsepose.host import emulator
    from sparsepose.host.transports.registry import open_url
    from sparsepose.host.verify_stream import stream_rate, verify_stream

    model_path = lf.tiny_model(folder, "mlp+nns")
    trial = V.load_check_frames(load_model(model_path), str(lf.tiny_dataset(folder)), 60)
    if not all(shutil.which(t) for t in ("make", "arm-none-eabi-gcc", "qemu-system-arm")):
        pytest.skip("needs make, arm-none-eabi-gcc and qemu-system-arm")
    elf = lf.built_device(model_path, "mps2-an386", folder)
    with emulator.start_device(elf, "mps2-an386", "serial") as dev:
        c = DeviceClient(open_url(dev.url), timeout=5.0, retries=1)
        try:
            r = V.verify(c, load_model(model_path), trial, pings=1, smooth=True)
            im = golden.integer_model(load_model(model_path))
            r2 = verify_stream(c, im, trial.trial, stream_rate(trial.rate_hz), smooth=2)  # both filters
        finally:
            c.close()
    assert r["passed"] and r["stream"]["bit_exact"] and r["stream"]["smoothed"], r["failures"]
    assert r2["bit_exact"] and r2["smoother_stages"] == 2, r2["failures"]


def test_smooth_does_not_combine_with_raw_sensors(client, model_path: Path, trial) -> None:
    from sparsepose.core.errors import SparseposeError

    with pytest.raises(SparseposeError, match="does not combine with --raw-sensors"):
        V.verify(client, load_model(model_path), trial, pings=1, prepare=lambda im: None, smooth=True)
