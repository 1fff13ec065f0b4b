"""The synthetic generator: determinism, validity, joint limits, the activity table, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.core import dataset, kinematics
from sparsepose.core import quaternion as qt
from sparsepose.core.body import JOINTS
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data import synth
from sparsepose.trainer.data import synth_model as sm
from sparsepose.trainer.data.preprocess import relative_to_pelvis


@pytest.fixture(scope="module")
def small() -> dataset.Dataset:
    return synth.generate(subjects=2, minutes=0.2, rate=240.0, seed=0)


@pytest.fixture(scope="module")
def medium() -> dataset.Dataset:
    # Three repetitions of every activity at realistic trial lengths (24 Hz keeps it small).
    return synth.generate(subjects=2, minutes=6.0, rate=24.0, seed=1)


def test_same_seed_same_bytes_different_seed_differs(small):
    again = synth.generate(subjects=2, minutes=0.2, rate=240.0, seed=0)
    assert small.quat.dtype == np.float32 and small.position.dtype == np.float32
    assert small.quat.tobytes() == again.quat.tobytes()
    assert small.position.tobytes() == again.position.tobytes()
    assert np.array_equal(small.offsets, again.offsets) and np.array_equal(small.npose, again.npose)
    assert [t.__dict__ for t in small.trials] == [t.__dict__ for t in again.trials]
    other = synth.generate(subjects=2, minutes=0.2, rate=240.0, seed=1)
    assert not np.array_equal(small.quat, other.quat)
    assert not np.array_equal(small.offsets, other.offsets)


def test_subjects_are_independent_of_how_many_are_generated(small):
    one = synth.generate(subjects=1, minutes=0.2, rate=240.0, seed=0)
    n = one.frames
    assert np.array_equal(one.quat, small.quat[:n])


def test_shapes_sizes_and_unit_norms(small):
    assert small.frames == 2 * round(0.2 * 60 * 240)
    assert small.quat.shape == (small.frames, 23, 4)
    assert small.offsets.shape == (2, 23, 3) and small.ends.shape == (2, 23, 3)
    assert small.npose.shape == (2, 23, 4)
    norms = np.linalg.norm(small.quat.astype(np.float64), axis=-1)
    assert np.abs(norms - 1).max() < 1e-5
    small.validate()
    # Trials tile the frames in order, each belongs to one subject.
    assert small.trials[0].start == 0 and small.trials[-1].stop == small.frames
    assert all(a.stop == b.start for a, b in zip(small.trials, small.trials[1:], strict=False))
    assert np.all(small.frame_subject() >= 0)


def test_every_activity_present_and_mapped_to_the_paper(small, medium):
    for ds in (small, medium):
        assert set(ds.activities()) == set(synth.ACTIVITIES)
        for s in range(len(ds.subjects)):
            assert {ds.trials[i].activity for i in ds.trials_where(subject=s)} == set(synth.ACTIVITIES)
    trials = {a.trial for a in synth.ACTIVITIES.values()}
    assert trials == set(range(1, 17))
    assert {a.cls for a in synth.ACTIVITIES.values()} == {"gait", "sport", "adl"}
    for t in (1, 2, 3):
        assert all(synth.ACTIVITIES[a].cls == "gait" for a in synth.PAPER_TRIALS[t])
    for t in range(4, 10):
        assert all(synth.ACTIVITIES[a].cls == "sport" for a in synth.PAPER_TRIALS[t])
    for t in range(10, 17):
        assert all(synth.ACTIVITIES[a].cls == "adl" for a in synth.PAPER_TRIALS[t])
    # The Table 3 test cases.
    assert set(synth.PAPER_TRIALS[1]) == {"walk", "jog", "sprint"}
    assert synth.PAPER_TRIALS[2] == ("walk_carry",)
    assert set(synth.PAPER_TRIALS[4]) == {"jumps", "hops"}
    assert set(synth.PAPER_TRIALS[5]) == {"lunges", "squats", "jumping_jacks"}
    assert synth.activity_trial("pick_up") == 11 and synth.activity_trial("drink_seated") == 12
    assert synth.activity_class("crawling") == "sport"
    with pytest.raises(SparseposeError, match="unknown activity"):
        synth.activity_trial("juggling")
    assert medium.meta["activities"]["walk_carry"] == {"trial": 2, "class": "gait"}


def test_three_repetitions_and_names(medium):
    per = [t for t in medium.trials if t.subject == 0 and t.activity == "squats"]
    assert len(per) == 3
    assert [t.name for t in per] == [f"synth01_t05_squats_{r}" for r in (1, 2, 3)]


def test_joint_limits_are_respected(medium):
    ang = kinematics.joint_angles(np.asarray(medium.quat, dtype=np.float64))
    lim = sm.joint_limits()
    tol = np.deg2rad(0.05)
    low = ang < lim[..., 0] - tol
    high = ang > lim[..., 1] + tol
    bad = [(JOINTS[j], d) for j, d in np.argwhere(low.any(0) | high.any(0))]
    assert not bad, f"joint limits exceeded at {bad}"
    knee = [JOINTS.index("jRightKnee"), JOINTS.index("jLeftKnee")]
    elbow = [JOINTS.index("jRightElbow"), JOINTS.index("jLeftElbow")]
    # No knee hyperextension, at most 150°; elbow 0..150° (flexion reads negative about y).
    assert ang[:, knee, 0].min() >= -tol and ang[:, knee, 0].max() <= np.deg2rad(150) + tol
    assert ang[:, elbow, 0].max() <= tol and ang[:, elbow, 0].min() >= -np.deg2rad(150) - tol
    # The activities use their range: deep knee flexion and raised arms occur.
    assert ang[:, knee, 0].max() > np.deg2rad(100)


def test_limits_table_matches_joint_angle_convention():
    lim = sm.joint_limits(degrees=True)
    knee = JOINTS.index("jRightKnee")
    hip = JOINTS.index("jLeftHip")
    assert tuple(lim[knee, 0]) == (0.0, 150.0)
    assert tuple(lim[hip, 0]) == (-125.0, 20.0)  # hip flexion reads negative about y
    assert np.all(lim[..., 0] <= lim[..., 1])
    # Abduction (middle Cardan angle) stays away from gimbal lock so angles decompose uniquely.
    assert np.abs(lim[:, 1]).max() < 90


def test_calibration_standing_at_trial_start(medium):
    rate = medium.frame_rate
    for t in medium.trials[:10]:
        q = relative_to_pelvis(np.asarray(medium.quat[t.start : t.start + int(0.8 * rate)], dtype=np.float64))
        npose = relative_to_pelvis(medium.npose[t.subject].astype(np.float64))
        assert np.degrees(qt.angle_between(q, npose[None])).max() < 6.0


def test_walking_turns_around_at_the_end_of_the_walkway():
    ds = synth.generate(subjects=1, minutes=25.0, rate=10.0, seed=2)  # full-length trials, few frames
    heading = qt.heading(np.asarray(ds.quat[:, 0], dtype=np.float64))
    for t in ds.trials:
        if t.activity == "walk":
            h = np.unwrap(heading[t.start : t.stop])
            assert h.max() - h.min() > np.pi / 2
            xy = ds.position[t.start : t.stop, :2]
            assert np.ptp(xy, axis=0).max() > 5.0  # it travels metres


def test_motion_is_varied(medium):
    q = np.asarray(medium.quat, dtype=np.float64)
    heading = qt.heading(q[:, 0])
    starts = np.array([heading[t.start] for t in medium.trials])
    assert np.std(np.cos(starts)) > 0.3  # world heading varies between trials
    # Pelvis inclination varies (bending, sitting, crawling, lying).
    tilt = np.degrees(qt.angle(qt.remove_heading(q[:, 0])))
    assert tilt.max() > 60 and np.percentile(tilt, 20) < 10
    # Pelvis height: standing ~1 m, lower when sitting or crawling; never below the floor.
    z = medium.position[:, 2]
    assert z.min() > 0.0 and 0.8 < np.median(z) < 1.2
    # Subjects differ in height and the same activity differs between repetitions.
    assert len({round(float(o[4, 2]), 4) for o in medium.offsets}) == 2
    reps = [t for t in medium.trials if t.subject == 0 and t.activity == "squats"]
    a, b = (np.asarray(medium.quat[t.start : t.start + 60]) for t in reps[:2])
    assert not np.allclose(a, b, atol=1e-2)


def test_not_trivially_separable(medium):
    """Upper-arm orientation (pelvis frame) must not determine the forearm: k-NN leaves an error."""
    rel = relative_to_pelvis(np.asarray(medium.quat, dtype=np.float64))
    rel = qt.canonical(rel)
    fs = medium.frame_subject()
    x = rel[:, [8, 12, 16, 20]].reshape(len(rel), -1)  # upper arms and legs (configuration A)
    y = rel[:, [9, 13, 17, 21]]
    tr, te = fs == 0, fs == 1
    xtr, ytr, xte, yte = x[tr][::3], y[tr][::3], x[te][::5], y[te][::5]
    d = ((xte[:, None, :] - xtr[None, :, :]) ** 2).sum(-1)
    nn = d.argmin(1)
    err = np.degrees(qt.angle_between(ytr[nn], yte)).mean()
    assert err > 3.0


def test_parameter_validation():
    for kw in ({"subjects": 0}, {"subjects": 1.5}, {"minutes": 0}, {"minutes": -1}, {"rate": 0},
               {"minutes": float("nan")}, {"rate": 1.0, "minutes": 0.1}):  # fmt: skip
        with pytest.raises(SparseposeError):
            synth.generate(**{"subjects": 1, "minutes": 0.2, "rate": 240.0, **kw})


def test_cli_synth_info_and_view(tmp_path, capsys):
    out = tmp_path / "s.spd"
    assert main(["data", "synth", "--out", str(out), "--subjects", "2", "--minutes", "0.2", "--rate", "120",
                 "--seed", "3"]) == 0  # fmt: skip
    assert "2 subjects" in capsys.readouterr().out
    ds = dataset.load(out)
    assert ds.frames == 2 * round(0.2 * 60 * 120) and ds.meta["seed"] == 3
    assert main(["data", "synth", "--out", str(out), "--minutes", "0.2"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["data", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert set(info["activities"]) == set(synth.ACTIVITIES) and len(info["subjects"]) == 2
    assert main(["data", "info", str(out)]) == 0
    assert "synth02" in capsys.readouterr().out
    png = tmp_path / "pose.png"
    assert main(["data", "view", str(out), "--frame", "100", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["data", "view", str(out), "--frame", "100", "--out", str(png)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["data", "view", str(out), "--frame", "999999", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "out of range" in err and "Traceback" not in err
    assert not (tmp_path / "x.png").exists()
    assert main(["data", "synth", "--out", str(tmp_path / "bad.spd"), "--subjects", "0"]) == 2
    assert "subjects" in capsys.readouterr().err and not (tmp_path / "bad.spd").exists()


def test_cli_downsample(tmp_path):
    out = tmp_path / "d.spd"
    assert main(["data", "synth", "--out", str(out), "--subjects", "1", "--minutes", "0.2",
                 "--downsample", "10"]) == 0  # fmt: skip
    ds = dataset.load(out)
    assert ds.frame_rate == 24.0 and set(ds.activities()) == set(synth.ACTIVITIES)
