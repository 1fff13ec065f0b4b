"""Model files whose content hash is right but whose contents are not a model (issue 16).

Each case rebuilds a valid file with one inconsistency and a *recomputed* hash, so only the structure
check (:mod:`sparsepose.core.modelcheck`) or the archive check (:mod:`sparsepose.core.npzcheck`)
stands between the file and ``eval``/``codegen``.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.codegen import synthetic
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import MANIFEST, hash_content, load_model, save_model


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def rehashed(src: Path, dst: Path, edit: Callable[[dict, dict[str, np.ndarray]], None]) -> Path:
    """``src`` with ``edit(manifest, arrays)`` applied and a correct content hash."""
    with zipfile.ZipFile(src) as zf:
        manifest = json.loads(zf.read(MANIFEST))
        arrays = {n: np.load(io.BytesIO(zf.read(n))) for n in zf.namelist() if n.endswith(".npy")}
    edit(manifest, arrays)
    manifest["content_hash"] = hash_content(manifest, arrays)
    with zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(MANIFEST, json.dumps(manifest))
        for name, a in sorted(arrays.items()):
            zf.writestr(name, _npy(a))
    return dst


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("models")
    return {
        "mlp": save_model(synthetic.random_pose_model("mlp", hidden=(16, 8), seed=3), d / "mlp.spz"),
        "nns": save_model(synthetic.random_pose_model("nns", n_prototypes=32, k=4, seed=4), d / "nns.spz"),
    }


def _member(manifest: dict, half: str, key: str, layer: int | None = None) -> str:
    entry = manifest["halves"][half]
    return entry["layers"][layer][key] if layer is not None else entry[key]


def _nan_weight(m, a):
    a[_member(m, "upper", "weight", 0)][0, 0] = np.nan


def _transpose_hidden(m, a):
    name = _member(m, "upper", "weight", 1)
    a[name] = np.ascontiguousarray(a[name].T)
    m["halves"]["upper"]["layers"][1]["shape"] = list(a[name].shape)


def _short_bias(m, a):
    name = _member(m, "lower", "bias", 0)
    a[name] = a[name][:-1]


def _drop_last_layer(m, a):
    m["halves"]["upper"]["layers"].pop()


def _hidden_output(m, a):
    m["halves"]["upper"]["layers"][-1]["hidden"] = True


def _stale_weight_q(m, a):
    a[_member(m, "upper", "weight_q", 0)][0, 0] ^= 1


def _kind_nns(m, a):
    m["kind"] = "nns"


def _k_too_big(m, a):
    m["halves"]["upper"]["k"] = 33


def _k_zero(m, a):
    m["halves"]["lower"]["k"] = 0


def _fewer_outputs(m, a):
    name = _member(m, "upper", "prototype_outputs")
    a[name] = a[name][:-1]


def _proto_count(m, a):
    m["halves"]["upper"]["prototypes"] = 31


def _inf_proto(m, a):
    a[_member(m, "lower", "prototype_inputs")][2, 0, 1] = np.inf


def _nonunit_ref(m, a):
    a[_member(m, "upper", "input_ref")][0] *= 3


def _kind_mlp(m, a):
    m["kind"] = "mlp"


def _float64(m, a):
    name = _member(m, "upper", "prototype_inputs")
    a[name] = a[name].astype(np.float64)


CASES = [
    ("mlp", _nan_weight, "non-finite"),
    ("mlp", _transpose_hidden, "layer 1: weight has shape"),
    ("mlp", _short_bias, "layer 0: bias has shape"),
    ("mlp", _drop_last_layer, "weight has shape"),
    ("mlp", _hidden_output, "the output layer is marked hidden"),
    ("mlp", _stale_weight_q, "stored weight_q"),
    ("mlp", _kind_nns, "an nns model needs prototypes"),
    ("nns", _k_too_big, "k = 33 neighbours is outside 1..32"),
    ("nns", _k_zero, "k = 0"),
    ("nns", _fewer_outputs, "one output pose per prototype"),
    ("nns", _proto_count, "declares 31 prototypes"),
    ("nns", _inf_proto, "non-finite"),
    ("nns", _nonunit_ref, "input_ref: row 0 has norm"),
    ("nns", _kind_mlp, "an mlp model needs layers"),
    ("nns", _float64, "dtype <f8"),
]


@pytest.mark.parametrize(("kind", "edit", "expect"), CASES, ids=[c[1].__name__ for c in CASES])
def test_valid_hash_invalid_content_is_refused(files, tmp_path, kind, edit, expect):
    bad = rehashed(files[kind], tmp_path / "bad.spz", edit)
    with pytest.raises(SparseposeError, match=expect.replace("(", r"\(").replace(")", r"\)")):
        load_model(bad)


def test_untouched_rehash_still_loads(files, tmp_path):
    for kind, path in files.items():
        assert load_model(rehashed(path, tmp_path / f"{kind}.spz", lambda m, a: None)).kind == kind


def test_commands_refuse_the_same_broken_file_the_same_way(files, tmp_path, capsys):
    bad = rehashed(files["mlp"], tmp_path / "nan.spz", _nan_weight)
    out = tmp_path / "headers"
    assert main(["codegen", str(bad), "--out", str(out)]) == 2
    first = capsys.readouterr().err
    assert first.startswith("error: ") and "non-finite" in first
    assert not out.exists()  # nothing written
    assert main(["budget", str(bad), "--target", "cortex-m4-64mhz"]) == 2
    assert capsys.readouterr().err == first
    assert main(["export-onnx", str(bad), "--out", str(tmp_path / "m.onnx")]) == 2
    assert capsys.readouterr().err == first
    assert not (tmp_path / "m.onnx").exists()
