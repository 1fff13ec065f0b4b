"""MLP learner: trains on a tiny dataset and beats the mean pose; QAT and the integer scheme."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core import toy
from sparsepose.core.body import SEGMENT_INDEX, sensor_configuration
from sparsepose.core.features import input_quaternions, mean_pose, to_reference
from sparsepose.core.model import mlp_forward_fake_quant
from sparsepose.core.quantisation import Q_ONE, check_accumulator, quantize_q14, run_layer
from sparsepose.trainer.data.preprocess import relative_to_pelvis
from sparsepose.trainer.models.samples import validation_split
from sparsepose.trainer.models.train import TrainOptions, train

CONFIG = sensor_configuration("B")
OPTS = dict(kind="mlp", exclude_subjects=("toy3",), hidden=(32, 16), max_epochs=60, qat_epochs=15)


@pytest.fixture(scope="module")
def data():
    ds = toy.generate(subjects=4, frames_per_subject=800, seed=1)
    test = ds.select_trials(ds.trials_where(subject=3))
    return ds, test


@pytest.fixture(scope="module")
def model(data):
    return train(data[0], CONFIG, TrainOptions(**OPTS))


def _unsensed() -> list[int]:
    return [SEGMENT_INDEX[s] for h in ("upper", "lower") for s in CONFIG.outputs(h)]


def _error_deg(pred: np.ndarray, test) -> float:
    truth = relative_to_pelvis(np.asarray(test.quat, np.float64))
    cols = _unsensed()
    return float(np.degrees(qt.angle_between(pred[:, cols], truth[:, cols])).mean())


def _mean_pose_error(ds, test) -> float:
    train_rel = relative_to_pelvis(np.asarray(ds.quat[ds.frame_subject() != 3], np.float64))
    mean = np.broadcast_to(mean_pose(train_rel), (test.frames, 23, 4))
    return _error_deg(mean, test)


def test_mlp_beats_mean_pose(data, model) -> None:
    ds, test = data
    err, base = _error_deg(model.predict(test.quat), test), _mean_pose_error(ds, test)
    assert err < 0.6 * base, (err, base)
    out = model.predict(test.quat[:5])
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-9)
    np.testing.assert_allclose(out[:, 0], np.tile(qt.IDENTITY, (5, 1)))  # pelvis is the identity


def test_predict_accepts_sensed_columns_only(data, model) -> None:
    _, test = data
    full = model.predict(test.quat[:20])
    sensed = model.predict(np.asarray(test.quat[:20])[:, list(CONFIG.indices)])
    np.testing.assert_allclose(full, sensed, atol=1e-12)


def test_qat_fake_quant_error_within_ten_percent(data, model) -> None:
    _, test = data
    float_err = _error_deg(model.predict(test.quat), test)
    fq_err = _error_deg(model.predict_fake_quant(test.quat), test)
    assert fq_err <= 1.10 * float_err, (fq_err, float_err)
    info = model.meta["halves"]["upper"]
    assert info["qat"]["epochs"] >= 1 and "fake_quant_val_loss" in info


def test_fake_quant_matches_integer_layers(data, model) -> None:
    _, test = data
    hm = model.halves["upper"]
    feats = hm.features(np.asarray(test.quat[:200])).reshape(200, -1)
    layers = hm.quantized_layers()
    check_accumulator(layers)
    x = quantize_q14(feats)
    for layer in layers:
        x = run_layer(layer, x)
    emulated = mlp_forward_fake_quant(hm.layers, feats)
    # equal up to the requantisation multiplier's rounding (documented in docs/quantisation.md)
    assert np.max(np.abs(x / Q_ONE - emulated)) <= 1.0 / Q_ONE


def test_training_is_deterministic(data) -> None:
    ds, _ = data
    opts = TrainOptions(**{**OPTS, "max_epochs": 3, "qat_epochs": 1})
    a, b = train(ds, CONFIG, opts), train(ds, CONFIG, opts)
    for h in ("upper", "lower"):
        for la, lb in zip(a.halves[h].layers, b.halves[h].layers, strict=True):
            np.testing.assert_array_equal(la.weight, lb.weight)


def test_heading_augmentation_trains(data) -> None:
    ds, test = data
    m = train(ds, CONFIG, TrainOptions(**{**OPTS, "max_epochs": 5, "qat": False, "augment_heading_deg": 5.0}))
    assert m.meta["options"]["augment_heading_deg"] == 5.0
    assert np.isfinite(_error_deg(m.predict(test.quat), test))


def test_pelvis_inclination_feature(data) -> None:
    ds, test = data
    m = train(ds, CONFIG, TrainOptions(**{**OPTS, "max_epochs": 3, "qat": False, "pelvis_inclination": True}))
    hm = m.halves["lower"]
    assert hm.layout.feature_segments[-1] == "PelvisInclination"
    assert hm.layers[0].weight.shape[1] == hm.layout.n_features * 4
    feats = to_reference(input_quaternions(hm.layout, np.asarray(test.quat[:3])), hm.input_ref)
    assert feats.shape == (3, hm.layout.n_features, 4)


def test_validation_split_is_subject_wise() -> None:
    subject = np.repeat(np.arange(5), 10)
    tr, va = validation_split(subject, seed=0)
    assert set(subject[tr]).isdisjoint(subject[va]) and len(set(subject[va])) == 1
    tr, va = validation_split(np.zeros(100, int), seed=0)  # one subject: random 10 %
    assert len(va) == 10 and len(set(tr) | set(va)) == 100


def test_torch_and_numpy_fake_quantisation_are_one_implementation() -> None:
    """The trainer's torch QAT and the numpy fake quantisation evaluate the same rules
    (sparsepose.core.quantisation): in float64 they agree exactly, ties included."""
    import torch

    from sparsepose.core import fakequant
    from sparsepose.trainer.models import mlp

    rng = np.random.default_rng(5)
    w = rng.normal(scale=0.3, size=(9, 7))
    w[3] = 0.0  # a zero row: scale 1/127
    w[4, 2] = w[4].max() / 127 * 63.5  # a tie on the int8 grid
    b = rng.normal(scale=0.2, size=9)
    z = np.concatenate([rng.normal(scale=0.8, size=60), [0.5 / Q_ONE, -0.5 / Q_ONE, 1.0 + 3 / Q_ONE, -2.5]])
    wt, bt, zt = (torch.tensor(a, dtype=torch.float64) for a in (w, b, z))
    w_fq, s = mlp.fake_quant_weight(wt)
    assert np.array_equal(w_fq.numpy(), fakequant.fake_quant_weight(w))
    assert np.array_equal(mlp.fake_quant_bias(bt, s).numpy(), fakequant.fake_quant_bias(b, w))
    for hidden in (True, False):
        assert np.array_equal(mlp.fake_quant_q14(zt, hidden).numpy(), fakequant.requantize_real(z, hidden))
    assert np.array_equal(mlp.quantize_input(zt).numpy(), fakequant.fake_quant_input(z))
