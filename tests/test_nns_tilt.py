"""The ``nns-tilt`` learner: the paper's NNS with the pelvis inclination as a feature and pelvis-tilted
copies of the training frames in its database (a standard ``nns`` model file), end to end on the
in-process device (bit-exact, also through the stream smoother), and its nested-CV research tool.
"""

from __future__ import annotations

import json
from pathlib import Path

import link_fixtures as lf
import numpy as np
import pytest

from sparsepose.codegen import golden
from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import load
from sparsepose.core.modelfile import load_model, save_model
from sparsepose.host import verify as V
from sparsepose.trainer.models import nns_recipe_cv, recipes
from sparsepose.trainer.models.train import TrainOptions, train


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return lf.shared_folder(tmp_path_factory)


@pytest.fixture(scope="module")
def model_path(folder: Path) -> Path:
    path = folder / "tiny-nns-tilt-D.spz"
    if not path.exists():
        ds = load(lf.tiny_dataset(folder))
        opts = TrainOptions(kind="nns-tilt", prototypes=64, seed=1, exclude_subjects=lf.HELD_OUT)
        save_model(train(ds, sensor_configuration("D"), opts), path)
    return path


def test_learner_defaults() -> None:
    lr = recipes.resolve("nns-tilt")
    assert lr.kind == "nns" and lr.pelvis_inclination and lr.nns_tilt_copies == 2
    assert lr.default_prototypes == 1024 and "nns-tilt" in recipes.learner_names()


def test_model_has_the_inclination_and_a_doubled_database(model_path: Path) -> None:
    m = load_model(model_path)
    assert m.kind == "nns" and m.pelvis_inclination
    assert m.meta["learner"] == "nns-tilt" and m.meta["options"]["nns_tilt_copies"] == 2
    upper = m.meta["halves"]["upper"]
    assert upper["database"] == 3 * m.meta["training_frames"]  # the frames and two tilted copies
    assert upper["k"] == 20 and upper["pruning"]["prototypes"] == 64
    plain = train(
        load(lf.tiny_dataset(model_path.parent)),
        sensor_configuration("D"),
        TrainOptions(kind="nns", prototypes=64, k=20, seed=1, exclude_subjects=lf.HELD_OUT),
    )
    assert not plain.pelvis_inclination and plain.meta["halves"]["upper"]["database"] == m.meta["training_frames"]


def test_device_runs_it_bit_exact_with_and_without_the_smoother(model_path: Path, folder: Path) -> None:
    im = golden.integer_model(load_model(model_path))
    assert all(h.inclination for h in im.halves)
    trial = V.load_check_frames(load_model(model_path), str(lf.tiny_dataset(folder)), 50)
    c = lf.inproc_client(model_path, folder)
    try:
        r = V.verify(c, load_model(model_path), trial, pings=1, smooth=True)
    finally:
        c.close()
    assert r["passed"] and r["bit_exact"] and r["stream"]["bit_exact"] and r["stream"]["smoothed"], r["failures"]


def test_nested_tool_chooses_on_inner_folds(folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    argv = ["--data", str(lf.tiny_dataset(folder)), "--prototypes", "16", "--k", "4", "--inner-folds", "2"]
    argv += ["--folds", lf.HELD_OUT[0], "--outer-all", "--out", str(out)]
    assert nns_recipe_cv.main(argv) == 0
    r = json.loads(out.read_text())
    (fold,) = r["folds"]
    assert set(fold["inner_cm"]) == set(nns_recipe_cv.DEFAULT_CANDIDATES)
    assert fold["chosen"] == min(fold["inner_cm"], key=fold["inner_cm"].get)
    assert fold["outer"]["nested"]["cm"] == fold["outer"][fold["chosen"]]["cm"]
    assert all(np.isfinite(v["cm"]) for v in fold["outer"].values())


def test_fixed_recipe_with_the_smoother(folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "f.json"
    argv = ["--data", str(lf.tiny_dataset(folder)), "--prototypes", "16", "--k", "4", "--fixed", "t1+incl"]
    argv += ["--folds", lf.HELD_OUT[0], "--smooth", "--out", str(out)]
    assert nns_recipe_cv.main(argv) == 0
    r = json.loads(out.read_text())
    assert set(r["folds"][0]["outer"]) == {"paper", "t1+incl"} and r["folds"][0]["inner_cm"] == {}
    sm = r["smoothed_pooled_jitter_m_s3"]
    assert set(sm) == {"paper", "t1+incl"}
    assert sm["paper"] < r["pooled_jitter_m_s3"]["paper"]  # the smoother lowers the jitter
    assert r["smoothed2_pooled_jitter_m_s3"]["paper"] < sm["paper"]  # its second filter lowers it again


def test_nested_tool_refuses_unknown_candidates(folder: Path, tmp_path: Path, capsys) -> None:
    argv = ["--data", str(lf.tiny_dataset(folder)), "--candidates", "paper,t2+wide", "--out", str(tmp_path / "r")]
    assert nns_recipe_cv.main(argv) == 2
    assert "step 'wide' is not incl, tN" in capsys.readouterr().err
    argv[3] = "t1,incl"
    assert nns_recipe_cv.main(argv) == 2
    assert "must include paper" in capsys.readouterr().err


SMALL = {"hidden": (16, 8), "max_epochs": 3, "qat_epochs": 1, "prototypes": 64, "k": 8, "seed": 1}


def test_pair_with_inclination_gives_it_to_the_nns_only(folder: Path) -> None:
    """``mlp+nns --pelvis-inclination``: the NNS member reads the inclination, the MLP member is the
    plain pair's MLP with zero weights for the inclination's four inputs (the same answers)."""
    ds = load(lf.tiny_dataset(folder))
    cfg = sensor_configuration("D")
    incl = train(ds, cfg, TrainOptions(kind="mlp+nns", pelvis_inclination=True, exclude_subjects=lf.HELD_OUT, **SMALL))
    plain = train(ds, cfg, TrainOptions(kind="mlp+nns", exclude_subjects=lf.HELD_OUT, **SMALL))
    assert incl.pelvis_inclination and not plain.pelvis_inclination
    for half in ("upper", "lower"):
        a, b = incl.halves[half], plain.halves[half]
        if not a.layers:
            continue
        w = a.layers[0].weight
        assert w.shape[1] == 4 * a.layout.n_features == b.layers[0].weight.shape[1] + 4
        assert not w[:, -4:].any()
        np.testing.assert_array_equal(w[:, :-4], b.layers[0].weight)
        for la, lb in zip(a.layers[1:], b.layers[1:], strict=True):
            np.testing.assert_array_equal(la.weight, lb.weight)
        np.testing.assert_array_equal(a.input_ref[:-1], b.input_ref)
        assert a.prototype_inputs is not None and a.prototype_inputs.shape[1] == a.layout.n_features  # NNS: incl.
    path = folder / "tiny-mlp+nns-incl-D.spz"
    save_model(incl, path)
    trial = V.load_check_frames(load_model(path), str(lf.tiny_dataset(folder)), 40)
    c = lf.inproc_client(path, folder)
    try:
        r = V.verify(c, load_model(path), trial, pings=1)
    finally:
        c.close()
    assert r["passed"] and r["bit_exact"], r["failures"]
