"""``sparsepose data import``: folders, subject rules, labels, resampling, and the shared recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_bvh import human_bvh, human_frames

from sparsepose.cli import main
from sparsepose.core import dataset, kinematics
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data import bvh, importer, retarget, rigs


def _tree(tmp_path):
    (tmp_path / "alice").mkdir(parents=True)
    (tmp_path / "bob").mkdir()
    (tmp_path / "alice" / "walk.bvh").write_text(human_bvh(human_frames(61, 1, 15.0), rate=60))
    (tmp_path / "alice" / "jump.bvh").write_text(human_bvh(human_frames(31, 2, 15.0), rate=60))
    (tmp_path / "bob" / "dance.bvh").write_text(human_bvh(human_frames(16, 3, 15.0), rate=30))
    return tmp_path


def test_import_folders_subjects_and_resampling(tmp_path, capsys):
    root = _tree(tmp_path)
    ds = importer.import_paths([root], subject_rule="folder", rig="auto", progress=False)
    assert ds.subjects == ["alice", "bob"] and ds.frame_rate == 60.0
    assert [t.activity for t in ds.trials] == ["jump", "walk", "dance"]
    # frame 0 of every file is a T-pose followed by a jump into motion: a prepended T-pose, dropped;
    # bob's remaining 15 frames at 30 Hz (0.467 s) become 29 frames at 60 Hz
    assert [t.frames for t in ds.trials] == [30, 60, 29] and ds.meta["dropped_tpose_frames"] == 3
    assert "resampling 1 files from 30 Hz to 60 Hz" in capsys.readouterr().err
    assert ds.meta["rig"] == "names" and ds.meta["up_axis"] == "+Y" and ds.meta["units"] == ["cm"]
    assert ds.offsets.shape == (2, 23, 3)
    ds.validate()
    by_file = importer.import_paths([root / "alice" / "walk.bvh"], subject_rule="file", rig="names", progress=False)
    assert by_file.subjects == ["walk"]
    fixed = importer.import_paths([root], subject_rule="Carol", rig="auto", progress=False)
    assert fixed.subjects == ["Carol"] and len(fixed.trials) == 3


def test_import_cli_roundtrip_and_errors(tmp_path, capsys):
    root = _tree(tmp_path / "data")
    out = tmp_path / "out.spd"
    assert main(["data", "import", str(root), "--out", str(out)]) == 0
    ds = dataset.load(out)
    assert ds.frames == 119 and len(ds.subjects) == 2
    capsys.readouterr()
    # unknown rig, missing path, wrong suffix: exit 2, one error line
    for args in (["--rig", "bogus"], ["--subject", "style"]):
        assert main(["data", "import", str(root), "--out", str(tmp_path / "x.spd"), *args]) == 2
        err = capsys.readouterr().err
        assert err.strip().splitlines()[-1].startswith("error: ") and "Traceback" not in err
    assert main(["data", "import", str(tmp_path / "nope"), "--out", str(tmp_path / "x.spd")]) == 2
    (tmp_path / "a.txt").write_text("x")
    assert main(["data", "import", str(tmp_path / "a.txt"), "--out", str(tmp_path / "x.spd")]) == 2
    assert not (tmp_path / "x.spd").exists()


def test_find_files_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SparseposeError, match="no .bvh or .mvnx files"):
        importer.find_files([tmp_path / "empty"])
    assert importer.nice_rate(1 / 0.016667) == 60.0 and importer.nice_rate(29.5) == 29.5


# -- shared recordings -----------------------------------------------------------------------------
def _fk_error_cm(path, ref=None):
    b = bvh.read(path)
    m = rigs.resolve(b)
    drop, _ = retarget.tpose_first_frame(b, m)
    ref = ref or retarget.find_reference([(b, m, int(drop))])
    c = retarget.convert(b, m, ref.align, frames=slice(int(drop), None))
    fk = kinematics.joint_positions(c.quat, c.offsets)
    err = np.linalg.norm(fk - (c.joints - c.joints[:, :1]), axis=-1) * 100
    return err, c, drop


@pytest.mark.shared_data
def test_shared_cmu_fk_reproduces_joint_positions(shared_data):
    cmu = shared_data / "cmu"
    # 007_03: a prepended T-pose frame; 002_01: the RL_BoneRoot (Z-up offsets + root rotation) variant
    b7 = bvh.read(cmu / "007" / "007_03.bvh")
    m7 = rigs.resolve(b7)
    assert m7.rig == "cc" and retarget.tpose_first_frame(b7, m7)[0]
    ref = retarget.find_reference([(b7, m7, 1)])
    assert ref.kind == "tpose-frame"
    for f in ("007/007_03.bvh", "002/002_01.bvh", "005/005_04.bvh"):
        err, c, _ = _fk_error_cm(cmu / f, ref)
        assert c.up == "+Y" and c.unit == "cm"
        assert err.mean() < 1.0 and err.max() < 4.0, (f, err.mean(), err.max())
        # the legs hang off the pelvis exactly (no twist bones in the chain)
        assert err[:, 15:].max() < 0.5


@pytest.mark.shared_data
def test_shared_bandai_fk(shared_data):
    err, c, drop = _fk_error_cm(shared_data / "bandai-namco-1" / "data" / "dataset-1_walk_normal_001.bvh")
    assert not drop and c.unit == "cm" and c.up == "+Y"
    assert err.mean() < 1.0 and err.max() < 3.0


@pytest.mark.shared_data
def test_shared_import_labels(shared_data, tmp_path):
    cmu = shared_data / "cmu"
    ds = importer.import_paths([cmu / "002" / "002_01.bvh", cmu / "007" / "007_03.bvh"], "folder", "auto", False)
    assert ds.subjects == ["002", "007"] and [t.activity for t in ds.trials][0] == "walk"
    assert ds.meta["dropped_tpose_frames"] == 1 and ds.meta["rig"] == "cc"
    assert ds.trials[1].frames == bvh.read(cmu / "007" / "007_03.bvh").frames - 1
    bn = shared_data / "bandai-namco-1" / "data"
    files = [bn / "dataset-1_walk_normal_001.bvh", bn / "dataset-1_bow_tired_001.bvh"]
    lab = json.loads(files[1].with_suffix(".json").read_text())
    assert lab["style"] == 10  # tired, per cfg/style_label.txt
    ds = importer.import_paths(files, "style", "auto", False)
    assert ds.subjects == ["normal", "tired"] and [t.activity for t in ds.trials] == ["walk", "bow"]
    assert ds.frame_rate == 30.0 and ds.meta["rig"] == "bandai"
    mv = importer.import_paths([shared_data / "mvnx" / "test_mocap.mvnx"], "file", "auto", False)
    assert mv.frames == 112 and mv.frame_rate == 60.0
