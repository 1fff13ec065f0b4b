"""The combination rule of :mod:`sparsepose.trainer.models.ensemble` and the member grammar of
:mod:`sparsepose.trainer.models.ensemble_cv` (no real data, no training)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core import toy
from sparsepose.core.dataset import save
from sparsepose.core.errors import SparseposeError
from sparsepose.core.model import DenseLayer
from sparsepose.trainer.models import ensemble_cv
from sparsepose.trainer.models.ensemble import combine, mlp_data_bytes


def _unit(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return 2 * np.arccos(np.minimum(1.0, np.abs(np.sum(a * b, axis=-1))))


def test_alpha_one_returns_the_first_member_exactly() -> None:
    rng = np.random.default_rng(0)
    a, b = _unit(rng, (50, 23)), _unit(rng, (50, 23))
    assert np.array_equal(combine([a, b], [1.0, 0.0]), a)
    assert np.array_equal(combine([a, b], [0.0, 1.0]), b)


def test_sign_alignment_makes_a_flipped_member_irrelevant() -> None:
    rng = np.random.default_rng(1)
    a, b = _unit(rng, (40, 5)), _unit(rng, (40, 5))
    flips = np.where(rng.random((40, 5, 1)) < 0.5, -1.0, 1.0)
    assert np.allclose(combine([a, b * flips], [0.3, 0.7]), combine([a, b], [0.3, 0.7]), atol=1e-12)
    # the same rotation with opposite signs averages to itself, not to zero
    assert np.allclose(combine([a, -a], [0.5, 0.5]), a, atol=1e-12)


def test_result_is_normalised_and_between_the_members() -> None:
    rng = np.random.default_rng(2)
    a = _unit(rng, (200,))
    # b: a rotated by a known angle θ about a random axis
    axis = rng.normal(size=(200, 3))
    theta = 0.6
    b = qt.multiply(a, qt.from_axis_angle(axis / np.linalg.norm(axis, axis=-1, keepdims=True), np.full(200, theta)))
    for alpha in (0.25, 0.5, 0.75):
        q = combine([a, b], [alpha, 1 - alpha])
        assert np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
        # on the geodesic between a and b (the two angles add up to θ), nearer the heavier member
        da, db = _angle(q, a), _angle(q, b)
        assert np.allclose(da + db, theta, atol=1e-9)
        if alpha > 0.5:
            assert (da < db).all()
        if alpha < 0.5:
            assert (da > db).all()
    assert np.allclose(_angle(combine([a, b], [0.5, 0.5]), a), theta / 2, atol=1e-9)


def test_equal_weights_of_several_members_ignore_their_order_after_the_first() -> None:
    rng = np.random.default_rng(3)
    a, b, c = (_unit(rng, (30, 23)) for _ in range(3))
    w = [1 / 3] * 3
    assert np.allclose(combine([a, b, c], w), combine([a, c, b], w), atol=1e-12)


def test_bad_weights_and_shapes_are_clear_errors() -> None:
    q = np.array([[1.0, 0.0, 0.0, 0.0]])
    with pytest.raises(SparseposeError, match="one weight per member"):
        combine([q, q], [1.0])
    with pytest.raises(SparseposeError, match="≥ 0"):
        combine([q, q], [1.5, -0.5])
    with pytest.raises(SparseposeError, match="equally shaped"):
        combine([q, np.ones((2, 4))], [0.5, 0.5])
    with pytest.raises(SparseposeError, match="zero norm"):
        combine([np.zeros((1, 4)), np.zeros((1, 4))], [0.5, 0.5])


def test_mlp_data_bytes_follow_the_codegen_layout() -> None:
    # 8 → 250 → 100 → 48: int8 weights padded to 4 (8·252 + 252·100 + 100·48), 9 bytes per padded row
    # (bias, multiplier, shift: 252 + 100 + 48 rows), the 2 + 12 int16 reference quaternions
    dims = [8, 250, 100, 48]
    layers = [DenseLayer(np.zeros((o, i)), np.zeros(o), True) for i, o in zip(dims[:-1], dims[1:], strict=True)]
    expected = 8 * 252 + 252 * 100 + 100 * 48 + 9 * (252 + 100 + 48) + 8 * (2 + 12)
    assert mlp_data_bytes(layers, 2, 12) == expected


def test_member_labels_round_trip_and_bad_members_are_errors() -> None:
    for text in (
        "mlp",
        "mlp:h160x64:s1",
        "mlp:m0.1",
        "nns:p768:k20",
        "nns:p512:k20:m0.1:s2",
        "mix:s1",
        "fit",
        "fit:p640:s1",
    ):
        assert ensemble_cv.parse_member(text).label == text
    assert ensemble_cv.parse_member("nns").label == "nns:p1024:k20"
    for bad, msg in (
        ("rnn", "kind"),
        ("mlp:p5", "option"),
        ("nns:kx", "option"),
        ("mlp:mfoo", "motion candidate"),
        ("fit:k5", "option"),
    ):
        with pytest.raises(SparseposeError, match=msg):
            ensemble_cv.parse_member(bad)
    with pytest.raises(SparseposeError, match="two or more different"):
        ensemble_cv.parse_combo("mlp+mlp")


def test_cli_reports_bad_arguments_without_a_traceback(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    out = str(tmp_path / "r.json")
    assert ensemble_cv.main(["--data", "x.spd", "--combos", "mlp+rnn", "--out", out]) == 2
    assert "error: bad member 'rnn'" in capsys.readouterr().err
    assert ensemble_cv.main(["--data", "x.spd", "--nested", "mlp+nns+mix", "--out", out]) == 2
    assert "error: --nested takes pairs" in capsys.readouterr().err
    assert ensemble_cv.main(["--data", str(tmp_path / "none.spd"), "--combos", "mlp+nns", "--out", out]) == 2
    assert "error:" in capsys.readouterr().err


def test_cv_tool_on_toy_data_combines_cached_members(tmp_path) -> None:
    ds = toy.generate(subjects=3, frames_per_subject=200, seed=6)
    data = save(ds, tmp_path / "toy.spd")
    out, cache = tmp_path / "r.json", tmp_path / "cache"
    argv = ["--data", str(data), "--quick", "--inner-folds", "2", "--folds", ds.subjects[0], "--alphas", "0,0.5,1"]
    argv += ["--combos", "mlp+mlp:s1", "--nested", "mlp+nns:p64", "--cache", str(cache), "--out", str(out)]
    assert ensemble_cv.main(argv) == 0
    r = json.loads(out.read_text())
    (fold,) = r["folds"]
    o = fold["outer"]
    # α = 1 is the MLP alone, α = 0 the NNS alone, to the last digit
    assert o["mlp+nns:p64:k20 @1"]["cm"] == o["mlp"]["cm"]
    assert o["mlp+nns:p64:k20 @0"]["cm"] == o["nns:p64:k20"]["cm"]
    inner = fold["inner_cm"]["mlp+nns:p64:k20"]
    assert inner["@1"] == inner["mlp"] and inner["@0"] == inner["nns:p64:k20"]
    chosen = fold["chosen_alpha"]["mlp+nns:p64:k20"]
    assert inner[f"@{chosen:g}"] == min(inner[f"@{a:g}"] for a in (0, 0.5, 1))
    assert o["mlp+nns:p64:k20 nested"]["cm"] == o[f"mlp+nns:p64:k20 @{chosen:g}"]["cm"]
    assert o["mlp+mlp:s1"]["flash_data_bytes"] == 2 * o["mlp"]["flash_data_bytes"]
    assert r["folds_lower_than_first_member"]["mlp+mlp:s1"] in (0, 1)
    # a rerun trains nothing: every member's predictions come from the cache
    files = {p: p.stat().st_mtime_ns for p in cache.iterdir()}
    assert ensemble_cv.main(argv) == 0
    assert {p: p.stat().st_mtime_ns for p in cache.iterdir()} == files
    assert json.loads(out.read_text())["folds"] == r["folds"]


def test_two_member_rule_is_the_device_learners_rule() -> None:
    # sparsepose.core.combine (the mlp+nns learner, golden model, firmware) is this rule for a pair
    from sparsepose.core.combine import combine_pair

    rng = np.random.default_rng(4)
    a, b = _unit(rng, (100, 9)), _unit(rng, (100, 9))
    for alpha in (0.25, 0.5, 0.75):
        assert np.allclose(combine([a, b], [alpha, 1 - alpha]), combine_pair(a, b, alpha), atol=1e-12)


def test_choose_picks_the_candidate_with_the_lowest_inner_error(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    ds = toy.generate(subjects=4, frames_per_subject=160, seed=8)
    data = save(ds, tmp_path / "toy.spd")
    out, cache = tmp_path / "r.json", tmp_path / "cache"
    argv = ["--data", str(data), "--quick", "--inner-folds", "3", "--folds", ds.subjects[0], "--cache", str(cache)]
    argv += ["--choose", "nns:p32|nns:p32:r1|nns:p32+nns:p32:t1", "--reference", "nns:p32", "--out", str(out)]
    assert ensemble_cv.main(argv) == 0
    r = json.loads(out.read_text())
    (fold,) = r["folds"]
    inner = fold["inner_cm"]["choose1"]
    assert set(inner) == {"nns:p32:k20", "nns:p32:k20:r1", "nns:p32:k20+nns:p32:k20:t1"}
    pick = fold["chosen"]["choose1"]
    assert inner[pick] == min(inner.values())
    # the chosen candidate's outer number, measured once; every candidate's outer column is there too
    assert fold["outer"]["choose1"]["cm"] == fold["outer"][pick]["cm"]
    assert "nns:p32:k20+nns:p32:k20:t1" in fold["outer"] and "choose1" in r["pooled_cm"]
    assert ensemble_cv.main(argv[:-6] + ["--choose", "nns:p32|nns:p32", "--out", str(out)]) == 2
    assert "error: bad --choose set" in capsys.readouterr().err


def test_the_fit_member_is_the_train_learner_with_its_prototypes(tmp_path) -> None:
    ds = toy.generate(subjects=3, frames_per_subject=200, seed=6)
    data = save(ds, tmp_path / "toy.spd")
    out = tmp_path / "r.json"
    argv = ["--data", str(data), "--quick", "--folds", ds.subjects[0], "--combos", "mlp+fit:p32"]
    assert ensemble_cv.main([*argv, "--cache", str(tmp_path / "cache"), "--out", str(out)]) == 0
    o = json.loads(out.read_text())["folds"][0]["outer"]
    assert set(o) >= {"mlp", "fit:p32", "mlp+fit:p32"} and np.isfinite(o["fit:p32"]["cm"])
