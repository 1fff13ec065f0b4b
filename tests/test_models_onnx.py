"""ONNX export of the MLP halves matches the model (and onnxruntime) to 1e-5."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core import toy
from sparsepose.core.body import sensor_configuration
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import from_reference
from sparsepose.trainer.models.onnx_export import export_model
from sparsepose.trainer.models.train import TrainOptions, train


def test_onnx_equivalence(tmp_path: Path) -> None:
    ort = pytest.importorskip("onnxruntime")
    ds = toy.generate(subjects=2, frames_per_subject=300, seed=5)
    model = train(ds, sensor_configuration("D"), TrainOptions(kind="mlp", hidden=(24, 12), max_epochs=3, qat=False))
    paths = export_model(model, tmp_path / "onnx")
    info = json.loads((tmp_path / "onnx" / "onnx.json").read_text())
    assert info["model_hash"] == model.content_hash and len(paths) == 3
    for half in ("upper", "lower"):
        hm = model.halves[half]
        sess = ort.InferenceSession(str(tmp_path / "onnx" / f"{half}.onnx"), providers=["CPUExecutionProvider"])
        feats = hm.features(np.asarray(ds.quat[:100])).reshape(100, -1).astype(np.float32)
        (quats,) = sess.run(["quaternions"], {"features": feats})
        got = from_reference(quats.astype(np.float64), hm.output_ref)
        want = hm.predict(np.asarray(ds.quat[:100]))
        assert np.max(np.abs(qt.canonical(got) - want)) < 1e-5
    with pytest.raises(SparseposeError, match="--force"):
        export_model(model, tmp_path / "onnx")


def test_nns_does_not_export(tmp_path: Path) -> None:
    ds = toy.generate(subjects=1, frames_per_subject=100)
    model = train(ds, sensor_configuration("A"), TrainOptions(kind="nns", k=5))
    with pytest.raises(SparseposeError, match="only MLP"):
        export_model(model, tmp_path)
