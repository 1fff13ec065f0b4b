"""Prototype inputs tuned through eqs. 1–3 (``--nns-tune-epochs``, research): the loss is eq. 2's,
tuning lowers it on the database, keeps unit quaternions, and the learner refits the outputs."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.core import nns, toy
from sparsepose.core import quaternion as qt
from sparsepose.core.body import sensor_configuration
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.models import fitted_outputs, nns_recipe_cv, prototypes, tuned_prototypes
from sparsepose.trainer.models.train import TrainOptions, train


def _database(n: int = 2000, s: int = 3, o: int = 2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    feats = qt.from_axis_angle(rng.standard_normal((n, s, 3)), rng.uniform(0, 1.2, (n, s)))
    outs = qt.canonical(qt.multiply(feats[:, :o], feats[:, 1 : o + 1]))
    return feats.astype(np.float32), outs.astype(np.float32)


def _loss(feats: np.ndarray, outs: np.ndarray, pin: np.ndarray, pout: np.ndarray, k: int) -> float:
    pred = nns.predict(feats, nns.as_database(pin), pout, k)
    return float((1.0 - np.abs((pred * outs).sum(-1))).mean())


def test_the_training_loss_is_eq2s_error() -> None:
    import torch

    feats, outs = _database(n=300)
    pin, pout, _ = prototypes.select(feats, outs, 32, seed=0)
    loss = tuned_prototypes._loss(torch.tensor(feats), torch.tensor(outs), torch.tensor(pin), torch.tensor(pout), 8)
    assert float(loss) == pytest.approx(_loss(feats, outs, pin, pout, 8), rel=1e-3, abs=1e-6)


def test_tuning_lowers_the_database_loss_and_keeps_unit_quaternions() -> None:
    feats, outs = _database()
    pin, pout, _ = prototypes.select(feats, outs, 48, seed=1)
    fitted, _ = fitted_outputs.fit(feats, outs, pin, pout, 10, 0.3)
    tin, tout, info = tuned_prototypes.tune(feats, outs, pin, fitted, 10, epochs=8, seed=0, lr=3e-3)
    assert tin.shape == pin.shape and tout.shape == pout.shape
    assert np.allclose(np.linalg.norm(tin, axis=-1), 1.0, atol=1e-5)
    assert _loss(feats, outs, tin, tout, 10) < 0.9 * _loss(feats, outs, pin, fitted, 10)
    assert info["loss_per_epoch"][-1] < info["loss_per_epoch"][0] and info["mean_input_moved_deg"] > 0.1
    same = tuned_prototypes.tune(feats, outs, pin, fitted, 10, epochs=0)
    assert np.array_equal(same[0], pin) and same[2] == {"epochs": 0}
    with pytest.raises(SparseposeError, match="epochs must not be negative"):
        tuned_prototypes.tune(feats, outs, pin, fitted, 10, epochs=-1)


def test_the_learner_tunes_then_refits_and_refuses_tuning_without_the_fit() -> None:
    ds = toy.generate(subjects=2, frames_per_subject=200)
    cfg = sensor_configuration("D")
    base = TrainOptions(kind="nns", prototypes=24, k=6, nns_fit_ridge=1.0)
    tuned = train(ds, cfg, TrainOptions(**{**base.__dict__, "nns_tune_epochs": 2}))
    plain = train(ds, cfg, base)
    for half_t, half_p in zip(tuned.halves.values(), plain.halves.values(), strict=True):
        assert not np.array_equal(half_t.prototype_inputs, half_p.prototype_inputs)
        assert np.allclose(np.linalg.norm(half_t.prototype_inputs, axis=-1), 1.0, atol=1e-5)
    with pytest.raises(SparseposeError, match="needs --nns-fit-ridge"):
        train(ds, cfg, TrainOptions(kind="nns", prototypes=24, k=6, nns_tune_epochs=2))
    assert nns_recipe_cv.candidate("t2+incl+f1+g5").tune_epochs == 5
