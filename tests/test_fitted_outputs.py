"""Prototype outputs fitted by ridge least squares (``--nns-fit-ridge``): the solve, its limits, the
learner option, and the device running a fitted model bit-exactly."""

from __future__ import annotations

import json
from pathlib import Path

import link_fixtures as lf
import numpy as np
import pytest

from sparsepose.core import nns, toy
from sparsepose.core import quaternion as qt
from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import load
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import load_model, save_model
from sparsepose.host import verify as V
from sparsepose.trainer.models import fitted_outputs, nns_recipe_cv, prototypes, recipes
from sparsepose.trainer.models.train import TrainOptions, train


def _database(n: int = 3000, s: int = 3, o: int = 2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Features near the identity and outputs a smooth function of them (a database to fit)."""
    rng = np.random.default_rng(seed)
    axis = rng.standard_normal((n, s, 3))
    feats = qt.from_axis_angle(axis, rng.uniform(0, 1.2, (n, s)))
    outs = qt.canonical(qt.multiply(feats[:, :o], feats[:, 1 : o + 1]))
    return feats.astype(np.float32), outs.astype(np.float32)


def _eq2_error_deg(feats: np.ndarray, outs: np.ndarray, pin: np.ndarray, pout: np.ndarray, k: int) -> float:
    pred = nns.predict(feats, nns.as_database(pin), pout, k)
    dots = np.abs((pred * outs).sum(axis=-1)).clip(0, 1)
    return float(np.degrees(2 * np.arccos(dots)).mean())


def test_the_fit_lowers_the_database_error_and_a_large_ridge_gives_the_cluster_means() -> None:
    feats, outs = _database()
    pin, pout, _ = prototypes.select(feats, outs, 64, seed=1)
    before = _eq2_error_deg(feats, outs, pin, pout, 10)
    fitted, info = fitted_outputs.fit(feats, outs, pin, pout, 10, 0.1)
    assert fitted.shape == pout.shape and np.allclose(np.linalg.norm(fitted, axis=-1), 1.0, atol=1e-5)
    after = _eq2_error_deg(feats, outs, pin, fitted, 10)
    assert after < 0.8 * before, (before, after)  # the blur of averaging 10 clusters is removed
    assert info["mean_moved_deg"] > 0.5
    held_out, held_truth = _database(seed=1)
    assert _eq2_error_deg(held_out, held_truth, pin, fitted, 10) < _eq2_error_deg(held_out, held_truth, pin, pout, 10)
    stiff, info = fitted_outputs.fit(feats, outs, pin, pout, 10, 1e6)
    assert info["max_moved_deg"] < 0.05 and np.allclose(np.abs((stiff * pout).sum(-1)), 1.0, atol=1e-6)


def test_gram_matches_the_dense_product() -> None:
    rng = np.random.default_rng(3)
    idx = np.stack([rng.choice(12, 4, replace=False) for _ in range(50)])
    w = rng.random((50, 4))
    dense = np.zeros((50, 12))
    dense[np.arange(50)[:, None], idx] = w
    assert np.allclose(fitted_outputs.gram(idx, w, 12), dense.T @ dense)


@pytest.mark.parametrize("ridge", [0.0, -1.0, float("nan"), float("inf")])
def test_a_ridge_that_is_not_a_positive_number_is_refused(ridge: float) -> None:
    feats, outs = _database(200)
    with pytest.raises(SparseposeError, match="positive number"):
        fitted_outputs.fit(feats, outs, feats[:8], outs[:8], 4, ridge)


def test_training_option_fits_the_table_and_needs_prototypes() -> None:
    ds = toy.generate(subjects=2, frames_per_subject=300, seed=4)
    cfg = sensor_configuration("D")
    plain = train(ds, cfg, TrainOptions(kind="nns", prototypes=32, k=8, seed=2))
    fit = train(ds, cfg, TrainOptions(kind="nns", prototypes=32, k=8, seed=2, nns_fit_ridge=0.3))
    for half, hm in fit.halves.items():
        ref = plain.halves[half]
        if hm.prototype_outputs is None or hm.prototype_outputs.shape[1] == 0:
            continue
        assert np.array_equal(hm.prototype_inputs, ref.prototype_inputs)  # the same prototypes
        assert not np.allclose(hm.prototype_outputs, ref.prototype_outputs)  # other outputs
        assert fit.meta["halves"][half]["output_fit"]["ridge"] == 0.3
    with pytest.raises(SparseposeError, match="pruned NNS"):
        train(ds, cfg, TrainOptions(kind="nns", k=8, nns_fit_ridge=0.3))


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return lf.shared_folder(tmp_path_factory)


def test_device_runs_a_fitted_tilted_motion_model_bit_exact(folder: Path) -> None:
    """The fit only changes table values: the in-process device answers as the golden model, also
    for motion features whose past frames carry their frame's tilt, with the pelvis inclination."""
    path = folder / "tiny-nns-motion-tilt-fit-D.spz"
    ds = load(lf.tiny_dataset(folder))
    opts = TrainOptions(
        kind="nns-motion",
        prototypes=64,
        k=8,
        seed=1,
        pelvis_inclination=True,
        nns_tilt_copies=1,
        nns_fit_ridge=1.0,
        exclude_subjects=lf.HELD_OUT,
    )
    save_model(train(ds, sensor_configuration("D"), opts), path)
    model = load_model(path)
    assert model.meta["halves"]["upper"]["database"] == 2 * model.meta["training_frames"]
    trial = V.load_check_frames(model, str(lf.tiny_dataset(folder)), 50)
    c = lf.inproc_client(path, folder)
    try:
        r = V.verify(c, model, trial, pings=1, smooth=True)
    finally:
        c.close()
    assert r["passed"] and r["bit_exact"] and r["stream"]["bit_exact"], r["failures"]


def test_tilted_copies_keep_each_sensors_motion_angle() -> None:
    """A tilted copy's past frame is tilted by its frame's rotation: the pelvis's rotation over Δ is
    conjugated (same angle), the other sensors' is unchanged (they keep their world orientations)."""
    ds = toy.generate(subjects=2, frames_per_subject=200, seed=5)
    cfg = sensor_configuration("D")
    n = ds.frames
    opts = TrainOptions(kind="nns-motion", prototypes=10 * n, k=4, nns_tilt_copies=1, seed=3)
    model = train(ds, cfg, opts)
    for hm in model.halves.values():
        if hm.prototype_inputs is None or hm.n_motion == 0:
            continue
        motion = np.asarray(hm.prototype_inputs[:, -hm.n_motion :], dtype=np.float64)
        assert len(motion) == 2 * n  # the whole database: the frames, then their tilted copy
        angle = 2 * np.arccos(np.abs(motion[..., 0]).clip(0, 1))
        assert np.allclose(angle[:n], angle[n:], atol=2e-3)


def test_research_tool_measures_a_fitted_tilted_motion_recipe(folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    argv = ["--data", str(lf.tiny_dataset(folder)), "--prototypes", "16", "--k", "4", "--folds", lf.HELD_OUT[0]]
    assert nns_recipe_cv.main([*argv, "--fixed", "t1+incl+f1+m0.1", "--smooth", "--out", str(out)]) == 0
    (fold,) = json.loads(out.read_text())["folds"]
    assert set(fold["outer"]) == {"paper", "t1+incl+f1+m0.1"}
    assert all(np.isfinite(v["cm"]) and "smoothed" in v for v in fold["outer"].values())


def test_fit_learners_and_their_defaults() -> None:
    fit, motion = recipes.resolve("nns-fit"), recipes.resolve("nns-motion-fit")
    for lr in (fit, motion):
        assert lr.kind == "nns" and lr.pelvis_inclination and lr.nns_tilt_copies == 2
        assert lr.nns_fit_ridge == "auto" and lr.default_prototypes == 1024
    assert fit.motion_delta_s is None and motion.motion_delta_s == 0.1
    assert recipes.resolve("best") is motion  # the most accurate deployable learner (beyond-paper.md section 13)


def test_auto_ridge_is_chosen_on_held_out_subjects() -> None:
    ds = toy.generate(subjects=4, frames_per_subject=300, seed=4)
    model = train(ds, sensor_configuration("D"), TrainOptions(kind="nns-fit", prototypes=32, k=8))
    fit = model.meta["halves"]["upper"]["output_fit"]
    inner = fit["selection"]["inner_error_deg"]
    assert set(inner) == {str(v) for v in fitted_outputs.RIDGE_GRID}
    assert fit["ridge"] == fit["selection"]["chosen"] == min(fitted_outputs.RIDGE_GRID, key=lambda v: inner[str(v)])
    feats, outs = _database(400)
    lam, info = fitted_outputs.select_ridge(feats, outs, np.zeros(400), 4, lambda f, o: (f[:16], o[:16]))
    assert lam == 1.0 and "one training subject" in info["note"]


def test_command_line_option(folder: Path, tmp_path: Path, capsys) -> None:
    from sparsepose.cli import main

    data, out = str(lf.tiny_dataset(folder)), str(tmp_path / "m.spz")
    argv = ["train", "--data", data, "--config", "D", "--learner", "nns", "--prototypes", "16", "--out", out]
    assert main([*argv, "--nns-fit-ridge", "auto"]) == 0
    assert "selection" in load_model(out).meta["halves"]["upper"]["output_fit"]
    assert main([*argv, "--nns-fit-ridge", "0.5", "--force"]) == 0
    assert load_model(out).meta["halves"]["upper"]["output_fit"]["ridge"] == 0.5
    capsys.readouterr()
    assert main([*argv, "--nns-fit-ridge", "-1", "--force"]) == 2
    assert "--nns-fit-ridge" in capsys.readouterr().err
    assert main([*argv[:-6], "--learner", "nns", "--nns-fit-ridge", "1", "--out", out, "--force"]) == 2
    assert "pruned NNS" in capsys.readouterr().err
    assert main([*argv[:-6], "--learner", "mlp", "--nns-fit-ridge", "1", "--out", out, "--force"]) == 2
    assert "applies to the nns learners" in capsys.readouterr().err
