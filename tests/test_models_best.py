"""The augmented learner: mirroring, pelvis tilt, sensor perturbation, the learner table and `best`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.core import quaternion as qt
from sparsepose.core import toy
from sparsepose.core.body import REFERENCE_OFFSETS, SEGMENT_INDEX, SEGMENTS, sensor_configuration
from sparsepose.core.dataset import save
from sparsepose.core.errors import SparseposeError
from sparsepose.core.kinematics import joint_positions
from sparsepose.core.modelfile import load_model
from sparsepose.trainer.models import augment, recipes
from sparsepose.trainer.models.recipes import Recipe
from sparsepose.trainer.models.train import TrainOptions, expand_frames, train


@pytest.fixture(scope="module")
def ds():
    return toy.generate(subjects=3, frames_per_subject=200, seed=6)


def _random_world(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return qt.canonical(qt.from_rotvec(rng.normal(scale=0.8, size=(n, len(SEGMENTS), 3))))


def test_mirror_index_pairs_left_and_right() -> None:
    for i, name in enumerate(SEGMENTS):
        partner = SEGMENTS[augment.MIRROR_INDEX[i]]
        if "Left" in name or "Right" in name:
            assert partner != name and partner.replace("Left", "Right") == name.replace("Left", "Right")
        else:
            assert partner == name
    assert augment.MIRROR_INDEX[SEGMENT_INDEX["LeftForeArm"]] == SEGMENT_INDEX["RightForeArm"]


def test_mirror_reflects_the_skeleton_in_the_sagittal_plane() -> None:
    """FK of the mirrored pose = the original joint positions with y negated, on the partner joints."""
    world = _random_world(20, 1)
    offsets = np.broadcast_to(REFERENCE_OFFSETS, (20, len(SEGMENTS), 3))
    # the body model's offsets are mirror-symmetric, which the reflection relies on
    np.testing.assert_allclose(REFERENCE_OFFSETS[list(augment.MIRROR_INDEX)] * [1, -1, 1], REFERENCE_OFFSETS)
    pos = joint_positions(world, offsets)
    mirrored = joint_positions(augment.mirror(world), offsets)
    # positions are per segment (its proximal joint): segment i's mirror is its partner's, reflected
    np.testing.assert_allclose(mirrored, pos[:, list(augment.MIRROR_INDEX)] * [1, -1, 1], atol=1e-9)
    # an involution, and the N-pose (identity) is its own mirror image
    np.testing.assert_allclose(augment.mirror(augment.mirror(world)), world, atol=1e-12)
    ident = np.tile([1.0, 0, 0, 0], (1, len(SEGMENTS), 1))
    np.testing.assert_allclose(augment.mirror(ident), ident)


def test_tilt_rotates_only_the_pelvis() -> None:
    world = _random_world(500, 2)
    tilted = augment.tilt_pelvis(world, 10.0, 3.0, np.random.default_rng(0))
    p = SEGMENT_INDEX["Pelvis"]
    np.testing.assert_array_equal(np.delete(tilted, p, axis=1), np.delete(world, p, axis=1))
    rel = qt.relative(world[:, p], tilted[:, p])  # the pelvis-frame tilt
    rv = np.rad2deg(qt.to_rotvec(rel))
    assert abs(np.std(rv[:, 1]) - 10.0) < 1.5 and abs(np.std(rv[:, 0]) - 3.0) < 0.6
    assert np.abs(rv[:, 2]).max() < 3.0  # pitch then roll: yaw only at second order (θφ/2)


def test_perturb_sensors_angles_follow_sigma() -> None:
    world = _random_world(4000, 3)[:, :5]
    out = augment.perturb_sensors(world, 3.0, np.random.default_rng(1))
    ang = np.rad2deg(qt.angle(qt.relative(world, out)))
    assert 2.0 < np.sqrt(np.mean(ang**2)) < 4.0  # RMS of |N(0, 3°)| is 3°
    assert augment.perturb_sensors(world, 0.0, np.random.default_rng(1)) is not None
    np.testing.assert_array_equal(augment.perturb_sensors(world, 0.0, np.random.default_rng(1)), world)


def test_expand_frames_counts_and_keeps_subjects(ds) -> None:
    world = np.asarray(ds.quat[:100], dtype=np.float64)
    subject, frames = ds.frame_subject()[:100], np.arange(100)
    recipe = Recipe(mirror=True, tilt_copies=2, tilt_pitch_deg=5.0)
    w, s, f = expand_frames(world, subject, frames, recipe, seed=0)
    assert len(w) == recipe.copies * 100 == 600
    np.testing.assert_array_equal(w[:100], world)  # the recording itself comes first
    np.testing.assert_array_equal(s, np.tile(subject, 6))
    np.testing.assert_array_equal(f, np.tile(frames, 6))
    np.testing.assert_allclose(w[100:200], augment.mirror(world))


def test_learner_table_and_alias() -> None:
    assert recipes.resolve("best").name == recipes.ALIASES["best"]
    assert recipes.resolve("best").kind in ("mlp", "nns", "mlp+nns")
    assert set(recipes.learner_names()) >= {"mlp", "nns", "mlp-aug", "best"}
    assert recipes.resolve("mlp").recipe.is_plain and not recipes.resolve("mlp-aug").recipe.is_plain
    with pytest.raises(SparseposeError, match="learners are"):
        recipes.resolve("svm")


def test_augmented_training_yields_a_standard_mlp_model(ds) -> None:
    opts = TrainOptions(kind="mlp-aug", hidden=(16, 8), max_epochs=3, qat_epochs=1, exclude_subjects=("toy2",))
    model = train(ds, sensor_configuration("D"), opts)
    assert model.kind == "mlp" and model.meta["learner"] == "mlp-aug"
    assert model.meta["training_samples"] == recipes.resolve("mlp-aug").recipe.copies * model.meta["training_frames"]
    assert model.baseline is not None and model.baseline.frames == model.meta["training_frames"]
    # validation (early stopping) sees only recorded frames, never augmented copies
    for half in ("upper", "lower"):
        info = model.meta["halves"][half]
        assert info["val_samples"] <= model.meta["training_frames"]


def test_train_best_then_eval_codegen_budget(ds, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = save(ds, tmp_path / "toy.spd")
    out = tmp_path / "best.spz"
    assert (
        main(
            [
                "train",
                "--data",
                str(data),
                "--model",
                "best",
                "--config",
                "B",
                "--hidden",
                "16,8",
                "--epochs",
                "3",
                "--qat-epochs",
                "1",
                "--exclude-subject",
                "toy2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    model = load_model(out)
    assert model.meta["learner"] == recipes.ALIASES["best"] and model.kind == recipes.resolve("best").kind
    capsys.readouterr()
    assert main(["eval", str(out), "--data", str(data), "--subject", "toy2", "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["baseline_source"] == "model" and ev["baseline_trained_on"] == ["toy0", "toy1"]
    assert main(["codegen", str(out), "--out", str(tmp_path / "gen")]) == 0
    assert any((tmp_path / "gen").iterdir())
    capsys.readouterr()
    assert main(["budget", str(out), "--target", "cortex-m4-64mhz", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)


def test_recipe_cv_nests_the_choice_inside_the_training_subjects(
    ds, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sparsepose.trainer.models import recipe_cv

    data = save(ds, tmp_path / "toy.spd")
    out = tmp_path / "cv.json"
    assert (
        recipe_cv.main(
            [
                "--data",
                str(data),
                "--quick",
                "--steps",
                "mirror",
                "--inner-folds",
                "2",
                "--max-folds",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    (fold,) = r["folds"]
    assert fold["test"] == "toy0" and [t["recipe"] for t in fold["inner"]] == ["paper", "+mirror"]
    assert fold["chosen_recipe"]["mirror"] == fold["inner"][1]["kept"]
    assert set(fold["outer"]) == {"paper", "chosen", "best"}
    for res in fold["outer"].values():
        assert res["frames"] == sum(t.frames for t in ds.trials if ds.subjects[t.subject] == "toy0")
        assert res["cm"] > 0 and res["baseline_cm"] > 0
    assert recipe_cv.main(["--data", str(data), "--steps", "jump", "--out", str(out)]) == 2
    assert "unknown step" in capsys.readouterr().err
    other = save(toy.generate(subjects=1, frames_per_subject=100, seed=3), tmp_path / "other.spd")
    assert (
        recipe_cv.main(
            [
                "--data",
                str(data),
                "--quick",
                "--fixed",
                "--learners",
                "mlp,mlp-aug+extra",
                "--extra",
                str(other),
                "--max-folds",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    fixed = json.loads(out.read_text())
    assert set(fixed["folds"][0]["outer"]) == {"paper", "mlp-aug+extra"} and set(fixed["pooled_cm"]) == {
        "paper",
        "mlp-aug+extra",
    }


def test_validation_never_takes_mixed_in_rows() -> None:
    from sparsepose.trainer.models.samples import validation_split

    subject = np.array([0] * 50 + [1] * 50 + [2] * 50 + [-1] * 200)
    for seed in range(5):
        tr, va = validation_split(subject, seed)
        assert len(va) and (subject[va] >= 0).all() and (subject[tr] == -1).sum() == 200
    tr, va = validation_split(np.array([0] * 100 + [-1] * 100), 0)  # one own subject: 10 % of its rows
    assert len(va) == 10 and (va < 100).all()


def test_mixed_training_keeps_the_recordings_baseline_and_validation(ds) -> None:
    other = toy.generate(subjects=2, frames_per_subject=150, seed=9)
    other.subjects = ["other0", "other1"]
    opts = TrainOptions(
        kind="mlp-mix",
        recipe=Recipe(synthetic=True, mix_max_frames=120),
        hidden=(16, 8),
        max_epochs=2,
        qat_epochs=1,
        exclude_subjects=("toy2",),
    )
    model = train(ds, sensor_configuration("D"), opts, mix=[other], mix_names=["other.spd"])
    mixed = {m["name"]: m["frames"] for m in model.meta["mixed_in"]}
    assert set(mixed) == {"other.spd", "synthetic default data"}
    assert all(0 < n <= 120 + 150 for n in mixed.values())  # whole trials until the cap is reached
    assert model.meta["training_samples"] == model.meta["training_frames"] + sum(mixed.values())
    assert model.baseline is not None and model.baseline.fitted_on == ("toy0", "toy1")
    for half in ("upper", "lower"):
        assert set(model.meta["halves"][half]["val_subjects"]) <= {0, 1}


def test_train_cli_mix(ds, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = save(ds, tmp_path / "toy.spd")
    other = save(toy.generate(subjects=1, frames_per_subject=100, seed=3), tmp_path / "other.spd")
    out = tmp_path / "mix.spz"
    assert (
        main(
            [
                "train",
                "--data",
                str(data),
                "--learner",
                "mlp-mix",
                "--mix",
                str(other),
                "--config",
                "D",
                "--hidden",
                "8,4",
                "--epochs",
                "2",
                "--qat-epochs",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    meta = load_model(out).meta
    assert meta["learner"] == "mlp-mix" and meta["mixed_in"][0] == {"name": str(other), "frames": 100}
    assert (
        main(
            [
                "train",
                "--data",
                str(data),
                "--learner",
                "mlp-mix",
                "--mix",
                str(tmp_path / "none.spd"),
                "--config",
                "D",
                "--out",
                str(tmp_path / "x.spz"),
            ]
        )
        == 2
    )
    assert "error:" in capsys.readouterr().err
