"""The ``nns-motion`` learner: motion spec, training samples (device rule), model file v3, eval."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.core import modelfile, toy
from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import save
from sparsepose.core.errors import SparseposeError
from sparsepose.core.motion import MotionFeatures, past_rows
from sparsepose.trainer.evaluate.runner import gather, past_inputs, predict_all, sensed_inputs
from sparsepose.trainer.models import nns_motion
from sparsepose.trainer.models.train import TrainOptions, train


@pytest.fixture(scope="module")
def ds():
    return toy.generate(subjects=3, frames_per_subject=200, rate=30.0, seed=4)


@pytest.fixture(scope="module")
def model(ds):
    opts = TrainOptions(kind="nns-motion", prototypes=48, k=6, exclude_subjects=("toy2",))
    return train(ds, sensor_configuration("D"), opts)


def test_delta_frames_round_half_up_in_integers() -> None:
    m = MotionFeatures(0.1)
    assert [m.frames(r) for r in (30, 30.0, 25, 60, 84, 85, 1)] == [3, 3, 3, 6, 8, 9, 1]  # 2.5 -> 3, 8.5 -> 9
    assert MotionFeatures(0.05).frames(30) == 2  # 1.5 -> 2 (not Python's round-half-even)
    assert MotionFeatures(0.001).frames(30) == 1  # at least one frame
    assert MotionFeatures(0.1).frames(29.97) == 3
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(SparseposeError, match="motion Δ"):
            MotionFeatures(bad)
    with pytest.raises(SparseposeError, match="motion frame"):
        MotionFeatures(0.1, "pelvis")


def test_past_rows_clamp_to_each_trial_start() -> None:
    got = past_rows([(0, 4), (4, 9)], 10, 2)
    assert got.tolist() == [0, 0, 0, 1, 4, 4, 4, 5, 6, 9]  # row 9 is in no trial: its own past


def test_training_samples_follow_the_device_rule(ds) -> None:
    motion = MotionFeatures(0.1)
    t = ds.trials[1]
    frames = np.arange(t.start, t.start + 6)
    past = nns_motion.past_world(ds, frames, motion)
    want = ds.quat[[t.start, t.start, t.start, t.start, t.start + 1, t.start + 2]]
    np.testing.assert_array_equal(past, want)


def test_model_has_motion_features(model) -> None:
    assert model.kind == "nns" and model.motion == MotionFeatures(0.1)
    assert model.meta["learner"] == "nns-motion"
    for hm in model.halves.values():
        n_in = len(hm.layout.inputs)
        assert hm.n_motion == n_in
        assert hm.prototype_inputs.shape == (48, hm.layout.n_features + n_in, 4)
        assert hm.k == 6


def test_default_prototypes_and_k(ds) -> None:
    opts = TrainOptions(kind="nns-motion", exclude_subjects=("toy2",))
    m = train(ds, sensor_configuration("D"), opts)
    # 400 training frames < 1024 prototypes: k-means keeps at most the frames; k = 20
    assert all(h.k == 20 for h in m.halves.values())
    assert m.meta["options"]["prototypes"] == 1024


def test_zero_motion_is_past_equals_now(model, ds) -> None:
    world = np.asarray(ds.quat[:50])
    np.testing.assert_allclose(model.predict(world), model.predict(world, world), atol=1e-12)
    moved = model.predict(world, np.asarray(ds.quat[10:60]))
    assert not np.allclose(moved, model.predict(world))  # motion changes the neighbours


def test_file_round_trip_is_version_3_and_plain_models_stay_2(model, ds, tmp_path: Path) -> None:
    path = modelfile.save_model(model, tmp_path / "m.spz")
    manifest = modelfile.read_manifest(path)
    assert manifest["version"] == 3 and manifest["motion"]["delta_s"] == 0.1
    assert manifest["halves"]["upper"]["motion_segments"][0] == "Pelvis"
    back = modelfile.load_model(path)
    assert back.motion == model.motion
    world = np.asarray(ds.quat[:40])
    past = np.asarray(ds.quat[5:45])
    np.testing.assert_allclose(back.predict(world, past), model.predict(world, past), atol=1e-6)
    plain = train(ds, sensor_configuration("D"), TrainOptions(kind="nns", prototypes=16, k=4))
    assert modelfile.read_manifest(modelfile.save_model(plain, tmp_path / "p.spz"))["version"] == 2


def test_an_old_reader_refuses_a_motion_file(model, tmp_path: Path, monkeypatch) -> None:
    path = modelfile.save_model(model, tmp_path / "m.spz")
    monkeypatch.setattr(modelfile, "READABLE_VERSIONS", (1, 2))  # a sparsepose before version 3
    with pytest.raises(SparseposeError, match="version 3 is not supported"):
        modelfile.load_model(path)


def test_a_v3_file_without_motion_is_refused(model, tmp_path: Path) -> None:
    src = modelfile.save_model(model, tmp_path / "m.spz")
    manifest, arrays = modelfile.to_manifest(model)
    del manifest["motion"]
    manifest["content_hash"] = modelfile.hash_content(manifest, arrays)
    bad = tmp_path / "bad.spz"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = json.dumps(manifest).encode() if item.filename == "model.json" else zin.read(item)
            zout.writestr(item, data)
    with pytest.raises(SparseposeError, match="without a motion entry"):
        modelfile.load_model(bad)


def test_motion_delta_only_for_motion_learners(ds) -> None:
    with pytest.raises(SparseposeError, match="--motion-delta applies"):
        train(ds, sensor_configuration("D"), TrainOptions(kind="nns", motion_delta_s=0.1))
    with pytest.raises(SparseposeError, match="no --mix"):
        train(ds, sensor_configuration("D"), TrainOptions(kind="nns-motion", prototypes=8), mix=[ds])


def test_eval_feeds_each_trial_its_own_past(model, ds) -> None:
    data = gather(ds, [4, 5])
    inputs = sensed_inputs(data, model.config)
    past = past_inputs(model, inputs, data)
    assert past is not None
    got = predict_all(model, inputs, chunk=37, past=past)
    for a, b in data.segments:  # per trial, frame by frame with the device rule
        rows = [max(t - 3, a) for t in range(a, b)]
        np.testing.assert_allclose(got[a:b], model.predict(inputs[a:b], inputs[rows]), atol=1e-12)


def test_cli_train_and_eval(ds, tmp_path: Path, capsys) -> None:
    data = save(ds, tmp_path / "toy.spd")
    out = tmp_path / "m.spz"
    args = ["train", "--data", str(data), "--learner", "nns-motion", "--config", "D", "--exclude-subject", "toy2"]
    assert main(args + ["--prototypes", "32", "--k", "4", "--motion-delta", "0.2", "--out", str(out)]) == 0
    assert modelfile.load_model(out).motion == MotionFeatures(0.2)
    capsys.readouterr()
    assert main(["eval", str(out), "--data", str(data), "--subject", "toy2", "--json", "--fake-quant"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["baseline_source"] == "model" and res["fake_quant"] is True
    assert res["joint_position_error_cm"]["mean"] < res["baseline"]["joint_position_error_cm"]["mean"]
    assert main(args + ["--motion-delta", "2", "--out", str(tmp_path / "x.spz")]) == 2
    assert "error:" in capsys.readouterr().err
