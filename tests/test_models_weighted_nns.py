"""The NNS with feature weights and motion features, and its nested-CV tool."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sparsepose.core import nns, toy
from sparsepose.core import quaternion as qt
from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import save
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.models import nns_cv
from sparsepose.trainer.models.temporal import MotionSpec
from sparsepose.trainer.models.weighted_nns import FeatureWeights, build, database_bytes, predict_weighted, prune


@pytest.fixture(scope="module")
def ds():
    return toy.generate(subjects=3, frames_per_subject=200, seed=6)


def _quats(shape: tuple[int, ...], seed: int) -> np.ndarray:
    return qt.canonical(qt.from_rotvec(np.random.default_rng(seed).normal(scale=0.7, size=shape + (3,))))


def test_unit_weights_are_the_papers_eq1() -> None:
    protos, outs, query = _quats((300, 3), 1), _quats((300, 4), 2), _quats((25, 3), 3)
    db = nns.as_database(protos)
    (ours,) = predict_weighted(query, db, outs.astype(np.float32), 7, [np.ones(3)])
    np.testing.assert_allclose(ours, nns.predict(query, db, outs.astype(np.float32), 7), atol=1e-5)


def test_a_zero_weight_ignores_its_feature_and_weights_change_the_neighbours() -> None:
    protos, outs, query = _quats((300, 3), 4), _quats((300, 4), 5), _quats((25, 3), 6)
    db = nns.as_database(protos)
    zero, two = predict_weighted(query, db, outs.astype(np.float32), 7, [np.array([1.0, 1.0, 0.0]), np.ones(3)])
    np.testing.assert_allclose(zero, nns.predict(query[:, :2], nns.as_database(protos[:, :2]), outs, 7), atol=1e-5)
    assert not np.allclose(zero, two)


def test_feature_weight_vector() -> None:
    np.testing.assert_array_equal(FeatureWeights((2.0,), 0.5).vector(2, 3), [2.0, 1.0, 0.5, 0.5, 0.5])
    np.testing.assert_array_equal(FeatureWeights().vector(2, 0), [1.0, 1.0])


def test_motion_database_and_stillness_at_the_trial_start(ds) -> None:
    model = build(ds, sensor_configuration("D"), MotionSpec((0.1,)), k=5)
    lower = model.halves["lower"]
    assert lower.prototype_inputs.shape[1:] == (2 + 3, 4)  # 2 orientations, 3 sensors' motion
    t = ds.trials[0]
    world = np.asarray(ds.quat[t.start : t.stop], dtype=np.float64)
    a, b = model.predict_trial_many(world, [FeatureWeights(), FeatureWeights(motion=4.0)], quantized=True)
    assert a.shape == (len(world), 23, 4) and not np.allclose(a, b)
    np.testing.assert_allclose(a[:1], model.predict_trial(world[:1], FeatureWeights(), quantized=True), atol=1e-6)
    # the strided rows are the same predictions as the full trial's
    (every3,) = model.predict_trial_many(world, [FeatureWeights()], quantized=True, rows=slice(None, None, 3))
    np.testing.assert_allclose(every3, a[::3], atol=1e-6)


def test_parse_orientation() -> None:
    assert nns_cv.parse_orientation("1:2") == (1.0, 2.0)
    for bad in ("", "a", "1:0"):
        with pytest.raises(SparseposeError):
            nns_cv.parse_orientation(bad)


def test_nested_cv_tool(ds, tmp_path) -> None:
    data = save(ds, tmp_path / "toy.spd")
    out = tmp_path / "r.json"
    argv = ["--data", str(data), "--k", "5", "--inner-folds", "2", "--folds", ds.subjects[0], "--out", str(out)]
    assert (
        nns_cv.main([*argv, "--motion", "none,0.1", "--motion-weights", "1,4", "--orientation-weights", "1:1,2:1"]) == 0
    )
    r = json.loads(out.read_text())
    (fold,) = r["folds"]
    assert len(fold["inner_cm"]) == 2 + 2 * 2
    assert fold["chosen"] == min(fold["inner_cm"], key=fold["inner_cm"].get)
    assert fold["outer"]["paper"]["candidate"] == "none o=1"
    assert r["pooled_cm"]["paper"] > 0 and r["pooled_baseline_cm"] > 0

    # the finished run's choices, remeasured with a pruned database
    pruned = tmp_path / "p.json"
    reuse = ["--data", str(data), "--folds", ds.subjects[0], "--reuse", str(out)]
    reuse += ["--prototypes", "16", "--k-pruned", "3"]
    fixed = ["--data", str(data), "--folds", ds.subjects[0], "--fixed", "0.1 o=2:1 m=4"]
    fixed += ["--out", str(tmp_path / "f.json")]
    assert nns_cv.main(fixed) == 0
    ff = json.loads((tmp_path / "f.json").read_text())["folds"][0]
    assert ff["chosen"] == "0.1 o=2:1 m=4" and ff["outer"]["chosen"]["candidate"] == "0.1 o=2:1 m=4"
    assert nns_cv.main([*fixed[:-2], "--fixed", "0.1 m=4", "--out", str(tmp_path / "g.json")]) == 2
    assert nns_cv.main([*reuse, "--out", str(pruned)]) == 0
    rp = json.loads(pruned.read_text())
    assert rp["folds"][0]["chosen"] == fold["chosen"]
    sizes = {c: rp["folds"][0]["outer"][c]["database_bytes"] for c in ("paper", "chosen")}
    assert sizes["chosen"] >= sizes["paper"] > 0  # motion features add bytes per prototype


def test_label_round_trip_and_pruning(ds) -> None:
    for text, w in (("none", FeatureWeights()), ("sensor:0.1", FeatureWeights((2.0, 1.0), 0.5))):
        assert nns_cv.parse_label(nns_cv.label(text, w)) == (text, w if text != "none" else FeatureWeights())
    model = build(ds, sensor_configuration("D"), MotionSpec((0.1,)), k=5)
    small = prune(model, 16, 3)
    lower = small.halves["lower"]
    assert lower.prototype_inputs.shape == (16, 5, 4) and lower.prototype_outputs.shape[0] == 16
    assert small.k == 3
    n_out = {h: len(m.layout.outputs) for h, m in small.halves.items()}
    n_in = {h: m.prototype_inputs.shape[1] for h, m in small.halves.items()}
    assert database_bytes(small) == sum(2 * 16 * 4 * (n_in[h] + n_out[h]) for h in small.halves)


def test_rational_weights_are_repeated_features_of_the_unweighted_eq1() -> None:
    """w = (1, 1, ½, ½, ½) gives the paper's eq. 1 over (o1, o1, o2, o2, m1, m2, m3) (docs/learners.md)."""
    protos, outs, query = _quats((400, 5), 7), _quats((400, 3), 8), _quats((30, 5), 9)
    (ours,) = predict_weighted(query, nns.as_database(protos), outs, 9, [np.array([1.0, 1.0, 0.5, 0.5, 0.5])])
    rep = [0, 0, 1, 1, 2, 3, 4]
    paper = nns.predict(query[:, rep], nns.as_database(protos[:, rep]), outs.astype(np.float32), 9)
    np.testing.assert_allclose(ours, paper, atol=1e-5)
