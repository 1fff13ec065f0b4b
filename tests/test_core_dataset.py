"""The dataset file format, preprocessing (pelvis-relative, resampling) and simulated sensors."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.core import body, dataset
from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data import preprocess, sensors


def make_dataset(frames_per_trial: int = 50, rate: float = 240.0, seed: int = 0) -> dataset.Dataset:
    rng = np.random.default_rng(seed)
    trials, quats, start = [], [], 0
    for subject in range(2):
        for k, activity in enumerate(("walk", "squat")):
            # A smooth random rotation per segment: rotvec ramps, so slerp resampling is meaningful.
            w0 = rng.normal(scale=0.5, size=(body.NUM_SEGMENTS, 3))
            w1 = rng.normal(scale=0.5, size=(body.NUM_SEGMENTS, 3))
            t = np.linspace(0, 1, frames_per_trial)[:, None, None]
            quats.append(qt.from_rotvec((1 - t) * w0 + t * w1).astype(np.float32))
            trials.append(dataset.Trial(subject, f"s{subject}_{k}", activity, start, start + frames_per_trial))
            start += frames_per_trial
    offsets = np.stack([body.scaled_offsets(1.7), body.scaled_offsets(1.85)]).astype(np.float32)
    ends = np.stack([body.scaled_ends(1.7), body.scaled_ends(1.85)]).astype(np.float32)
    return dataset.Dataset(
        quat=np.concatenate(quats),
        frame_rate=rate,
        subjects=["anna", "ben"],
        trials=trials,
        offsets=offsets,
        ends=ends,
        position=rng.normal(size=(start, 3)).astype(np.float32),
        meta={"source": "test"},
    )


def test_round_trip_is_lossless_and_memory_mapped(tmp_path):
    ds = make_dataset()
    path = dataset.save(ds, tmp_path / "set.spd")
    back = dataset.load(path)
    assert isinstance(back.quat, np.memmap)  # not read and copied
    for name in ("quat", "position", "offsets", "ends", "npose"):
        np.testing.assert_array_equal(np.asarray(getattr(back, name)), getattr(ds, name))
    assert back.subjects == ds.subjects and back.frame_rate == ds.frame_rate and back.meta == ds.meta
    assert [t.__dict__ for t in back.trials] == [t.__dict__ for t in ds.trials]
    np.testing.assert_array_equal(dataset.load(path, mmap=False).quat, ds.quat)


def test_save_refuses_to_overwrite(tmp_path):
    ds = make_dataset()
    path = dataset.save(ds, tmp_path / "set.spd")
    with pytest.raises(SparseposeError, match="already exists"):
        dataset.save(ds, path)
    dataset.save(ds, path, overwrite=True)


def test_non_unit_quaternion_is_named_by_frame_and_segment(tmp_path):
    ds = make_dataset()
    ds.quat[7, 3] *= 1.5
    with pytest.raises(SparseposeError, match=r"frame 7, segment T12: quaternion norm"):
        dataset.save(ds, tmp_path / "bad.spd")
    assert not list(tmp_path.iterdir())  # no half-written output


def test_nan_quaternion_is_rejected():
    ds = make_dataset()
    ds.quat[3, 0] = np.nan
    with pytest.raises(SparseposeError, match="frame 3, segment Pelvis"):
        ds.validate()


def test_corrupt_and_foreign_files(tmp_path):
    junk = tmp_path / "junk.spd"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(SparseposeError, match="junk.spd: not a readable sparsepose dataset"):
        dataset.load(junk)
    other = tmp_path / "other.spd"
    with zipfile.ZipFile(other, "w") as zf:
        zf.writestr("hello.txt", "hi")
    with pytest.raises(SparseposeError, match="missing"):
        dataset.load(other)
    with pytest.raises(SparseposeError, match="no such dataset file"):
        dataset.load(tmp_path / "absent.spd")


def test_truncated_file_is_a_clean_error(tmp_path):
    path = dataset.save(make_dataset(), tmp_path / "set.spd")
    raw = path.read_bytes()
    cut = tmp_path / "cut.spd"
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(SparseposeError, match="cut.spd"):
        dataset.load(cut)


def test_data_info_cli(tmp_path, capsys):
    path = dataset.save(make_dataset(), tmp_path / "set.spd")
    assert main(["data", "info", str(path), "--json"]) == 0
    out = capsys.readouterr().out
    assert '"frames": 200' in out and '"anna"' in out
    assert main(["data", "info", str(tmp_path / "missing.spd")]) == 2
    assert "error:" in capsys.readouterr().err


def test_relative_to_pelvis_makes_pelvis_identity_and_is_heading_invariant():
    ds = make_dataset()
    rel = preprocess.relative_to_pelvis(ds.quat.astype(np.float64))
    np.testing.assert_allclose(qt.angle(rel[:, 0]), 0, atol=1e-6)
    yaw = qt.from_axis_angle([0, 0, 1], 0.7)
    rel2 = preprocess.relative_to_pelvis(qt.multiply(yaw, ds.quat.astype(np.float64)))
    np.testing.assert_allclose(qt.angle_between(rel, rel2), 0, atol=1e-6)


def test_integer_downsampling_takes_every_nth_frame():
    ds = make_dataset(frames_per_trial=101)
    small = preprocess.downsample(ds, 10)
    assert small.frame_rate == pytest.approx(24.0)
    assert small.frames == 4 * 11
    for t_old, t_new in zip(ds.trials, small.trials, strict=True):
        np.testing.assert_allclose(
            small.quat[t_new.start : t_new.stop], ds.quat[t_old.start : t_old.stop : 10], atol=1e-7
        )


def test_slerp_resampling_interpolates_between_frames():
    q0 = qt.IDENTITY
    q1 = qt.from_axis_angle([0, 0, 1], np.deg2rad(30))
    quat = np.stack([q0, q1])[:, None, :]  # two frames at 10 Hz, one segment
    up = preprocess.resample_quat(quat, 10.0, 30.0)
    assert up.shape == (4, 1, 4)
    np.testing.assert_allclose(np.rad2deg(qt.angle(up[:, 0])), [0, 10, 20, 30], atol=1e-4)


def test_resample_rejects_bad_rate():
    with pytest.raises(SparseposeError, match="positive"):
        preprocess.resample(make_dataset(), 0)


def test_npose_calibration_recovers_segments_from_mounted_sensors():
    rng = np.random.default_rng(3)
    mounts = sensors.random_mounts(5, 40.0, rng)
    heading = qt.from_axis_angle([0, 0, 1], 0.4)  # subject faces some direction in the N-pose
    npose_segments = np.tile(heading, (5, 1))
    est_mounts = sensors.calibrate_mounts(sensors.simulate(npose_segments, mounts), npose_segments)
    np.testing.assert_allclose(qt.angle_between(est_mounts, mounts), 0, atol=1e-7)
    segs = qt.normalize(rng.normal(size=(30, 5, 4)))
    back = sensors.sensor_to_segment(sensors.simulate(segs, mounts), est_mounts)
    np.testing.assert_allclose(qt.angle_between(back, segs), 0, atol=1e-6)


def test_heading_noise_has_the_asked_spread_and_is_seeded():
    q = np.tile(qt.IDENTITY, (20000, 1))
    noise = sensors.NoiseModel(heading_deg=4.0)
    a = sensors.simulate(q, noise=noise, rng=np.random.default_rng(5))
    b = sensors.simulate(q, noise=noise, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    yaw = np.rad2deg(qt.heading(a))
    assert np.std(yaw) == pytest.approx(4.0, rel=0.05)
    # Heading noise does not tilt: the z axis stays vertical.
    np.testing.assert_allclose(qt.rotate(a, [0, 0, 1.0]), np.tile([0, 0, 1.0], (20000, 1)), atol=1e-9)


def test_empirical_heading_noise_draws_from_the_samples():
    q = np.tile(qt.IDENTITY, (1000, 1))
    noise = sensors.NoiseModel(heading_samples_deg=(2.0, 5.0))
    yaw = np.abs(np.rad2deg(qt.heading(sensors.simulate(q, noise=noise, rng=np.random.default_rng(1)))))
    assert set(np.round(yaw, 6)) == {2.0, 5.0}


def test_concatenate_merges_subjects_by_name():
    a, b = make_dataset(seed=1), make_dataset(seed=2)
    merged = dataset.concatenate([a, b])
    assert merged.subjects == ["anna", "ben"] and len(merged.trials) == 8
    assert merged.frames == a.frames + b.frames
    np.testing.assert_array_equal(merged.quat[a.frames :], b.quat)


def test_saved_files_get_ordinary_permissions(tmp_path):
    import os

    umask = os.umask(0o022)
    try:
        path = dataset.save(make_dataset(), tmp_path / "set.spd")
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_closed_output_pipe_is_not_a_traceback(tmp_path):
    import subprocess
    import sys

    path = dataset.save(make_dataset(frames_per_trial=5000), tmp_path / "set.spd")
    code = (
        "import sys; from sparsepose.cli import main\n"
        "class Closed:\n"
        "    def write(self, s): raise BrokenPipeError\n"
        "    def flush(self): pass\n"
        "    def fileno(self): return sys.__stdout__.fileno()\n"
        f"sys.stdout = Closed(); sys.exit(main(['data', 'info', {str(path)!r}]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 141 and "Traceback" not in proc.stderr
