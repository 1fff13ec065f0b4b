"""N-pose calibration on the host-port device: CALIBRATE over serial, the flash store, raw-sensor verify.

The device is the real firmware (tiny model, ``tests/link_fixtures.py``) with its flash store in a
file (``--flash``); its answers are checked against ``codegen/golden_calib.py`` bit for bit.
"""

from __future__ import annotations

import shutil
import subprocess
import termios
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from sparsepose.codegen import golden_calib as gc
from sparsepose.core import quaternion as qt
from sparsepose.core import sensors as S
from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import INPUT_SENTINEL
from sparsepose.host import calibrate as C
from sparsepose.host import emulator
from sparsepose.host import protocol as P
from sparsepose.host.client import DeviceClient, DeviceRejected
from sparsepose.host.transports import open_transport

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = [pytest.mark.slow, pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc for the host device")]


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    import link_fixtures as testing

    folder = testing.shared_folder(tmp_path_factory)
    model = testing.tiny_model(folder)
    return testing.built_device(model, "host", folder), model, testing.tiny_dataset(folder)


def _start(binary: Path, flash: Path, *extra: str) -> emulator.EmulatedDevice:
    proc = subprocess.Popen(
        [str(binary), "--link", "serial", "--exit-with-parent", "--pty", "--flash", str(flash), *extra],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    return emulator.EmulatedDevice(proc, emulator._read_url(proc, 10.0), "host", "serial")


@pytest.fixture
def device(built: tuple[Path, Path, Path], tmp_path: Path) -> Iterator[tuple[DeviceClient, Path]]:
    flash = tmp_path / "flash.bin"
    dev = _start(built[0], flash)
    client = DeviceClient(open_transport(dev.url), timeout=2.0)
    try:
        yield client, flash
    finally:
        client.close()
        dev.stop()


def _window(seed: int, frames: int = 24, noise: S.NoiseModel | None = S.PAPER_MEASURED_NOISE) -> C.RawInputs:
    return C.raw_inputs(np.zeros((0, 5, 4)), np.tile(qt.IDENTITY, (frames, 5, 1)), noise or S.NoiseModel(), seed)


LIMIT = gc.motion_q14_of_deg(C.DEFAULT_STILL_DEG)


def test_calibration_is_the_golden_one_and_survives_a_restart(device, built) -> None:
    client, flash = device
    assert C.query(client).state == "not calibrated"
    raw = _window(1, frames=30)  # 30 frames: 3 SAMPLES messages of 12, 12 and 6 frames
    st = C.calibrate(client, raw.window_q14, LIMIT)  # raises unless bit-exact with golden_calibrate
    assert st.calibrated and st.persistent and st.store and st.seq == 1 and st.frames == 30
    assert C.mounts_deg(st.mounts, raw.float_mounts) < 0.02
    client.close()
    dev = _start(built[0], flash)
    try:
        again = DeviceClient(open_transport(dev.url), timeout=2.0)
        back = C.query(again)
        assert back.calibrated and back.seq == 1
        np.testing.assert_array_equal(back.mounts, st.mounts)
        cleared = C.clear(again)
        assert cleared.state == "not calibrated" and cleared.seq == 2
        again.close()
    finally:
        dev.stop()


def test_refusals_name_the_problem_and_keep_the_calibration(device) -> None:
    client, _ = device
    good = C.calibrate(client, _window(2).window_q14, LIMIT)
    turn = qt.from_axis_angle([0, 0, 1], np.deg2rad(np.linspace(0, 50, 24)))
    moving = _window(3, noise=None)
    moved = C._q14(qt.multiply(turn[:, None, :], moving.window_q14 / 16384.0))
    with pytest.raises(SparseposeError, match=r"moved 50\.\d deg"):
        C.calibrate(client, moved, LIMIT)
    gone = _window(4).window_q14.copy()
    gone[5, 3] = INPUT_SENTINEL
    with pytest.raises(SparseposeError, match="sensor 3 gave no reading"):
        C.calibrate(client, gone, LIMIT)
    with pytest.raises(DeviceRejected) as exc:
        client.request(P.MsgType.CALIBRATE, C.pack_samples(gone[:1]))
    assert exc.value.error.code == P.ErrorCode.NOT_CALIBRATING
    with pytest.raises(DeviceRejected) as exc:
        client.request(P.MsgType.CALIBRATE, bytes([1, 0, 0, 0, 0, 0, 0, 0]))  # a window of 0 frames
    assert (exc.value.error.code, exc.value.error.detail) == (P.ErrorCode.BAD_INPUT, 103)
    with pytest.raises(DeviceRejected) as exc:
        client.request(P.MsgType.CALIBRATE, bytes([0, 0, 0]))
    assert exc.value.error.code == P.ErrorCode.BAD_LENGTH
    st = C.query(client)
    assert st.calibrated
    np.testing.assert_array_equal(st.mounts, good.mounts)


def test_calibrated_inference_takes_raw_readings(device, built) -> None:
    from sparsepose.codegen import golden
    from sparsepose.core.modelfile import load_model

    client, _ = device
    im = golden.integer_model(load_model(built[1]))
    segs = qt.normalize(np.random.default_rng(5).normal(size=(12, 5, 4)))
    raw = C.raw_inputs(segs, np.tile(qt.IDENTITY, (24, 5, 1)), S.PAPER_MEASURED_NOISE, 6)
    st = C.calibrate(client, raw.window_q14, LIMIT)
    want = gc.infer_raw(im, st.mounts, raw.readings_q14)
    for i in range(len(segs)):
        np.testing.assert_array_equal(client.infer(raw.readings_q14[i]).pose, want[i])


def test_verify_raw_sensors_end_to_end_is_bit_exact(device, built) -> None:
    from sparsepose.core.modelfile import load_model
    from sparsepose.host import verify as V

    client, _ = device
    model = load_model(built[1])
    frames = V.load_check_frames(model, str(built[2]), 60)

    class Args:
        data, seed, noise, mount_deg = str(built[2]), 7, "paper", 45.0
        npose_frames, npose_trial, npose_start, still_deg = 48, None, 0, C.DEFAULT_STILL_DEG

    from sparsepose.host.calibrate_cli import verify_prepare

    result = V.verify(client, model, frames, pings=2, prepare=verify_prepare(Args, client, model, frames))
    assert result["passed"] and result["bit_exact"] and result["frames"] == 60, result["failures"]
    assert C.query(client).calibrated


def test_a_power_cut_during_a_store_leaves_the_old_or_the_new_calibration(built, tmp_path: Path) -> None:
    binary = built[0]
    flash = tmp_path / "flash.bin"
    dev = _start(binary, flash)
    client = DeviceClient(open_transport(dev.url), timeout=2.0)
    old = C.calibrate(client, _window(8).window_q14, LIMIT).mounts
    client.close()
    dev.stop()
    base = flash.read_bytes()
    new_window = _window(9).window_q14
    new = gc.golden_calibrate(new_window, LIMIT).mounts
    seen = set()
    for cut in range(1, 20):
        flash.write_bytes(base)
        dev = _start(binary, flash, "--cut-after", str(cut))
        client = DeviceClient(open_transport(dev.url), timeout=0.5, retries=0)
        try:
            C.calibrate(client, new_window, LIMIT)
            finished = True
        except (SparseposeError, OSError, termios.error):  # the device died mid-request (its pty closed)
            finished = False
        client.close()
        dev.stop()
        dev = _start(binary, flash)
        client = DeviceClient(open_transport(dev.url), timeout=2.0)
        st = C.query(client)
        client.close()
        dev.stop()
        assert st.calibrated
        is_old, is_new = np.array_equal(st.mounts, old), np.array_equal(st.mounts, new)
        assert is_old or is_new, f"cut at flash operation {cut}: a calibration that is neither"
        seen.add("new" if is_new else "old")
        if finished:
            assert is_new
            break
    else:
        pytest.fail("the store never finished within 19 flash operations")
    assert seen == {"old", "new"}
