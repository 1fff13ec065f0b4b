"""A motion NNS on the device: golden model + golden history, codegen, image, STREAM_FRAME bit-exact.

The in-process device (firmware/app/inproc: protocol_device.c, sp_infer.c, sp_history.c) streams a
held-out trial and ``verify`` compares every STREAM_POSE with the golden stream; INFER stays
stateless (zero motion); STREAM_START refuses a rate whose Δ does not fit the history. The qemu
mps2-an386 run is the same check on the Cortex-M4 build (slow).
"""

from __future__ import annotations

import re
from pathlib import Path

import link_fixtures as lf
import numpy as np
import pytest

from sparsepose.codegen import codegen, golden, golden_history, image
from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import load
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import load_model, save_model
from sparsepose.host import protocol as P
from sparsepose.host import verify as V
from sparsepose.host import verify_stream as VS
from sparsepose.host.client import DeviceClient, DeviceRejected
from sparsepose.trainer.models.train import TrainOptions, train

FW = Path(__file__).resolve().parents[1] / "firmware"


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return lf.shared_folder(tmp_path_factory)


@pytest.fixture(scope="module")
def model_path(folder: Path) -> Path:
    path = folder / "tiny-nns-motion-D.spz"
    if not path.exists():
        ds = load(lf.tiny_dataset(folder))
        opts = TrainOptions(kind="nns-motion", prototypes=64, k=8, seed=1, exclude_subjects=lf.HELD_OUT)
        save_model(train(ds, sensor_configuration("D"), opts), path)
    return path


@pytest.fixture(scope="module")
def im(model_path: Path):
    return golden.integer_model(load_model(model_path))


@pytest.fixture(scope="module")
def trial(model_path: Path, folder: Path):
    return V.load_check_frames(load_model(model_path), str(lf.tiny_dataset(folder)), 60)


def test_history_limits_match_the_c_header() -> None:
    text = (FW / "src" / "sp_history.h").read_text()
    assert int(re.search(r"#define SP_HISTORY_MAX_DEPTH (\d+)", text).group(1)) == golden.HISTORY_MAX_DEPTH
    assert int(re.search(r"#define SP_HISTORY_MAX_SENSORS (\d+)", text).group(1)) == golden.HISTORY_MAX_SENSORS


def test_golden_stream_is_history_then_push(im, trial) -> None:
    s = golden.sensors_from_world(im, trial.trial).astype(np.int64)
    got = golden_history.infer_stream(im, s, 24)  # Δ = 0.1 s at 24 Hz: (2.4 + 0.5) -> 2 frames
    rows = [max(t - 2, 0) for t in range(len(s))]
    np.testing.assert_array_equal(got, golden.infer(im, s, s[rows]))
    np.testing.assert_array_equal(got[0], golden.infer(im, s[:1])[0])  # the first frame: zero motion
    stateless = golden.infer(im, s)
    assert np.any(got != stateless)  # motion changes the answers, so the stream check can fail


def test_stream_depth_rule_and_refusal(im) -> None:
    assert golden_history.delta_frames(100_000, 25) == 3  # 2.5 rounds up, as MotionFeatures.frames
    assert golden_history.stream_depth(im, 84) == 8
    with pytest.raises(SparseposeError, match="84 Hz or less"):
        golden_history.stream_depth(im, 85)


def test_codegen_and_image_carry_the_motion_spec(im) -> None:
    files = codegen.render(im, "test")
    nns = files["sp_nns.h"]
    assert "SP_KIND_NNS, SP_N_SENSORS, { &spm_upper, &spm_lower }, spm_angle_table, 100000u" in nns
    assert "(2 orientation + 3 motion quaternions)" in nns
    secs = image.sections(im)
    motion = [s for s in secs if s.tag == image.T_MOTION]
    assert len(motion) == 1 and motion[0].data == (100_000).to_bytes(4, "little") + bytes(4)
    half = next(s for s in secs if s.tag == image.T_HALF)
    assert half.data[5] == 3  # n_motion


def test_motion_needs_an_nns_and_few_sensors(model_path: Path) -> None:
    m = load_model(model_path)
    m.kind = "mlp"
    with pytest.raises(SparseposeError, match="nns models only"):
        golden.integer_model(m)


@pytest.fixture(scope="module")
def client(model_path: Path, folder: Path):
    c = lf.inproc_client(model_path, folder)
    yield c
    c.close()


def test_verify_streams_a_trial_bit_exact(client, model_path: Path, trial) -> None:
    r = V.verify(client, load_model(model_path), trial, pings=1)
    assert r["passed"], r["failures"]
    st = r["stream"]
    assert st["bit_exact"] and st["frames"] == 60 and st["answered"] == 60 and st["history_frames"] == 2
    assert st["device_stats"]["answered"] == 60
    assert "stream (60 frames" in V.summary_text(r)


def test_the_stream_check_fails_on_a_wrong_history(client, im, trial, monkeypatch) -> None:
    stateless = golden.infer  # a device that ignored the history would answer these
    monkeypatch.setattr(golden_history, "infer_stream", lambda im_, s, rate: stateless(im_, s))
    st = VS.verify_stream(client, im, trial.trial, 24)
    assert not st["bit_exact"] and st["mismatched_frames"] > 0 and st["failures"]


def test_infer_is_stateless_and_reset_clears_the_history(client, im, trial) -> None:
    s = golden.sensors_from_world(im, trial.trial[:10]).astype(np.int64)
    want = golden_history.infer_stream(im, s, 24)
    client.stream_start(24)
    for i in range(5):
        client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(i, s[i]), retries=0)
    client.stream_start(24)  # a restarted stream starts with an empty history
    first = P.unpack_stream_pose(client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(0, s[0])).payload)
    np.testing.assert_array_equal(first.pose, want[0])
    client.stream_stop()
    np.testing.assert_array_equal(client.infer(s[7]).pose, golden.infer(im, s[7:8])[0])  # zero motion


def test_a_refused_frame_is_not_pushed(client, im, trial) -> None:
    s = golden.sensors_from_world(im, trial.trial[:8]).astype(np.int64)
    want = golden_history.infer_stream(im, s, 24)
    client.stream_start(24)
    got = []
    for i, q in enumerate(s):
        if i == 4:  # an all-zero (NaN-like) frame in between: ERROR BAD_INPUT, the history unchanged
            with pytest.raises(DeviceRejected):
                client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(100, np.zeros_like(q)), retries=0)
        frame = client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(i, q), retries=0)
        got.append(P.unpack_stream_pose(frame.payload).pose)
    assert client.stream_stop()["bad_input"] == 1
    np.testing.assert_array_equal(np.array(got), want)


def test_stream_start_refuses_a_rate_the_history_cannot_hold(client) -> None:
    with pytest.raises(DeviceRejected) as exc:
        client.stream_start(85)
    assert exc.value.error.code == P.ErrorCode.BAD_INPUT and exc.value.error.detail == 1
    client.stream_start(84)
    client.stream_stop()


@pytest.mark.slow
def test_stream_bit_exact_on_qemu_an386(model_path: Path, folder: Path, trial) -> None:
    import shutil

    from sparsepose.host import emulator
    from sparsepose.host.transports.registry import open_url

    if not all(shutil.which(t) for t in ("make", "arm-none-eabi-gcc", "qemu-system-arm")):
        pytest.skip("needs make, arm-none-eabi-gcc and qemu-system-arm")
    elf = lf.built_device(model_path, "mps2-an386", folder)
    with emulator.start_device(elf, "mps2-an386", "serial") as dev:
        c = DeviceClient(open_url(dev.url), timeout=5.0, retries=1)
        try:
            r = V.verify(c, load_model(model_path), trial, pings=1)
        finally:
            c.close()
    assert r["passed"] and r["stream"]["bit_exact"] and r["stream"]["answered"] == 60, r["failures"]
    assert r["device"]["build_target"] == "mps2-an386"


@pytest.mark.slow
def test_raw_can_sets_feed_the_history(model_path: Path, folder: Path, im, trial) -> None:
    """A raw-CAN stream (docs/protocol.md 5.3) answers each complete set with the golden stream's pose."""
    import struct
    import time

    can = pytest.importorskip("can")
    from sparsepose.host import emulator
    from sparsepose.host.transports import open_transport

    s = golden.sensors_from_world(im, trial.trial[:12]).astype(np.int64)
    want = golden_history.infer_stream(im, s, 24)
    assert np.any(want != golden.infer(im, s))  # a set that skipped the history would differ
    binary = lf.built_device(model_path, "host", folder)
    with emulator.start_device(binary, "host", "can", tcp=True) as dev:
        tr = open_transport(can_interface="slcan", can_channel=dev.serial_url)
        client = DeviceClient(tr, timeout=2.0)
        try:
            client.hello()
            client.stream_start(24, raw_can=True)
            for t, frame in enumerate(s):
                for i, q in enumerate(frame):
                    tr.send_can(0x100 + i, struct.pack("<4h", *(int(v) for v in q)))
                got: dict[int, bytes] = {}
                deadline = time.monotonic() + 3.0
                while time.monotonic() < deadline and 0x140 not in got:
                    m = tr.recv_can(0.2)
                    if isinstance(m, can.Message):
                        got[m.arbitration_id] = bytes(m.data)
                pose = np.array([struct.unpack("<4h", got[0x120 + seg]) for seg in range(23)])
                np.testing.assert_array_equal(pose, want[t], err_msg=f"set {t}")
            assert client.stream_stop()["answered"] == len(s)
        finally:
            client.close()


def test_c_motion_depth_is_the_golden_rule(tmp_path: Path) -> None:
    """sp_motion_depth (sp_history.c) equals golden_history.delta_frames over Δ × rate_hz."""
    import shutil
    import subprocess

    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler")
    from sparsepose.codegen import scheme

    scheme.write(tmp_path / "sp_scheme.h")
    driver = """#include <stdio.h>
#include "sp_history.h"
int main(void) {
    unsigned long d; unsigned r;
    while (scanf("%lu %u", &d, &r) == 2) printf("%u\\n", sp_motion_depth((uint32_t)d, (uint16_t)r));
    return 0;
}
"""
    (tmp_path / "d.c").write_text(driver)
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", f"-I{FW / 'src'}", f"-I{tmp_path}"]
    srcs = [str(tmp_path / "d.c"), str(FW / "src" / "sp_history.c"), str(FW / "src" / "sp_fixed.c")]
    subprocess.run([cc, *flags, *srcs, "-o", str(tmp_path / "d")], check=True, capture_output=True, text=True)
    deltas, rates = (1, 16_667, 50_000, 100_000, 123_456, 1_000_000), (1, 24, 25, 30, 60, 84, 85, 1000)
    cases = [(d, r) for d in deltas for r in rates]
    text = "".join(f"{d} {r}\n" for d, r in cases)
    out = subprocess.run([str(tmp_path / "d")], input=text, capture_output=True, text=True, check=True).stdout.split()
    assert [int(v) for v in out] == [golden_history.delta_frames(d, r) for d, r in cases]
    from sparsepose.core.motion import MotionFeatures  # the rule the learner trains with

    assert [MotionFeatures(d / 1e6).frames(r) for d, r in cases] == [int(v) for v in out]
