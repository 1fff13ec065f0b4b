"""The honest baseline: the model file stores its training data's mean pose and `eval` uses it."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.core import dataset
from sparsepose.core.body import sensor_configuration
from sparsepose.core.modelfile import MANIFEST, hash_content, load_model, save_model
from sparsepose.trainer.data import synth
from sparsepose.trainer.evaluate.baseline import MeanPoseModel, for_model
from sparsepose.trainer.evaluate.runner import evaluate, gather
from sparsepose.trainer.models.train import TrainOptions, train


@pytest.fixture(scope="module")
def synth_ds() -> dataset.Dataset:
    return synth.generate(subjects=3, minutes=1.0, rate=24.0, seed=5)


@pytest.fixture(scope="module")
def files(synth_ds: dataset.Dataset, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("honest")
    full = dataset.save(synth_ds, folder / "all.spd")
    test_only = dataset.save(synth_ds.select_trials(_trials_of(synth_ds, "synth03")), folder / "test.spd")
    model = train(synth_ds, sensor_configuration("D"), TrainOptions(kind="nns", k=20, exclude_subjects=("synth03",)))
    return {"all": full, "test": test_only, "model": save_model(model, folder / "m.spz")}


def _trials_of(ds: dataset.Dataset, subject: str) -> list[int]:
    s = ds.subject_index(subject)
    return [i for i, t in enumerate(ds.trials) if t.subject == s]


def _as_version_1(src: Path, dst: Path) -> Path:
    """The same model as a format-1 file: no baseline entry or member, version 1, hash recomputed."""
    with zipfile.ZipFile(src) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    man = json.loads(members.pop(MANIFEST))
    members = {n: d for n, d in members.items() if not n.startswith("baseline/")}
    del man["baseline"]
    man["version"] = 1
    arrays = {n: np.load(io.BytesIO(d)) for n, d in members.items()}
    man["content_hash"] = hash_content(man, arrays)
    with zipfile.ZipFile(dst, "w") as zf:
        zf.writestr(MANIFEST, json.dumps(man))
        for n, d in members.items():
            zf.writestr(n, d)
    return dst


def test_model_stores_the_mean_pose_of_its_training_frames(synth_ds: dataset.Dataset, files: dict[str, Path]) -> None:
    model = load_model(files["model"])
    assert model.baseline is not None
    assert model.baseline.fitted_on == ("synth01", "synth02")
    train_trials = [i for i in range(len(synth_ds.trials)) if i not in set(_trials_of(synth_ds, "synth03"))]
    assert model.baseline.frames == synth_ds.select_trials(train_trials).frames
    independent = MeanPoseModel.fit(synth_ds.select_trials(train_trials).quat, model.config)
    np.testing.assert_allclose(model.baseline.rel, independent.mean_rel, atol=1e-6)
    assert np.allclose(model.baseline.rel[0], [1, 0, 0, 0])


def test_eval_on_test_subjects_only_uses_the_models_baseline(
    synth_ds: dataset.Dataset, files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """With only the test subject in --data, the old baseline was fitted on the test frames themselves."""
    assert main(["eval", str(files["model"]), "--data", str(files["test"]), "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["baseline_source"] == "model" and "warning" not in captured.err
    assert out["baseline_trained_on"] == ["synth01", "synth02"]
    test_ds = dataset.load(files["test"])
    data = gather(test_ds, list(range(len(test_ds.trials))))
    model = load_model(files["model"])
    train_trials = [i for i in range(len(synth_ds.trials)) if i not in set(_trials_of(synth_ds, "synth03"))]
    honest, _ = evaluate(MeanPoseModel.fit(synth_ds.select_trials(train_trials).quat, model.config), data)
    peeking, _ = evaluate(MeanPoseModel.fit(test_ds.quat, model.config), data)
    got = out["baseline"]["joint_position_error_cm"]["mean"]
    assert got == pytest.approx(honest.position_summary()["mean"], abs=1e-3)
    # the fitted-on-the-answers baseline is a different (and here better-looking) number
    assert abs(got - peeking.position_summary()["mean"]) > 1e-3
    # the same on the full dataset: the test subject's frames no longer matter
    assert main(["eval", str(files["model"]), "--data", str(files["all"]), "--subject", "synth03", "--json"]) == 0
    full = json.loads(capsys.readouterr().out)
    assert full["baseline"]["joint_position_error_cm"]["mean"] == pytest.approx(got, abs=1e-9)


def test_version_1_file_loads_and_falls_back_with_a_warning(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    old = _as_version_1(files["model"], tmp_path / "v1.spz")
    model = load_model(old)
    assert model.baseline is None
    assert main(["eval", str(old), "--data", str(files["all"]), "--subject", "synth03", "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["baseline_source"] == ["synth01", "synth02"]
    assert "warning:" in captured.err and "format version 2" in captured.err
    assert "seen the answers" not in captured.err
    assert main(["eval", str(old), "--data", str(files["test"])]) == 0
    captured = capsys.readouterr()
    assert "seen the answers" in captured.err and "fitted on" in captured.out


def test_for_model_names_its_source(synth_ds: dataset.Dataset, files: dict[str, Path], tmp_path: Path) -> None:
    model = load_model(files["model"])
    test = _trials_of(synth_ds, "synth03")
    base = for_model(model, synth_ds, test)
    assert base.source == "model" and base.warnings == []
    old = for_model(load_model(_as_version_1(files["model"], tmp_path / "v1.spz")), synth_ds, test)
    assert old.source == ["synth01", "synth02"] and len(old.warnings) == 1


def test_bad_baseline_member_is_a_clear_error(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with zipfile.ZipFile(files["model"]) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    man = json.loads(members.pop(MANIFEST))
    buf = io.BytesIO()
    np.save(buf, np.zeros((5, 4), dtype=np.float32))
    members["baseline/mean_pose.npy"] = buf.getvalue()
    arrays = {n: np.load(io.BytesIO(d)) for n, d in members.items()}
    man["content_hash"] = hash_content(man, arrays)
    bad = tmp_path / "bad.spz"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr(MANIFEST, json.dumps(man))
        for n, d in members.items():
            zf.writestr(n, d)
    assert main(["eval", str(bad), "--data", str(files["all"])]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "baseline mean pose" in err and "Traceback" not in err
