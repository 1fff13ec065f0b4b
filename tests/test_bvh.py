"""BVH parsing, forward kinematics, rig mapping and bad-input errors (hand-written files)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sparsepose.cli import main
from sparsepose.core import kinematics
from sparsepose.core import quaternion as qt
from sparsepose.core.body import PARENTS, SEGMENT_INDEX
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.data import bvh, retarget, rigs

CHAIN = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT A
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT B
    {
      OFFSET 0 1 0
      CHANNELS 3 Xposition Yposition Zposition
      End Site
      {
        OFFSET 0 1 0
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 90 0 0 0 1 0
0 0 0 30 40 50 0 0 0 0 2 0
"""


def _write(tmp_path, text, name="x.bvh"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_chain_known_answer(tmp_path):
    b = bvh.read(_write(tmp_path, CHAIN))
    assert b.names == ["Hips", "A", "B"] and b.frames == 2 and b.frame_rate == 2.0
    rot, pos = bvh.forward_kinematics(b)
    # frame 0: root at (1,2,3), A rotated 90 deg about z, B keyed at (0,1,0) = its offset
    np.testing.assert_allclose(pos[0, 1], [1, 3, 3], atol=1e-12)
    np.testing.assert_allclose(pos[0, 2], [0, 3, 3], atol=1e-12)
    end = bvh.end_site_positions(b, rot, pos, 2)
    np.testing.assert_allclose(end[0], [-1, 3, 3], atol=1e-12)
    # frame 1: root rotation Z30 X40 Y50 intrinsic in the listed order
    want = Rotation.from_euler("ZXY", [30, 40, 50], degrees=True).as_matrix()
    np.testing.assert_allclose(qt.to_matrix(rot[1, 0]), want, atol=1e-12)
    # B's keyed position (0,2,0) replaces its offset
    np.testing.assert_allclose(pos[1, 2], pos[1, 1] + want @ [0, 2, 0], atol=1e-12)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_channel_orders(tmp_path, order):
    chans = " ".join(f"{a}rotation" for a in order)
    text = f"""HIERARCHY
ROOT R
{{
  OFFSET 0 0 0
  CHANNELS 3 {chans}
  End Site
  {{
    OFFSET 0 0 1
  }}
}}
MOTION
Frames: 1
Frame Time: 0.01
10 -70 25
"""
    b = bvh.read(_write(tmp_path, text))
    rot, _ = bvh.forward_kinematics(b)
    want = Rotation.from_euler(order, [10, -70, 25], degrees=True).as_matrix()
    np.testing.assert_allclose(qt.to_matrix(rot[0, 0]), want, atol=1e-12)


# -- a small human skeleton (Mixamo-like names, Y-up, facing +Z, cm, T-pose rest) ------------------
_SKEL = [
    # name, parent, offset
    ("Hips", None, (0, 100, 0)),
    ("Spine", "Hips", (0, 10, 0)), ("Spine1", "Spine", (0, 25, 0)), ("Neck", "Spine1", (0, 25, 0)),
    ("Head", "Neck", (0, 10, 0)),
    ("LeftShoulder", "Spine1", (3, 20, 0)), ("LeftArm", "LeftShoulder", (15, 0, 0)),
    ("LeftForeArm", "LeftArm", (28, 0, 0)), ("LeftHand", "LeftForeArm", (25, 0, 0)),
    ("RightShoulder", "Spine1", (-3, 20, 0)), ("RightArm", "RightShoulder", (-15, 0, 0)),
    ("RightForeArm", "RightArm", (-28, 0, 0)), ("RightHand", "RightForeArm", (-25, 0, 0)),
    ("LeftUpLeg", "Hips", (9, 0, 0)), ("LeftLeg", "LeftUpLeg", (0, -45, 0)),
    ("LeftFoot", "LeftLeg", (0, -44, 0)), ("LeftToeBase", "LeftFoot", (0, -6, 13)),
    ("RightUpLeg", "Hips", (-9, 0, 0)), ("RightLeg", "RightUpLeg", (0, -45, 0)),
    ("RightFoot", "RightLeg", (0, -44, 0)), ("RightToeBase", "RightFoot", (0, -6, 13)),
]  # fmt: skip
_ENDS = {"Head": (0, 20, 0), "LeftHand": (18, 0, 0), "RightHand": (-18, 0, 0), "LeftToeBase": (0, 0, 6),
         "RightToeBase": (0, 0, 6)}  # fmt: skip


def human_bvh(frames: np.ndarray, skel=_SKEL, rate=60.0, ends=None) -> str:
    """BVH text; ``frames`` (F, 3 + 3 * joints): root position then ZXY degrees per joint."""
    kids: dict[str | None, list] = {}
    for n, p, o in skel:
        kids.setdefault(p, []).append((n, o))
    out = ["HIERARCHY"]
    ends = _ENDS if ends is None else ends

    def emit(name, off, depth, root=False):
        pad = "  " * depth
        out.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        out.append(pad + "{")
        out.append(f"{pad}  OFFSET {off[0]} {off[1]} {off[2]}")
        ch = "CHANNELS 6 Xposition Yposition Zposition " if root else "CHANNELS 3 "
        out.append(pad + "  " + ch + "Zrotation Xrotation Yrotation")
        for n, o in kids.get(name, []):
            emit(n, o, depth + 1)
        if name in ends:
            e = ends[name]
            out.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET {e[0]} {e[1]} {e[2]}", pad + "  }"])
        out.append(pad + "}")

    n, _p, o = skel[0]
    emit(n, o, 0, root=True)
    out.extend(["MOTION", f"Frames: {len(frames)}", f"Frame Time: {1.0 / rate:.6f}"])
    out.extend(" ".join(f"{v:.6f}" for v in row) for row in frames)
    return "\n".join(out) + "\n"


def human_frames(n: int, seed: int = 0, amplitude: float = 25.0) -> np.ndarray:
    """Frame 0: T-pose (zeros, root at hip height); then smooth random joint rotations."""
    rng = np.random.default_rng(seed)
    nj = len(_SKEL)
    t = np.linspace(0, 1, n)[:, None]
    phase = rng.uniform(0, 2 * np.pi, 3 * nj)
    ang = amplitude * np.sin(2 * np.pi * t + phase) * (t > 0)
    pos = np.zeros((n, 3))
    pos[:, 1] = 100.0
    pos[:, 2] = 50 * t[:, 0]
    return np.concatenate([pos, ang], axis=1)


def test_human_rig_tpose_alignment_and_fk(tmp_path):
    path = _write(tmp_path, human_bvh(human_frames(40, amplitude=15.0)))
    b = bvh.read(path)
    m = rigs.resolve(b, "auto")
    assert m.rig == "names"
    assert b.names[m.joint["LeftUpperArm"]] == "LeftArm" and b.names[m.joint["RightLowerLeg"]] == "RightLeg"
    assert b.names[m.joint["L5"]] == "Spine" and b.names[m.joint["T8"]] == "Spine1"
    assert set(m.interp) == {"L3", "T12"}
    ref = retarget.find_reference([(b, m, 0)])
    assert ref.kind == "tpose-frame" and ref.frame == 0
    c = retarget.convert(b, m, ref.align)
    assert c.up == "+Y" and c.unit == "cm"
    q0 = c.quat[0]
    for s in ("Pelvis", "L5", "T8", "Neck", "Head", "LeftUpperLeg", "RightLowerLeg", "LeftFoot", "RightToe"):
        assert np.degrees(qt.angle(q0[SEGMENT_INDEX[s]])) < 1.0, s
    # T-pose arms = N-pose arms abducted 90 deg about the forward axis
    for side, sign in (("Left", 1), ("Right", -1)):
        want = qt.from_axis_angle(np.array([1.0, 0, 0]), sign * np.pi / 2)
        for part in ("UpperArm", "ForeArm", "Hand"):
            got = q0[SEGMENT_INDEX[side + part]]
            assert np.degrees(qt.angle_between(got, want)) < 1.0, side + part
    # offsets: N-pose bone vectors in metres (legs straight down, arm along -z)
    np.testing.assert_allclose(c.offsets[SEGMENT_INDEX["LeftLowerLeg"]], [0, 0, -0.45], atol=1e-6)
    np.testing.assert_allclose(c.offsets[SEGMENT_INDEX["RightForeArm"]], [0, 0, -0.28], atol=1e-6)
    np.testing.assert_allclose(c.offsets[SEGMENT_INDEX["LeftUpperLeg"]], [0, 0.09, 0], atol=1e-6)
    # forward kinematics of the imported orientations reproduces the BVH joint positions
    fk = kinematics.joint_positions(c.quat, c.offsets)
    true = c.joints - c.joints[:, :1]
    err = np.linalg.norm(fk - true, axis=-1)
    # the spine distribution (2 rig joints for 4 segments) costs a few cm under large bends ...
    assert err.max() < 0.04 and err.mean() < 0.01
    # ... while the legs hang off the pelvis exactly, and every limb bone is exact
    legs = [SEGMENT_INDEX[s] for s in ("RightUpperLeg", "LeftLowerLeg", "RightFoot", "LeftToe")]
    assert err[:, legs].max() < 1e-6
    for s in ("LeftForeArm", "RightHand", "LeftToe", "RightLowerLeg"):
        i, p = SEGMENT_INDEX[s], PARENTS[SEGMENT_INDEX[s]]
        np.testing.assert_allclose(fk[:, i] - fk[:, p], true[:, i] - true[:, p], atol=1e-6)


def test_zup_and_inch_units(tmp_path):
    # the same skeleton with z up (y -> z, z -> -y) and in inches: same orientations after import
    skel = [(n, p, (o[0] / 2.54, -o[2] / 2.54, o[1] / 2.54)) for n, p, o in _SKEL]
    fr = human_frames(5, amplitude=0.0)
    fr[:, :3] = fr[:, [0, 2, 1]] * [1, -1, 1] / 2.54
    ends = {k: (v[0] / 2.54, -v[2] / 2.54, v[1] / 2.54) for k, v in _ENDS.items()}
    text = human_bvh(fr, skel, ends=ends)
    b = bvh.read(_write(tmp_path, text))
    m = rigs.resolve(b)
    c = retarget.convert(b, m, retarget.find_reference([(b, m, 0)]).align)
    assert c.up == "+Z" and c.unit == "inch"
    assert np.degrees(qt.angle(c.quat[0, SEGMENT_INDEX["LeftLowerLeg"]])) < 1.0
    np.testing.assert_allclose(c.offsets[SEGMENT_INDEX["LeftLowerLeg"]], [0, 0, -0.45], atol=1e-4)


def test_unmappable_rig_names_missing_segments(tmp_path):
    skel = [s for s in _SKEL if "Leg" not in s[0] and "Foot" not in s[0] and "Toe" not in s[0]]
    b = bvh.read(_write(tmp_path, human_bvh(np.zeros((1, 3 + 3 * len(skel))), skel)))
    with pytest.raises(SparseposeError, match="cannot map segments.*RightUpperLeg"):
        rigs.resolve(b, "names")
    with pytest.raises(SparseposeError, match="unknown rig"):
        rigs.resolve(b, "nosuchrig")


# -- bad input -------------------------------------------------------------------------------------
_BAD = {
    "truncated-hierarchy": (CHAIN.split("MOTION")[0][:120], r"line 6: file ends early"),
    "malformed-hierarchy": (CHAIN.replace("  JOINT A\n  {", "  JOINT A\n  (", 1),
                            r"line 7: expected '\{' after joint 'A'"),
    "unknown-keyword": (CHAIN.replace("End Site", "Endd Site"), r"line 14: unexpected 'Endd'"),
    "bad-channel": (CHAIN.replace("Zrotation Yrotation Xrotation", "Zrotation Yrotation Wrotation"),
                    r"line 9: unknown channel 'Wrotation'"),
    "channel-count": (CHAIN.replace("0 0 0 30 40 50 0 0 0 0 2 0", "0 0 0 30 40 50 0 0 0 0 2"),
                      r"line 25: motion line has 11 values, the hierarchy has 12"),
    "non-numeric": (CHAIN.replace("30 40 50", "30 abc 50"), r"line 25: non-numeric value 'abc'"),
    "too-few-frames": (CHAIN.replace("Frames: 2", "Frames: 3"), r"line 25: file ends after 2 of 3"),
    "too-many-frames": (CHAIN.replace("Frames: 2", "Frames: 1"), r"line 25: more motion lines than the 1"),
    "truncated-motion": (CHAIN[: CHAIN.index("0 0 0 30") + 8], r"line 25: motion line has 4 values"),
    "no-motion": (CHAIN.split("MOTION")[0], r"line 20: file ends early .*MOTION"),
    "bad-frame-time": (CHAIN.replace("Frame Time: 0.5", "Frame Time: x"), r"line 23: frame time 'x'"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(_BAD))
def test_bad_input_names_file_and_line(tmp_path, case):
    text, pattern = _BAD[case]
    p = _write(tmp_path, text, f"{case}.bvh")
    with pytest.raises(SparseposeError, match=pattern) as exc:
        bvh.read(p)
    assert str(exc.value).startswith(str(p))


@pytest.mark.parametrize("case", ["truncated-hierarchy", "channel-count", "non-numeric", "too-few-frames"])
def test_cli_bad_input_exit_2_no_output(tmp_path, capsys, case):
    text, pattern = _BAD[case]
    p = _write(tmp_path, text, f"{case}.bvh")
    out = tmp_path / "out.spd"
    rc = main(["data", "import", str(p), "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 2
    last = cap.err.strip().splitlines()[-1]
    assert last.startswith("error: ") and str(p) in last and "line" in last
    assert "Traceback" not in cap.err and sum(ln.startswith("error") for ln in cap.err.splitlines()) == 1
    assert not out.exists() and not list(tmp_path.glob(".out.spd*"))
