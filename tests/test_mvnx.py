"""MVNX parsing: a hand-written file with known answers, malformed XML, and the shared exports."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.core import kinematics
from sparsepose.core import quaternion as qt
from sparsepose.core.body import JOINTS, PARENTS, REFERENCE_OFFSETS, SEGMENT_INDEX, SEGMENTS
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data import mvnx


def tiny_mvnx(quats: np.ndarray, positions: np.ndarray, rate: float = 120.0) -> str:
    """An MVNX with the 23 segments (points from the reference offsets, N-pose convention)."""
    seg_xml = []
    for i, s in enumerate(SEGMENTS):
        pts = [("p" if s != "Pelvis" else "pHipOrigin", np.zeros(3))] if s == "Pelvis" else []
        for c in range(1, 23):
            if PARENTS[c] == i:
                pts.append((JOINTS[c - 1], REFERENCE_OFFSETS[c]))
        body = "".join(
            f'<point label="{lab}"><pos_b>{v[0]:.6f} {v[1]:.6f} {v[2]:.6f}</pos_b></point>' for lab, v in pts
        )
        seg_xml.append(f'<segment label="{s}" id="{i + 1}"><points>{body}</points></segment>')
    frames = []
    ident = " ".join(["1 0 0 0"] * 23)
    frames.append(f'<frame time="0" type="npose"><orientation>{ident}</orientation>'
                  f'<position>{" ".join(["0 0 0"] * 23)}</position></frame>')  # fmt: skip
    for f in range(len(quats)):
        q = " ".join(f"{v:.9f}" for v in quats[f].ravel())
        p = " ".join(f"{v:.9f}" for v in positions[f].ravel())
        so = " ".join(f"{v:.9f}" for v in quats[f, [0, 8]].ravel())
        frames.append(f'<frame time="{f}" index="{f}" type="normal">\n<orientation>{q}</orientation>\n'
                      f"<position>{p}</position>\n<sensorOrientation>{so}</sensorOrientation>\n</frame>")  # fmt: skip
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<mvnx xmlns="http://www.xsens.com/mvn/mvnx" version="4">\n'
        '<mvn version="2019.0.0"/>\n'
        f'<subject label="s" frameRate="{rate:g}" segmentCount="23">\n<comment>tiny test</comment>\n'
        f"<segments>{''.join(seg_xml)}</segments>\n"
        '<sensors><sensor label="Pelvis"/><sensor label="RightUpperArm"/></sensors>\n'
        '<frames segmentCount="23">\n' + "\n".join(frames) + "\n</frames>\n</subject>\n</mvnx>\n"
    )


def _pose(n=3, seed=1):
    rng = np.random.default_rng(seed)
    q = qt.normalize(np.tile([1.0, 0, 0, 0], (n, 23, 1)) + 0.3 * rng.normal(size=(n, 23, 4)))
    pos = kinematics.joint_positions(q, REFERENCE_OFFSETS) + np.array([0.5, -1.0, 0.9])
    return q, pos


def test_tiny_mvnx_known_answers(tmp_path):
    q, pos = _pose()
    p = tmp_path / "tiny.mvnx"
    p.write_text(tiny_mvnx(q, pos))
    m = mvnx.read(p)
    assert m.frame_rate == 120.0 and m.frames == 3 and m.segments == list(SEGMENTS)
    assert m.sensors == ["Pelvis", "RightUpperArm"] and m.sensor_orientation.shape == (3, 2, 4)
    assert list(m.calibration) == ["npose"] and m.comment == "tiny test" and m.version == "2019.0.0"
    quat, x, off, ends, notes = m.to_model()
    np.testing.assert_allclose(quat, qt.canonical(q), atol=1e-6)  # N-pose convention: used as is
    np.testing.assert_allclose(x, pos[:, 0], atol=1e-6)
    np.testing.assert_allclose(off, REFERENCE_OFFSETS, atol=1e-6)
    assert not notes


def test_tpose_convention_arms_converted(tmp_path):
    # a T-pose-convention export: arm segments' identity has the arm lateral
    q, pos = _pose()
    qT = q.copy()
    for side, sign in (("Right", -1), ("Left", 1)):
        A = qt.from_axis_angle(np.array([1.0, 0, 0]), np.radians(90.0 * sign))
        for part in ("UpperArm", "ForeArm", "Hand"):
            i = SEGMENT_INDEX[side + part]
            qT[:, i] = qt.multiply(q[:, i], qt.conjugate(A))
    p = tmp_path / "t.mvnx"
    p.write_text(tiny_mvnx(qT, pos))
    quat, _x, off, _e, notes = mvnx.read(p).to_model()
    assert len(notes) == 2 and "T-pose" in notes[0]
    assert np.degrees(qt.angle_between(quat, q)).max() < 1e-3
    np.testing.assert_allclose(off, REFERENCE_OFFSETS, atol=1e-6)


@pytest.mark.parametrize(
    "mutate, pattern",
    [
        (lambda t: t[: len(t) // 2], r"line \d+: malformed MVNX XML"),
        (lambda t: t.replace("</segments>", "</segmentz>"), r"line 6: malformed MVNX XML"),
        (lambda t: t.replace("<orientation>1 0 0 0", "<orientation>1 0 x 0", 1), r"non-numeric value in <orientation>"),
        (lambda t: t.replace('frameRate="120"', 'frameRate="fast"'), r"frameRate 'fast' is not a number"),
    ],
)
def test_malformed_mvnx(tmp_path, mutate, pattern):
    q, pos = _pose(2)
    p = tmp_path / "bad.mvnx"
    p.write_text(mutate(tiny_mvnx(q, pos)))
    with pytest.raises(SparseposeError, match=pattern) as exc:
        mvnx.read(p)
    assert str(p) in str(exc.value)


def test_cli_malformed_mvnx(tmp_path, capsys):
    q, pos = _pose(2)
    p = tmp_path / "bad.mvnx"
    p.write_text(tiny_mvnx(q, pos)[:3000])
    out = tmp_path / "o.spd"
    assert main(["data", "import", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "error: " in err and str(p) in err and "line" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.shared_data
@pytest.mark.parametrize("name, version, frames, rate, calib", [
    ("Meri-020.mvnx", "4.2.4", 4, 240.0, ["npose", "tpose"]),
    ("test_mocap.mvnx", "2019.0.0", 112, 60.0, ["identity", "tpose", "tpose-isb"]),
])  # fmt: skip
def test_shared_mvnx(shared_data, name, version, frames, rate, calib):
    m = mvnx.read(shared_data / "mvnx" / name)
    assert m.version == version and m.frames == frames and m.frame_rate == rate
    assert sorted(m.calibration) == calib and len(m.segments) == 23 and m.sensors[0] == "Pelvis"
    assert m.sensor_orientation is not None and m.sensor_orientation.shape == (frames, len(m.sensors), 4)
    quat, x, off, ends, _notes = m.to_model()
    fk = kinematics.joint_positions(quat, off)
    true = m.position[:, m.segment_order()] - x[:, None]
    assert np.linalg.norm(fk - true, axis=-1).max() < 0.01  # metres
    # N-pose convention: the forearm hangs below the elbow (offset along -z)
    assert off[SEGMENT_INDEX["RightForeArm"], 2] < -0.2 and off[SEGMENT_INDEX["LeftHand"], 2] < -0.15
