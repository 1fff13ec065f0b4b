"""The ``mlp+nns`` learner: the learner table, training both members on the same frames, the float /
fake-quantised prediction (the rule of sparsepose.core.combine), model format version 4, and the
commands that read it (train, eval, codegen, export-onnx).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.codegen import golden
from sparsepose.core import combine, modelfile, toy
from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import save
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import from_reference
from sparsepose.trainer.models import combination, recipes
from sparsepose.trainer.models.train import TrainOptions, train

SMALL = {"hidden": (16, 8), "max_epochs": 3, "qat_epochs": 1, "prototypes": 40, "k": 5, "seed": 1}


@pytest.fixture(scope="module")
def ds():
    return toy.generate(subjects=3, frames_per_subject=200, rate=30.0, seed=4)


@pytest.fixture(scope="module")
def model(ds):
    return train(ds, sensor_configuration("D"), TrainOptions(kind="mlp+nns", exclude_subjects=("toy2",), **SMALL))


def test_learner_record_and_defaults() -> None:
    lr = recipes.resolve("mlp+nns")
    assert lr.kind == "mlp+nns" and lr.recipe.is_plain and lr.motion_delta_s is None and lr.optional_motion
    assert (lr.default_prototypes, lr.default_k, lr.default_alpha) == (768, 20, 0.5)
    assert (combination.DEFAULT_PROTOTYPES, combination.DEFAULT_K, combination.DEFAULT_ALPHA) == (768, 20, 0.5)
    assert "mlp+nns" in recipes.learner_names()


def test_both_members_per_half_and_the_rule(model, ds) -> None:
    assert model.kind == "mlp+nns" and model.alpha == 0.5 and model.motion is None
    for hm in model.halves.values():
        assert len(hm.layers) == 3 and hm.prototype_inputs is not None and hm.prototype_inputs.shape[0] == 40
        assert hm.k == 5
    assert model.meta["halves"]["upper"]["nns"]["k"] == 5 and "float" in model.meta["halves"]["upper"]["mlp"]
    x = ds.quat[:80]
    hm = model.halves["upper"]
    feats = hm.features(x[:, list(model.config.indices)][:, [model.config.segments.index(s) for s in hm.layout.inputs]])
    y_m, y_n = hm._mlp_reference(feats, False), hm._nns_reference(feats, False)
    want = from_reference(combine.combine_pair(y_m, y_n, 0.5), hm.output_ref)
    got = model.predict(x)[:, [golden.SEGMENT_INDEX[s] for s in hm.layout.outputs]]
    np.testing.assert_allclose(got, want, atol=1e-12)
    for alpha, member in ((1.0, y_m), (0.0, y_n)):  # the ends are exactly the members
        np.testing.assert_allclose(
            hm.predict_reference(feats, alpha=alpha), member / np.linalg.norm(member, axis=-1, keepdims=True)
        )


def test_fake_quant_is_the_golden_model_within_quantisation(model, ds) -> None:
    im = golden.integer_model(model)
    assert im.kind == "mlp+nns" and im.alpha_q14 == 8192
    x = ds.quat[400:520]  # the held-out subject
    g = golden.infer(im, golden.sensors_from_world(im, x).astype(np.int64)) / 16384.0
    fq = model.predict_fake_quant(x)
    assert golden.angle_deg(g, fq).max() < 1.0
    assert golden.angle_deg(model.predict(x), fq).max() < 5.0


def test_model_file_version_4(model, tmp_path: Path, monkeypatch) -> None:
    path = modelfile.save_model(model, tmp_path / "m.spz")
    man = modelfile.read_manifest(path)
    assert (
        man["version"] == 4 and man["combination"]["alpha"] == 0.5 and man["combination"]["members"] == ["mlp", "nns"]
    )
    back = modelfile.load_model(path)
    assert back.kind == "mlp+nns" and back.alpha == 0.5
    x = toy.generate(subjects=1, frames_per_subject=20, rate=30.0, seed=9).quat
    np.testing.assert_array_equal(back.predict(x), model.predict(x))
    monkeypatch.setattr(modelfile, "READABLE_VERSIONS", (1, 2, 3))  # a reader from before the combination
    with pytest.raises(SparseposeError, match="version 4 is not supported"):
        modelfile.load_model(path)


def _rewrite(path: Path, out: Path, change) -> Path:
    """A copy of a model file whose manifest ``change`` edits, with its content hash recomputed."""
    with zipfile.ZipFile(path) as zf:
        man = json.loads(zf.read(modelfile.MANIFEST))
        members = {n: zf.read(n) for n in zf.namelist() if n != modelfile.MANIFEST}
    _, arrays = modelfile._read(path)
    change(man)
    man["content_hash"] = modelfile.hash_content(man, arrays)
    with zipfile.ZipFile(out, "w") as zf:
        zf.writestr(modelfile.MANIFEST, json.dumps(man))
        for n, data in members.items():
            zf.writestr(n, data)
    return out


def test_corrupt_combination_manifests_are_refused(model, tmp_path: Path) -> None:
    path = modelfile.save_model(model, tmp_path / "m.spz")
    bad = {
        "alpha 1.5": lambda m: m["combination"].__setitem__("alpha", 1.5),
        "alpha true": lambda m: m["combination"].__setitem__("alpha", True),
        "no combination": lambda m: m.pop("combination"),
        "version 2": lambda m: m.__setitem__("version", 2),
        "members": lambda m: m["combination"].__setitem__("members", ["nns", "mlp"]),
        "combination in an mlp": lambda m: m.__setitem__("kind", "mlp"),
    }
    for i, (what, change) in enumerate(bad.items()):
        with pytest.raises(SparseposeError, match="corrupt model|needs layers|an mlp model") as exc:
            modelfile.load_model(_rewrite(path, tmp_path / f"bad{i}.spz", change))
        assert str(path.parent) in str(exc.value), what
    model.alpha = 1.5
    try:
        with pytest.raises(SparseposeError, match=r"must be in \[0, 1\]"):
            modelfile.save_model(model, tmp_path / "x.spz")
    finally:
        model.alpha = 0.5


def test_other_kinds_keep_their_versions(ds, tmp_path: Path) -> None:
    m = train(ds, sensor_configuration("D"), TrainOptions(kind="nns", prototypes=16, k=3))
    assert modelfile.read_manifest(modelfile.save_model(m, tmp_path / "n.spz"))["version"] == 2
    with pytest.raises(SparseposeError, match="--alpha applies"):
        train(ds, sensor_configuration("D"), TrainOptions(kind="nns", prototypes=16, k=3, alpha=0.5))


def test_motion_member(ds) -> None:
    opts = TrainOptions(kind="mlp+nns", motion_delta_s=0.1, alpha=0.7, exclude_subjects=("toy2",), **SMALL)
    m = train(ds, sensor_configuration("D"), opts)
    assert m.motion is not None and m.alpha == 0.7
    for hm in m.halves.values():
        assert hm.n_motion == 3 and hm.prototype_inputs.shape[1] == hm.layout.n_features + 3
        assert hm.layers[0].weight.shape[1] == 4 * hm.layout.n_features  # the MLP reads orientations only
    im = golden.integer_model(m)
    assert im.motion_delta_us == 100_000 and im.kind == "mlp+nns"


def test_cli_train_eval_codegen_onnx(ds, tmp_path: Path, capsys) -> None:
    data = save(ds, tmp_path / "toy.spd")
    out = tmp_path / "m.spz"
    args = ["train", "--data", str(data), "--learner", "mlp+nns", "--config", "D", "--exclude-subject", "toy2"]
    small = ["--hidden", "16,8", "--epochs", "3", "--qat-epochs", "1", "--prototypes", "32", "--k", "4"]
    assert main(args + small + ["--alpha", "0.3", "--out", str(out)]) == 0
    assert modelfile.load_model(out).alpha == 0.3
    capsys.readouterr()
    means = []
    for extra in ([], ["--fake-quant"]):
        assert main(["eval", str(out), "--data", str(data), "--subject", "toy2", "--json", *extra]) == 0
        res = json.loads(capsys.readouterr().out)
        assert res["kind"] == "mlp+nns" and res["fake_quant"] is bool(extra)
        assert res["frames"] == 200 and np.isfinite(res["joint_position_error_cm"]["mean"])
        means.append(res["joint_position_error_cm"]["mean"])
    assert abs(means[0] - means[1]) < 0.5  # the fake-quantised model is the float one within quantisation
    assert main(["codegen", str(out), "--out", str(tmp_path / "gen")]) == 0
    assert "#define SPM_ALPHA_Q14 4915u" in (tmp_path / "gen" / "sp_mlp_nns.h").read_text()
    assert (tmp_path / "gen" / "model.img").exists()
    capsys.readouterr()
    assert main(["export-onnx", str(out), "--out", str(tmp_path / "onnx")]) != 0
    assert "error:" in capsys.readouterr().err
    for bad in (["--alpha", "1.5"], ["--alpha", "nan"]):
        assert main(args + small + bad + ["--out", str(tmp_path / "x.spz")]) == 2
        assert "error:" in capsys.readouterr().err
    assert main([*args[:4], "mlp", *args[5:], "--alpha", "0.5", "--out", str(tmp_path / "y.spz")]) != 0
    assert "--alpha applies" in capsys.readouterr().err
