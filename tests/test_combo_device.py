"""An ``mlp+nns`` model on the device: codegen and image carry both members and α, the C firmware
(in-process device) answers bit-exactly as the golden model, with and without a motion NNS member;
the qemu mps2-an386 run is the same check on the Cortex-M4 build (slow).
"""

from __future__ import annotations

from pathlib import Path

import link_fixtures as lf
import numpy as np
import pytest

from sparsepose.codegen import codegen, golden, golden_combine, image
from sparsepose.core.modelfile import load_model
from sparsepose.host import verify as V
from sparsepose.host.client import DeviceClient

ALPHA = lf.TINY_ALPHA


def _tiny(folder: Path, motion: bool) -> Path:
    return lf.tiny_model(folder, "mlp+nns-motion" if motion else "mlp+nns")


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return lf.shared_folder(tmp_path_factory)


@pytest.fixture(scope="module")
def model_path(folder: Path) -> Path:
    return _tiny(folder, motion=False)


@pytest.fixture(scope="module")
def im(model_path: Path):
    return golden.integer_model(load_model(model_path))


def test_golden_is_the_rule_over_both_members(im, model_path: Path, folder: Path) -> None:
    trial = V.load_check_frames(load_model(model_path), str(lf.tiny_dataset(folder)), 40).world
    s = golden.sensors_from_world(im, trial).astype(np.int64)
    got = golden.infer(im, s)
    assert im.alpha_q14 == round(ALPHA * 16384)
    h = im.halves[0]
    _, x = golden.features(h, s)
    u = golden_combine.combine_q14(golden.mlp_half(h, x), golden.nns_half(h, x), im.alpha_q14)
    want = golden.canonical(golden.qmul(h.output_ref.astype(np.int64)[None], u))
    np.testing.assert_array_equal(got[:, list(h.output_segments)], want)
    # the members alone answer differently, so the device check below can fail
    mlp_only = golden.normalize(golden.mlp_half(h, x))
    assert np.any(golden.canonical(golden.qmul(h.output_ref.astype(np.int64)[None], mlp_only)) != want)
    assert im.macs == sum(int(sum(ly.weight.size for ly in hh.layers)) for hh in im.halves) + sum(
        int(hh.proto_in.size + 4 * hh.k * hh.n_outputs) for hh in im.halves
    )


def test_codegen_and_image_carry_both_members_and_alpha(im) -> None:
    files = codegen.render(im, "test")
    text = files["sp_mlp_nns.h"]
    assert "#define SPM_ALPHA_Q14 6554u" in text and "#define SP_MODEL_KIND_ID 2" in files["sp_model.h"]
    assert "spm_upper_l0_weight" in text and "spm_upper_proto_in" in text and "spm_angle_table" in text
    secs = image.sections(im)
    comb = [s for s in secs if s.tag == image.T_COMBINE]
    assert len(comb) == 1 and comb[0].data == (6554).to_bytes(2, "little") + bytes(6)
    tags = [s.tag for s in secs]
    assert image.T_LAYER in tags and image.T_PROTO_IN in tags and image.T_ANGLE_TABLE in tags
    assert image.parse_header(image.build_image(im)).kind == 2


@pytest.fixture(scope="module")
def client(model_path: Path, folder: Path):
    c = lf.inproc_client(model_path, folder)
    yield c
    c.close()


def test_verify_bit_exact_in_process(client, model_path: Path, folder: Path) -> None:
    model = load_model(model_path)
    frames = V.load_check_frames(model, str(lf.tiny_dataset(folder)), 60)
    r = V.verify(client, model, frames, pings=1)
    assert r["passed"], r["failures"]
    assert r["device"]["kind"] == "mlp+nns"


def test_verify_streams_a_motion_member_bit_exact(folder: Path) -> None:
    path = _tiny(folder, motion=True)
    model = load_model(path)
    assert model.kind == "mlp+nns" and model.motion is not None
    c = lf.inproc_client(path, folder)
    try:
        r = V.verify(c, model, V.load_check_frames(model, str(lf.tiny_dataset(folder)), 60), pings=1)
    finally:
        c.close()
    assert r["passed"] and r["stream"]["bit_exact"] and r["stream"]["answered"] == 60, r["failures"]


@pytest.mark.slow
def test_verify_bit_exact_on_qemu_an386(model_path: Path, folder: Path) -> None:
    import shutil

    from sparsepose.host import emulator
    from sparsepose.host.transports.registry import open_url

    if not all(shutil.which(t) for t in ("make", "arm-none-eabi-gcc", "qemu-system-arm")):
        pytest.skip("needs make, arm-none-eabi-gcc and qemu-system-arm")
    model = load_model(model_path)
    elf = lf.built_device(model_path, "mps2-an386", folder)
    with emulator.start_device(elf, "mps2-an386", "serial") as dev:
        c = DeviceClient(open_url(dev.url), timeout=5.0, retries=1)
        try:
            r = V.verify(c, model, V.load_check_frames(model, str(lf.tiny_dataset(folder)), 60), pings=1)
        finally:
            c.close()
    assert r["passed"], r["failures"]
    assert r["device"]["build_target"] == "mps2-an386" and r["device"]["kind"] == "mlp+nns"
