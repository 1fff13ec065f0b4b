"""Hostile text inputs (issue 16): MVNX with DTDs and entities, BVH beyond its bounds, resampling
and synthesis that would not fit in memory. Each must end in a SparseposeError (exit 2 from the
CLI) before the work or the allocation starts."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from test_bvh import CHAIN, human_bvh, human_frames
from test_core_dataset import make_dataset
from test_mvnx import _pose, tiny_mvnx

from sparsepose.cli import main
from sparsepose.core import resources
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data import bvh, mvnx, preprocess


def _mvnx_text() -> str:
    q, pos = _pose(2)
    return tiny_mvnx(q, pos)


def _with_dtd(text: str, dtd: str, label: str) -> str:
    head, rest = text.split("\n", 1)
    return head + "\n" + dtd + "\n" + rest.replace("<comment>tiny test</comment>", f"<comment>{label}</comment>", 1)


LAUGHS = (
    "<!DOCTYPE mvnx ["
    + '<!ENTITY a0 "lol">'
    + "".join(f'<!ENTITY a{i} "{("&a" + str(i - 1) + ";") * 10}">' for i in range(1, 9))
    + "]>"
)


@pytest.mark.parametrize(
    ("dtd", "label"),
    [
        ('<!DOCTYPE mvnx [<!ENTITY big "' + "x" * 3000 + '">]>', "&big;&big;&big;"),
        (LAUGHS, "&a8;"),
        ('<!DOCTYPE mvnx [<!ENTITY ext SYSTEM "file:///etc/passwd">]>', "&ext;"),
        ('<!DOCTYPE mvnx SYSTEM "http://example.invalid/mvnx.dtd">', "plain"),
    ],
    ids=["internal-entity", "billion-laughs", "external-entity", "external-dtd"],
)
def test_mvnx_dtds_and_entities_are_refused_not_expanded(tmp_path, dtd, label):
    p = tmp_path / "evil.mvnx"
    p.write_text(_with_dtd(_mvnx_text(), dtd, label))
    with pytest.raises(SparseposeError, match="must not contain DTDs or entity declarations"):
        mvnx.read(p)


def test_mvnx_cli_refuses_entities_with_exit_2_and_no_output(tmp_path, capsys):
    p = tmp_path / "evil.mvnx"
    p.write_text(_with_dtd(_mvnx_text(), LAUGHS, "&a8;"))
    out = tmp_path / "out.spd"
    assert main(["data", "import", str(p), "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith("error: ")
    assert not out.exists()


def test_mvnx_non_finite_and_absurd_rate(tmp_path):
    text = _mvnx_text()
    bad = tmp_path / "nan.mvnx"
    bad.write_text(text.replace("<position>", "<position>nan ", 1).replace("0 0 0</position>", "0 0</position>", 1))
    with pytest.raises(SparseposeError, match="non-finite"):
        mvnx.read(bad)
    fast = tmp_path / "fast.mvnx"
    fast.write_text(text.replace('frameRate="120"', 'frameRate="1e9"'))
    with pytest.raises(SparseposeError, match="frameRate"):
        mvnx.read(fast)


@pytest.mark.parametrize(
    ("old", "new", "expect"),
    [
        ("OFFSET 0 1 0\n    CHANNELS 3 Z", "OFFSET 0 inf 0\n    CHANNELS 3 Z", "non-finite"),
        ("Frame Time: 0.5", "Frame Time: 1e-300", "frame time"),
        ("Frame Time: 0.5", "Frame Time: nan", "frame time"),
        ("Frames: 2", "Frames: 99999999999999", "file ends after 2"),
        ("1 2 3 0 0 0 90", "1 2 3 0 0 0 1e999", "non-finite"),
    ],
)
def test_bvh_bounds(tmp_path, old, new, expect):
    assert old in CHAIN
    p = tmp_path / "x.bvh"
    p.write_text(CHAIN.replace(old, new, 1))
    with pytest.raises(SparseposeError, match=expect):
        bvh.read(p)


def test_bvh_joint_count_is_bounded(tmp_path):
    deep = ["HIERARCHY", "ROOT r", "{", "OFFSET 0 0 0", "CHANNELS 0"]
    for i in range(bvh.MAX_JOINTS + 5):
        deep += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 0"]
    deep += ["}"] * (bvh.MAX_JOINTS + 6) + ["MOTION", "Frames: 0", "Frame Time: 0.1"]
    p = tmp_path / "deep.bvh"
    p.write_text("\n".join(deep))
    with pytest.raises(SparseposeError, match=f"more than {bvh.MAX_JOINTS} joints"):
        bvh.read(p)


def test_bvh_parse_memory_is_checked_before_reading(tmp_path, monkeypatch):
    p = tmp_path / "x.bvh"
    p.write_text(CHAIN)
    monkeypatch.setenv(resources.ENV_VAR, "1K")
    with pytest.raises(SparseposeError, match="parsing this BVH file needs about"):
        bvh.read(p)


def test_resampling_beyond_the_memory_limit_is_refused_before_allocating(monkeypatch):
    monkeypatch.setenv(resources.ENV_VAR, "1G")
    ds = make_dataset()
    assert preprocess.resampled_frames(ds, 480.0) == sum(2 * (t.frames - 1) + 1 for t in ds.trials)
    with pytest.raises(SparseposeError, match="resampling 200 frames from 240 to 1e\\+07 Hz"):
        preprocess.resample(ds, 1e7)


def test_import_rate_1e7_is_refused_quickly(tmp_path, capsys, monkeypatch):
    # Issue 16: `data import FILE.bvh --rate 1e7` grew until the kernel killed it. The option is
    # bounded, and within the bounds the resampled size is checked against the memory limit.
    src = tmp_path / "walk.bvh"
    src.write_text(human_bvh(human_frames(400, 1, 15.0), rate=60))
    out = tmp_path / "o.spd"
    proc = subprocess.run(
        [sys.executable, "-m", "sparsepose.cli", "data", "import", str(src), "--out", str(out), "--rate", "1e7"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and "--rate: must be ≤ 10000, not 1e7" in proc.stderr.splitlines()[-1]
    monkeypatch.setenv(resources.ENV_VAR, "16M")
    assert main(["data", "import", str(src), "--out", str(out), "--rate", "9000"]) == 2
    assert "memory limit" in capsys.readouterr().err
    assert not out.exists()


def test_synth_beyond_the_memory_limit_is_refused(tmp_path, capsys):
    out = tmp_path / "s.spd"
    assert main(["data", "synth", "--out", str(out), "--subjects", "1000", "--minutes", "1e6"]) == 2
    assert "memory limit" in capsys.readouterr().err
    assert not out.exists()


def test_frames_estimate_is_exact_integers():
    assert resources.array_bytes((10**12, 23, 4), 4) == 368 * 10**12
    with pytest.raises(SparseposeError, match="not finite"):
        resources.check_frames(float("inf"), "x")
    assert np.isfinite(resources.memory_limit())


def test_malformed_label_files_beside_recordings_do_not_break_an_import(tmp_path):
    # Side files are best-effort labels: a broken one leaves the file-name labels, never a traceback.
    from sparsepose.trainer.data import importer

    folder = tmp_path / "cmu" / "01"
    folder.mkdir(parents=True)
    (folder / "01_02.bvh").write_text(human_bvh(human_frames(20, 1, 15.0), rate=60))
    (tmp_path / "cmu" / "cmu_index.csv").write_text(
        'Subject,Trial #,Motion Description\n1,2,"' + "x" * 200_000 + '"\n1,"3\n'
    )
    importer._cmu_cache.clear()
    assert isinstance(importer.activity_of(folder / "01_02.bvh"), str)
