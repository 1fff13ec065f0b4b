"""Skeleton drawings: a dataset frame and side-by-side poses."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.core import body, kinematics
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data import synth, view

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def ds():
    return synth.generate(subjects=1, minutes=0.2, rate=60.0, seed=5)


def test_draw_frame_writes_png_and_refuses_overwrite(ds, tmp_path):
    out = tmp_path / "f.png"
    assert view.draw_frame(ds, 10, out, overwrite=False) == out
    assert out.read_bytes()[:8] == PNG
    before = out.read_bytes()
    with pytest.raises(SparseposeError, match="already exists"):
        view.draw_frame(ds, 20, out, overwrite=False)
    assert out.read_bytes() == before
    view.draw_frame(ds, ds.frames - 1, out, overwrite=True)
    assert out.read_bytes() != before
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]  # no temporary files left


def test_unknown_image_format_is_a_clean_error(ds, tmp_path):
    with pytest.raises(SparseposeError, match="cannot draw"):
        view.draw_frame(ds, 0, tmp_path / "pose.xyz")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("frame", [-1, 10**9])
def test_bad_frame_names_the_range(ds, tmp_path, frame):
    with pytest.raises(SparseposeError, match=rf"0\.\.{ds.frames - 1}"):
        view.draw_frame(ds, frame, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_draw_poses_side_by_side(ds, tmp_path):
    q = np.asarray(ds.quat[[5, 500]], dtype=float)
    p = kinematics.joint_positions(q, ds.offsets[0], ds.ends[0])
    assert p.shape == (2, body.NUM_SEGMENTS + len(body.LEAVES), 3)
    out = view.draw_poses([p[0], p[1]], ["true", "estimated"], tmp_path / "cmp.png")
    assert out.read_bytes()[:8] == PNG
    # Without ends (23 joints) works too; bad shapes and mismatched titles are clean errors.
    view.draw_poses([p[0, :23]], None, tmp_path / "one.png", views=("front", "side", "top"))
    with pytest.raises(SparseposeError):
        view.draw_poses([np.zeros((5, 3))], None, tmp_path / "bad.png")
    with pytest.raises(SparseposeError):
        view.draw_poses([p[0]], ["a", "b"], tmp_path / "bad.png")
    with pytest.raises(SparseposeError, match="already exists"):
        view.draw_poses([p[0]], None, tmp_path / "cmp.png", overwrite=False)


def test_bones_cover_the_tree_with_side_colours():
    assert len(view.BONES) == body.NUM_SEGMENTS - 1 + len(body.LEAVES)
    names = {n for _, _, n in view.BONES}
    assert view._colour("LeftForeArm") == view.LEFT_COLOUR
    assert view._colour("RightToe") == view.RIGHT_COLOUR
    assert view._colour("T8") == view.MID_COLOUR
    assert "Head" in names
