"""The temporal-context MLP: motion features, their history, training and the nested-CV tool."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core import toy
from sparsepose.core.body import SEGMENT_INDEX, SEGMENTS, sensor_configuration
from sparsepose.core.dataset import save
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import HalfLayout, motion_quaternions
from sparsepose.trainer.models import temporal_cv
from sparsepose.trainer.models.temporal import (
    INPUT_MAX,
    MotionSpec,
    TemporalOptions,
    _with_dropout,
    motion_inputs,
    past_index,
    train_temporal,
    trial_starts,
)

QUICK = TemporalOptions(hidden=(16, 8), max_epochs=3, qat_epochs=1)


@pytest.fixture(scope="module")
def ds():
    return toy.generate(subjects=3, frames_per_subject=200, seed=6)


def _world(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return qt.canonical(qt.from_rotvec(rng.normal(scale=0.8, size=(n, len(SEGMENTS), 3))))


def _layout(half: str = "lower") -> HalfLayout:
    return HalfLayout.of(sensor_configuration("D"), half, False)


def test_motion_is_the_rotation_since_the_past_frame_in_the_sensor_frame() -> None:
    past = _world(10, 1)
    step = qt.from_rotvec(np.array([0.0, 0.0, 0.3]))  # 0.3 rad about the sensor's own z
    now = qt.multiply(past, np.broadcast_to(step, past.shape))
    m = motion_quaternions(_layout(), now, past, "sensor")
    assert m.shape == (10, 3, 4)  # pelvis + 2 leg sensors
    np.testing.assert_allclose(m, np.broadcast_to(step, m.shape), atol=1e-12)
    # no motion: the identity
    np.testing.assert_allclose(
        motion_quaternions(_layout(), past, past), np.broadcast_to(qt.IDENTITY, m.shape), atol=1e-12
    )


def test_motion_ignores_the_world_heading() -> None:
    """A heading rotation of the whole recording (left-multiplied) cancels in both frames."""
    past, now = _world(12, 2), _world(12, 3)
    h = qt.from_rotvec(np.array([0.0, 0.0, 1.1]))
    for frame in ("sensor", "pelvis"):
        a = motion_quaternions(_layout("upper"), now, past, frame)
        b = motion_quaternions(_layout("upper"), qt.multiply(h, now), qt.multiply(h, past), frame)
        np.testing.assert_allclose(a, b, atol=1e-12)
    assert motion_quaternions(_layout("upper"), now, past, "pelvis").shape == (12, 2, 4)  # non-pelvis only


def test_pelvis_frame_sees_no_motion_when_the_body_turns_rigidly() -> None:
    past = _world(8, 4)
    turn = qt.from_rotvec(np.array([0.2, -0.1, 0.4]))
    now = qt.multiply(turn, past)  # every segment turned by the same world rotation
    m = motion_quaternions(_layout(), now, past, "pelvis")
    np.testing.assert_allclose(m, np.broadcast_to(qt.IDENTITY, m.shape), atol=1e-12)
    assert not np.allclose(motion_quaternions(_layout(), now, past, "sensor"), qt.IDENTITY)


def test_unknown_motion_frame_is_refused() -> None:
    with pytest.raises(ValueError, match="motion frame"):
        motion_quaternions(_layout(), _world(2, 0), _world(2, 0), "world")


def test_delta_is_seconds_at_every_rate() -> None:
    spec = MotionSpec((0.1, 1 / 30))
    assert spec.frames(30.0) == (3, 1)
    assert spec.frames(60.0) == (6, 2)
    assert spec.frames(24.0) == (2, 1)
    assert spec.frames(5.0) == (1, 1)  # never less than one frame
    assert spec.gains() == (4.0, 16.0)


def test_past_index_is_clamped_to_the_trial_start(ds) -> None:
    starts = trial_starts(ds)
    t = ds.trials[1]
    frames = np.arange(t.start, t.start + 5)
    np.testing.assert_array_equal(past_index(frames, starts[frames], 3), [t.start] * 4 + [t.start + 1])
    assert (starts[t.start : t.stop] == t.start).all()


def test_motion_inputs_are_gained_and_saturated_like_the_integer_inputs() -> None:
    past = _world(5, 5)
    fast = qt.from_rotvec(np.array([0.0, 1.2, 0.0]))  # 1.2 rad in Δ: sin(0.6)·16 saturates
    now = qt.multiply(past, np.broadcast_to(fast, past.shape))
    x = motion_inputs(_layout(), now, [past, now], MotionSpec((1 / 30, 0.1)))
    assert x.shape == (5, 2 * 3 * 3)
    np.testing.assert_allclose(x[:, 1::3][:, :3], INPUT_MAX)  # first Δ block, y components saturate
    np.testing.assert_allclose(x[:, 9:], 0.0, atol=1e-12)  # second block: no motion
    assert np.abs(x).max() <= INPUT_MAX


def test_no_motion_spec_trains_the_paper_inputs_and_first_frames_see_no_motion(ds) -> None:
    config = sensor_configuration("D")
    paper = train_temporal(ds, config, MotionSpec(()), QUICK)
    tc = train_temporal(ds, config, MotionSpec((0.1,)), QUICK)
    assert paper.meta["halves"]["lower"]["n_in"] == 2 * 4
    assert tc.meta["halves"]["lower"]["n_in"] == 2 * 4 + 3 * 3
    assert tc.baseline.fitted_on == tuple(ds.subjects)
    t = ds.trials[0]
    world = np.asarray(ds.quat[t.start : t.stop], dtype=np.float64)
    out = tc.predict_trial(world, quantized=True)
    assert out.shape == (len(world), 23, 4)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-9)
    # the first frame has no past: its prediction is that of a still sensor, whatever follows it
    alone = tc.predict_trial(world[:1], quantized=True)
    np.testing.assert_allclose(out[:1], alone, atol=1e-12)
    # sensed segments pass through pelvis-relative
    rf = SEGMENT_INDEX["RightForeArm"]
    np.testing.assert_allclose(
        np.abs((out[:, rf] * qt.relative(world[:, :1], world[:, rf : rf + 1])[:, 0]).sum(-1)), 1.0, atol=1e-9
    )


def test_parse_spec() -> None:
    assert temporal_cv.parse_spec("none") == MotionSpec(())
    assert temporal_cv.parse_spec("0.1") == MotionSpec((0.1,), "sensor")
    assert temporal_cv.parse_spec("pelvis:0.033+0.2") == MotionSpec((0.033, 0.2), "pelvis")
    assert temporal_cv.parse_spec("0.1/d0.5") == MotionSpec((0.1,), "sensor", 0.5)
    assert temporal_cv.parse_spec("0.1/d0.5").label == "sensor:0.1/d0.5"
    for bad in ("fast", "0", "0.1+-1", "0.1/d1", "world:0.1"):
        with pytest.raises(SparseposeError):
            temporal_cv.parse_spec(bad)


def test_nested_cv_tool_chooses_inside_the_training_subjects(ds, tmp_path) -> None:
    data = save(ds, tmp_path / "toy.spd")
    out, cache = tmp_path / "r.json", tmp_path / "cache.json"
    argv = ["--data", str(data), "--quick", "--candidates", "0.1", "--inner-folds", "2", "--folds", ds.subjects[0]]
    assert temporal_cv.main([*argv, "--cache", str(cache), "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    (fold,) = r["folds"]
    assert set(fold["inner_cm"]) == {"none", "sensor:0.1"}
    assert fold["chosen"] == min(fold["inner_cm"], key=fold["inner_cm"].get)
    assert set(fold["outer"]) == {"none", fold["chosen"]}
    assert r["pooled_baseline_cm"] > 0 and r["pooled_truth_jitter_m_s3"] > 0
    # a rerun reads every result from the cache
    before = json.loads(cache.read_text())
    assert temporal_cv.main([*argv, "--cache", str(cache), "--out", str(out)]) == 0
    assert json.loads(cache.read_text()) == before
    assert json.loads(out.read_text())["folds"] == r["folds"]


def test_motion_dropout_zeroes_the_motion_block_of_fresh_rows_each_epoch() -> None:
    x = np.ones((400, 10))
    fn = _with_dropout(x, 4, 0.5, seed=0)
    assert callable(fn)
    a, b = fn(0), fn(1)
    for e in (a, b):
        assert (e[:, :4] == 1).all()  # the orientation features are never touched
        dropped = (e[:, 4:] == 0).all(axis=1)
        assert ((e[:, 4:] == 1).all(axis=1) | dropped).all()
        assert 0.35 < dropped.mean() < 0.65
    assert not np.array_equal(a, b)
    assert _with_dropout(x, 4, 0.0, seed=0) is x
