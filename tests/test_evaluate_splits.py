"""Splits (no subject leakage), the Table 3 activity cases and the mean-pose baseline."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core.body import REFERENCE_ENDS, REFERENCE_OFFSETS, SEGMENT_INDEX, sensor_configuration
from sparsepose.core.dataset import Dataset, Trial
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data.preprocess import relative_to_pelvis
from sparsepose.trainer.evaluate import splits
from sparsepose.trainer.evaluate.baseline import MeanPoseModel

ACTS = ("walk", "glass_walk", "jump", "lunge", "tray", "drink", "crawl")


def small_dataset(n_subjects: int = 4, frames: int = 12, acts: tuple[str, ...] = ACTS) -> Dataset:
    rng = np.random.default_rng(1)
    trials, quats, start = [], [], 0
    for s in range(n_subjects):
        for a in acts:
            rv = rng.normal(scale=0.3, size=(frames, 23, 3))
            quats.append(qt.from_rotvec(rv))
            trials.append(Trial(s, f"{a}-{s}", a, start, start + frames))
            start += frames
    n = len(trials) * frames
    assert start == n
    return Dataset(
        quat=np.concatenate(quats).astype(np.float32),
        frame_rate=30.0,
        subjects=[f"S{s}" for s in range(n_subjects)],
        trials=trials,
        offsets=np.repeat(REFERENCE_OFFSETS[None], n_subjects, 0).astype(np.float32),
        ends=np.repeat(REFERENCE_ENDS[None], n_subjects, 0).astype(np.float32),
    )


def test_leave_one_subject_out_has_no_leakage() -> None:
    ds = small_dataset()
    folds = splits.leave_one_subject_out(ds)
    assert len(folds) == 4
    for f in folds:
        assert f.subjects(ds, "train").isdisjoint(f.subjects(ds, "test"))
        assert len(f.subjects(ds, "test")) == 1
        assert sorted(f.train + f.test) == list(range(len(ds.trials)))


def test_subject_kfold_validates_each_subject_once_without_leakage() -> None:
    ds = small_dataset(n_subjects=7)
    train = [i for i, t in enumerate(ds.trials) if t.subject != 0]
    folds = splits.subject_kfold(ds, train, k=5)
    assert len(folds) == 5
    seen: list[int] = []
    for f in folds:
        assert f.subjects(ds, "train").isdisjoint(f.subjects(ds, "test"))
        assert 0 not in f.subjects(ds, "train") | f.subjects(ds, "test")
        seen += sorted(f.subjects(ds, "test"))
    assert sorted(seen) == list(range(1, 7))


def test_subject_kfold_with_few_subjects_uses_fewer_folds() -> None:
    ds = small_dataset(n_subjects=3)
    folds = splits.subject_kfold(ds, list(range(len(ds.trials))), k=5)
    assert len(folds) == 3
    assert all(len(f.subjects(ds, "test")) == 1 for f in folds)
    with pytest.raises(SparseposeError, match="at least 2 training subjects"):
        splits.subject_kfold(ds, ds.trials_where(subject=0), k=5)


def test_leakage_check_catches_a_shared_subject() -> None:
    ds = small_dataset()
    bad = splits.Fold("bad", [0, 1], [2])
    with pytest.raises(SparseposeError, match="both training and test"):
        bad.check_disjoint_subjects(ds)


def test_leave_one_style_out_groups_by_parsed_style() -> None:
    ds = small_dataset(n_subjects=1, acts=("walk", "run"))
    for i, t in enumerate(ds.trials):
        t.name = f"dataset-1_{t.activity}_{'happy' if i % 2 else 'tired'}_00{i}"
    folds = splits.leave_one_group_out(ds, "style")
    assert [f.held_out for f in folds] == ["happy", "tired"]
    for f in folds:
        train_styles = {splits.trial_attribute(ds, ds.trials[i], "style") for i in f.train}
        assert f.held_out not in train_styles
    with pytest.raises(SparseposeError, match="unknown grouping attribute"):
        splits.leave_one_group_out(ds, "colour")


def test_activity_cases_follow_table3_and_name_missing_cases() -> None:
    ds = small_dataset(acts=("walk", "glass_walk", "jump", "lunge", "tray"))
    cases = splits.activity_cases(ds, "S1")
    names = [f.held_out for f in cases.folds]
    assert names == ["A", "B", "D", "E", "F"]  # no drink trial -> case C cannot be built
    assert "C" in cases.missing and "12" in cases.missing["C"]
    for f in cases.folds:
        assert f.subjects(ds, "test") == {1}
        assert 1 not in f.subjects(ds, "train")
        train_paper = {splits.paper_trial_of(ds.trials[i].activity) for i in f.train}
        assert train_paper.isdisjoint({2, 5, 11})  # excluded trials never train
    b = next(f for f in cases.folds if f.held_out == "B")
    assert b.info["in_training"] is False and b.info["paper_trial"] == 2
    with pytest.raises(SparseposeError, match="subjects are"):
        splits.activity_cases(ds, "nobody")


def test_mean_pose_baseline_predicts_the_training_mean_and_passes_sensors() -> None:
    ds = small_dataset()
    config = sensor_configuration("D")
    model = MeanPoseModel.fit(np.asarray(ds.quat), config)
    world = np.asarray(ds.quat[:5], dtype=np.float64)
    pred = model.predict(world)
    rel = relative_to_pelvis(world)
    for s in config.indices:
        assert qt.angle_between(pred[:, s], rel[:, s]).max() < 1e-5
    head = SEGMENT_INDEX["Head"]
    assert np.allclose(pred[:, head], pred[0, head])  # same for every frame
    # The mean of a constant 30° rotation is that rotation.
    const = np.repeat(np.asarray(ds.quat[:1], dtype=np.float64), 50, axis=0)
    const[:, head] = qt.multiply(const[:, 0], qt.from_axis_angle(np.array([0, 1.0, 0]), np.deg2rad(30)))
    m = MeanPoseModel.fit(const, config)
    assert np.rad2deg(qt.angle(m.mean_rel[head])) == pytest.approx(30.0, abs=1e-4)
    assert np.allclose(m.predict(world[:, list(config.indices)]), m.predict(world))
    with pytest.raises(SparseposeError, match="configuration D"):
        m.predict(world[:, :3])
