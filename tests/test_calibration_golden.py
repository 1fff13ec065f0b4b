"""The integer N-pose calibration (codegen/golden_calib.py) against its float twin (core/sensors.py)."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.codegen import golden
from sparsepose.codegen import golden_calib as gc
from sparsepose.core import quaternion as qt
from sparsepose.core import sensors
from sparsepose.core.quantisation import INPUT_SENTINEL, SP_ERR_INPUT_NOT_UNIT, quantize_q14


def _q14(q: np.ndarray) -> np.ndarray:
    return quantize_q14(np.asarray(q)).astype(np.int16)


def _npose_window(frames: int, seed: int, noise: sensors.NoiseModel | None = sensors.PAPER_MEASURED_NOISE):
    seg = np.tile(qt.IDENTITY, (frames, 5, 1))
    return sensors.simulate_raw(seg, 60.0, noise, seed)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_integer_mounts_match_calibrate_mounts(seed: int) -> None:
    raw, true_mounts = _npose_window(48, seed)
    cal = gc.golden_calibrate(_q14(raw), gc.motion_q14_of_deg(30.0))
    float_mounts = sensors.calibrate_mounts(sensors.npose_mean(raw))
    err = np.rad2deg(qt.angle_between(cal.mounts / 16384.0, float_mounts))
    assert err.max() < 0.02  # Q14 rounding of the readings and of the result only
    # and the paper's white noise averages out over the window
    assert np.rad2deg(qt.angle_between(float_mounts, true_mounts)).max() < 3.0


def test_noise_free_window_recovers_the_mounts_and_segments() -> None:
    raw, true_mounts = _npose_window(8, 5, noise=None)
    cal = gc.golden_calibrate(_q14(raw), gc.motion_q14_of_deg(1.0))
    assert cal.motion_q14 <= 2
    assert np.rad2deg(qt.angle_between(cal.mounts / 16384.0, true_mounts)).max() < 0.02
    segs = qt.normalize(np.random.default_rng(9).normal(size=(20, 5, 4)))
    readings = _q14(sensors.simulate(segs, true_mounts))
    back = gc.apply_mounts(readings, cal.mounts) / 16384.0
    assert np.rad2deg(qt.angle_between(back, segs)).max() < 0.05


def test_reference_npose_is_taken_out_as_calibrate_mounts_does() -> None:
    heading = qt.from_axis_angle([0, 0, 1], 0.7)
    ref = np.tile(heading, (5, 1))
    mounts = sensors.random_mounts(5, 40.0, np.random.default_rng(2))
    raw = np.tile(sensors.simulate(ref, mounts), (4, 1, 1))
    cal = gc.golden_calibrate(_q14(raw), 100, reference=_q14(ref))
    want = sensors.calibrate_mounts(raw[0], ref)
    assert np.rad2deg(qt.angle_between(cal.mounts / 16384.0, want)).max() < 0.02


def test_a_moving_window_is_refused_with_its_motion() -> None:
    raw, _ = _npose_window(24, 4, noise=None)
    turn = qt.from_axis_angle([0, 0, 1], np.deg2rad(np.linspace(0, 40, 24)))
    moved = qt.multiply(turn[:, None, :], raw)
    limit = gc.motion_q14_of_deg(20.0)
    with pytest.raises(gc.CalibrationRefused) as exc:
        gc.golden_calibrate(_q14(moved), limit)
    assert exc.value.code == gc.NOT_STILL
    assert gc.deg_of_motion_q14(exc.value.detail) == pytest.approx(40.0, abs=0.1)


def test_missing_and_bad_sensors_are_named() -> None:
    raw = _q14(_npose_window(6, 7, noise=None)[0])
    gone = raw.copy()
    gone[3, 2] = INPUT_SENTINEL
    gone[4, 1] = 0
    with pytest.raises(gc.CalibrationRefused) as exc:
        gc.golden_calibrate(gone, 16384)
    assert (exc.value.code, exc.value.detail) == (gc.SENSOR_MISSING, 2)
    skew = raw.copy()
    skew[0, 4] = (16384, 4000, 0, 0)
    assert gc.window_check(skew) == (gc.BAD_INPUT, SP_ERR_INPUT_NOT_UNIT)


def test_window_mean_of_one_frame_is_normalize_and_sign_alignment_holds() -> None:
    raw = _q14(_npose_window(5, 11)[0])
    one = gc.window_mean(raw[:1])
    np.testing.assert_array_equal(one, golden.normalize(raw[0].astype(np.int64)))
    flipped = raw.copy()
    flipped[1::2] = -flipped[1::2]  # the double cover: the same orientations
    np.testing.assert_array_equal(gc.window_mean(flipped), gc.window_mean(raw))


def test_infer_raw_is_infer_of_the_calibrated_segments(tmp_path_factory: pytest.TempPathFactory) -> None:
    import link_fixtures as testing

    from sparsepose.core.modelfile import load_model

    im = golden.integer_model(load_model(testing.tiny_model(testing.shared_folder(tmp_path_factory))))
    raw, _ = _npose_window(10, 12)
    cal = gc.golden_calibrate(_q14(raw), gc.motion_q14_of_deg(30.0))
    segs = qt.normalize(np.random.default_rng(13).normal(size=(7, 5, 4)))
    readings = _q14(sensors.simulate(segs, cal.mounts / 16384.0))
    np.testing.assert_array_equal(
        gc.infer_raw(im, cal.mounts, readings), golden.infer(im, gc.apply_mounts(readings, cal.mounts))
    )
    bad = readings.copy()
    bad[2, 0] = INPUT_SENTINEL
    assert gc.raw_codes(bad, cal.mounts)[2] != 0
