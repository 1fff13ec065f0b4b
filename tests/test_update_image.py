"""Model images (codegen/image.py) and signing keys (sparsepose/core/keys.py): layout, integrity, signatures."""

from __future__ import annotations

import hashlib
import stat
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from link_fixtures import tiny_model

from sparsepose.codegen import golden, image
from sparsepose.codegen.codegen import deinterleave_weights
from sparsepose.core import keys
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import load_model


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("update-image")


@pytest.fixture(scope="module", params=["mlp", "nns"])
def im(request: pytest.FixtureRequest, folder: Path) -> golden.IntegerModel:
    return golden.integer_model(load_model(tiny_model(folder, request.param)))


@pytest.fixture(scope="module")
def key(folder: Path) -> Path:
    return keys.generate(folder / "signing.key")[0]


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sparsepose.cli", *args], capture_output=True, text=True, timeout=120)


def test_keys_generate_modes_and_refusal(tmp_path: Path) -> None:
    res = cli("keys", "generate", "--out", str(tmp_path / "k"))
    assert res.returncode == 0, res.stderr
    assert stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o600
    assert b"PUBLIC KEY" in (tmp_path / "k.pub").read_bytes()
    assert len(keys.public_raw(tmp_path / "k.pub")) == 32
    assert keys.public_raw(tmp_path / "k") == keys.public_raw(tmp_path / "k.pub")
    again = cli("keys", "generate", "--out", str(tmp_path / "k"))
    assert again.returncode == 2 and again.stderr.startswith("error: ") and "--force" in again.stderr
    (tmp_path / "junk").write_text("not a key")
    with pytest.raises(SparseposeError, match="not a PEM Ed25519 key"):
        keys.load_public(tmp_path / "junk")


def test_image_header_and_sections(im: golden.IntegerModel, key: Path) -> None:
    data = image.build_image(im, core="cortex-m4", private_key=keys.load_private(key))
    h = image.verify_image(data, keys.load_public(f"{key}.pub"))
    assert data[:4] == b"SPMI" and h.signed and h.core == "cortex-m4" and h.board == ""
    assert h.model_hash.hex() == im.content_hash and h.kind == (0 if im.kind == "mlp" else 1)
    assert len(data) == image.HEADER_SIZE + h.payload_len and h.payload_len % 8 == 0
    secs = image.read_sections(data)
    assert len(secs) == h.n_sections
    by_tag: dict[tuple[int, int], image.Section] = {}
    for s in secs:  # the first of each (tag, half): layer 0 for the per-layer tags
        by_tag.setdefault((s.tag, s.half), s)
    # the self-test vectors are the golden model's poses of the carried inputs
    inputs = np.frombuffer(by_tag[(image.T_SELFTEST_IN, image.ANY_HALF)].data, "<i2").reshape(
        h.n_selftest, len(im.sensor_segments), 4
    )
    poses = np.frombuffer(by_tag[(image.T_SELFTEST_OUT, image.ANY_HALF)].data, "<i2").reshape(h.n_selftest, 23, 4)
    assert np.array_equal(poses, golden.infer(im, inputs.astype(np.int64)))
    assert np.all(golden.validate(inputs.astype(np.int64)) == golden.SP_OK)
    # the headers' integers: the first layer / prototypes of the upper half
    upper = im.halves[0]
    if im.kind == "mlp":
        w = np.frombuffer(by_tag[(image.T_WEIGHT, 0)].data, "i1")
        assert np.array_equal(deinterleave_weights(w, *upper.layers[0].shape), upper.layers[0].weight)
    else:
        p = np.frombuffer(by_tag[(image.T_PROTO_IN, 0)].data, "<i2")
        assert np.array_equal(p, upper.proto_in.reshape(-1))
        assert np.array_equal(
            np.frombuffer(by_tag[(image.T_ANGLE_TABLE, image.ANY_HALF)].data, "<u2"), golden.ANGLE_TABLE
        )
    assert image.build_image(im, core="cortex-m4", private_key=keys.load_private(key)) == data  # deterministic


def test_every_flipped_bit_is_caught(im: golden.IntegerModel, key: Path) -> None:
    data = image.build_image(im, private_key=keys.load_private(key))
    pub = keys.load_public(f"{key}.pub")
    rng = np.random.default_rng(0)
    reserved = set(range(image.SIG_OFFSET + image.SIG_LEN, image.HEADER_SIZE))
    positions = [p for p in rng.choice(len(data), size=200, replace=False) if p not in reserved]
    for pos in positions:
        bad = bytearray(data)
        bad[pos] ^= 1 << int(rng.integers(8))
        with pytest.raises(SparseposeError):
            image.verify_image(bytes(bad), pub)


def test_refusals_name_the_problem(im: golden.IntegerModel, key: Path, tmp_path: Path) -> None:
    signed = image.build_image(im, private_key=keys.load_private(key))
    pub = keys.load_public(f"{key}.pub")
    with pytest.raises(SparseposeError, match="not signed"):
        image.verify_image(image.build_image(im), pub)
    other = keys.generate(tmp_path / "other")[1]
    with pytest.raises(SparseposeError, match="signature does not verify"):
        image.verify_image(signed, keys.load_public(other))
    with pytest.raises(SparseposeError, match="header says"):
        image.verify_image(signed[:-8], pub)
    with pytest.raises(SparseposeError, match="magic"):
        image.verify_image(b"XXXX" + signed[4:], pub)
    future = bytearray(signed)
    struct.pack_into("<H", future, 4, image.FORMAT_VERSION + 1)
    with pytest.raises(SparseposeError, match="format version"):
        image.parse_header(bytes(future))


def test_signature_is_plain_ed25519_over_the_header(im: golden.IntegerModel, key: Path) -> None:
    data = image.build_image(im, private_key=keys.load_private(key))
    h = image.parse_header(data)
    keys.load_public(f"{key}.pub").verify(h.signature, data[: image.SIGNED_LEN])
    assert h.payload_sha512 == hashlib.sha512(data[image.HEADER_SIZE :]).digest()


def test_codegen_writes_a_signed_image(folder: Path, key: Path, tmp_path: Path) -> None:
    model = tiny_model(folder, "mlp")
    res = cli("codegen", str(model), "--out", str(tmp_path / "m"), "--key", str(key))
    assert res.returncode == 0, res.stderr
    data = (tmp_path / "m" / "model.img").read_bytes()
    assert image.verify_image(data, keys.load_public(f"{key}.pub")).model_hash.hex() == load_model(model).content_hash
    bad = cli("codegen", str(model), "--out", str(tmp_path / "n"), "--key", str(tmp_path / "missing"))
    assert bad.returncode == 2 and bad.stderr.startswith("error: private key")
