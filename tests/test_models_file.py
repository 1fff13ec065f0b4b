"""Model file: round trip, content hash, and clear errors for bad files."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from sparsepose.core import toy
from sparsepose.core.body import sensor_configuration
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import MANIFEST, load_model, read_manifest, save_model
from sparsepose.trainer.models.train import TrainOptions, train


@pytest.fixture(scope="module")
def ds():
    return toy.generate(subjects=2, frames_per_subject=300, seed=4)


@pytest.fixture(scope="module")
def models(ds):
    cfg = sensor_configuration("A")
    mlp = train(ds, cfg, TrainOptions(kind="mlp", hidden=(16, 8), max_epochs=2, qat_epochs=1))
    nns = train(ds, cfg, TrainOptions(kind="nns", k=10, prototypes=40))
    return {"mlp": mlp, "nns": nns}


def _arrays(model) -> list[np.ndarray]:
    out = []
    for hm in model.halves.values():
        out += [hm.input_ref, hm.output_ref]
        for layer in hm.layers:
            out += [layer.weight, layer.bias]
        if hm.prototype_inputs is not None:
            out += [hm.prototype_inputs, hm.prototype_outputs]
    return out


@pytest.mark.parametrize("kind", ["mlp", "nns"])
def test_round_trip_bit_identical(models, ds, kind: str, tmp_path: Path) -> None:
    model = models[kind]
    path = save_model(model, tmp_path / "m.spz")
    back = load_model(path, expect_config="A")
    assert back.content_hash == model.content_hash and len(back.content_hash) == 64
    assert back.kind == kind and back.config == model.config and back.halves["upper"].k == model.halves["upper"].k
    for a, b in zip(_arrays(model), _arrays(back), strict=True):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    np.testing.assert_array_equal(model.predict(ds.quat[:50]), back.predict(ds.quat[:50]))
    # saving the loaded model again gives the same bytes (deterministic archive)
    again = save_model(back, tmp_path / "m2.spz")
    assert again.read_bytes() == path.read_bytes()


def test_manifest_has_what_codegen_needs(models, tmp_path: Path) -> None:
    path = save_model(models["mlp"], tmp_path / "m.spz")
    man = read_manifest(path)
    assert man["config"]["segments"] == list(sensor_configuration("A").segments)
    up = man["halves"]["upper"]
    assert up["n_inputs"] == len(up["feature_segments"]) * 4 and up["layers"][0]["hidden"]
    with zipfile.ZipFile(path) as zf:
        assert up["layers"][0]["weight_q"] in zf.namelist() and up["layers"][0]["multiplier"] in zf.namelist()
    assert man["quantisation"]["q_frac_bits"] == 14


def test_refuses_to_overwrite(models, tmp_path: Path) -> None:
    path = save_model(models["nns"], tmp_path / "m.spz")
    with pytest.raises(SparseposeError, match="--force"):
        save_model(models["nns"], path)
    save_model(models["nns"], path, overwrite=True)


def test_wrong_config(models, tmp_path: Path) -> None:
    path = save_model(models["nns"], tmp_path / "m.spz")
    with pytest.raises(SparseposeError, match="trained for sensor configuration A") as exc:
        load_model(path, expect_config="C")
    assert "not C" in str(exc.value)


def _rewrite(src: Path, dst: Path, edit) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            data = zin.read(name)
            data = edit(name, data)
            if data is not None:
                zout.writestr(name, data)


def test_other_version(models, tmp_path: Path) -> None:
    path = save_model(models["mlp"], tmp_path / "m.spz")

    def bump(name, data):
        if name != MANIFEST:
            return data
        man = json.loads(data)
        man["version"] = 99
        return json.dumps(man)

    _rewrite(path, tmp_path / "v.spz", bump)
    with pytest.raises(SparseposeError, match="version 99 is not supported"):
        load_model(tmp_path / "v.spz")


def test_corrupt_files(models, tmp_path: Path) -> None:
    path = save_model(models["mlp"], tmp_path / "m.spz")
    (tmp_path / "junk.spz").write_bytes(b"not a zip at all")
    with pytest.raises(SparseposeError, match="not a zip"):
        load_model(tmp_path / "junk.spz")
    with pytest.raises(SparseposeError, match="no such model file"):
        load_model(tmp_path / "missing.spz")
    truncated = tmp_path / "trunc.spz"
    truncated.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(SparseposeError):
        load_model(truncated)
    weight = read_manifest(path)["halves"]["upper"]["layers"][0]["weight"]
    _rewrite(path, tmp_path / "nomember.spz", lambda n, d: None if n == weight else d)
    with pytest.raises(SparseposeError, match="corrupt"):
        load_model(tmp_path / "nomember.spz")

    def flip(name, data):
        if name != weight:
            return data
        b = bytearray(data)
        b[-1] ^= 0x55
        return bytes(b)

    _rewrite(path, tmp_path / "flipped.spz", flip)
    with pytest.raises(SparseposeError, match="content hash"):
        load_model(tmp_path / "flipped.spz")
    _rewrite(path, tmp_path / "nomanifest.spz", lambda n, d: None if n == MANIFEST else d)
    with pytest.raises(SparseposeError, match="not a sparsepose model"):
        load_model(tmp_path / "nomanifest.spz")
