"""BVH kinematics of a mapped skeleton: segment orientations in the model's N-pose convention.

Given a :class:`.rigs.Mapping`, these rules (also in docs/data_sources.md) turn BVH joint rotations
into the 23 segment orientations, pelvis positions, offsets and ends of the model:

* **Alignment to the N-pose** (identity = the model's N-pose). From a reference pose (a T-pose
  frame, the rest pose if it is a T- or N-pose, or else the most N-pose-like frame; see
  :func:`pose_scores`) a segment frame ``F_s`` is built from joint positions: trunk, neck and head
  long axis ``z`` = proximal joint -> next joint up, lateral ``y`` = the hip line (left hip - right
  hip); shoulders: ``y`` = +-(clavicle -> shoulder joint), ``z`` up; arms, legs, hands: ``z`` =
  distal -> proximal (the limb points down in the N-pose), ``x`` = forward; feet and toes: ``x`` = the
  bone's horizontal direction, ``z`` = up. Forward = left x up. Then ``A_s = G_s(ref)^-1 F_s`` and
  ``q_s(t) = C G_s(t) A_s``, with ``C`` the axis change from the BVH world to x forward, y left,
  z up. In a T-pose reference the arm frames come out as the N-pose arm frames abducted by 90
  degrees (palms down in the T-pose = palms facing the body in the N-pose).
* **Up axis**: the signed world axis closest to the mean pelvis -> head direction of the file.
  **Facing**: left = left hip - right hip in the first frame (made horizontal); forward = left x up;
  every trial therefore starts facing +x.
* **Units**: from the thigh + shank length (m: 0.3-1.5, cm: 45-150, mm: 300-1500,
  inch: 25-45, CMU ASF units of 1/0.45 inch: 10-25); anything else is an error.
* **Offsets and ends** per file: the frame average of ``q_parent^-1 (p_child - p_parent)``, the
  least-squares constant offset, so forward kinematics of the imported orientations reproduces the
  BVH joint positions as closely as the 23-segment model allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import NUM_SEGMENTS, PARENTS, REFERENCE_ENDS, REFERENCE_OFFSETS, SEGMENT_INDEX
from sparsepose.core.errors import SparseposeError

from . import bvh as bvhmod
from . import rig_tables as tables
from .rig_tables import SIDES
from .rigs import Mapping


# -- per-frame segment kinematics ------------------------------------------------------------------
@dataclass
class Kin:
    """Raw (unaligned) segment data of some frames, BVH world, file units."""

    rot: dict[str, np.ndarray]  # driven segment -> (F, 4) global joint rotation
    pos: np.ndarray  # (F, 23, 3) proximal joint positions (interpolated ones included)
    tip: dict[str, np.ndarray]  # segment -> (F, 3) distal end position (leaves)


def kinematics(b: bvhmod.Bvh, m: Mapping, frames: slice | None = None, rest: bool = False) -> Kin:
    rot, pos = bvhmod.forward_kinematics(b, m.joints_needed(), frames=frames, rest=rest)
    nf = rot.shape[0]
    P = np.full((nf, NUM_SEGMENTS, 3), np.nan)
    R = {s: rot[:, i] for s, i in m.joint.items()}
    for s, i in m.joint.items():
        P[:, SEGMENT_INDEX[s]] = pos[:, i]
    # pelvis origin: midway between the hip joints
    P[:, 0] = 0.5 * (P[:, SEGMENT_INDEX["RightUpperLeg"]] + P[:, SEGMENT_INDEX["LeftUpperLeg"]])
    for s, (a, c, f) in m.interp.items():
        P[:, SEGMENT_INDEX[s]] = (1 - f) * P[:, SEGMENT_INDEX[a]] + f * P[:, SEGMENT_INDEX[c]]
    for s, src in m.copy.items():
        if s.endswith("Shoulder"):
            P[:, SEGMENT_INDEX[s]] = P[:, SEGMENT_INDEX[s.replace("Shoulder", "UpperArm")]]
        else:  # toe without joint: at the foot's End Site or the foot joint itself
            e = m.end_site.get(s)
            P[:, SEGMENT_INDEX[s]] = (
                bvhmod.end_site_positions(b, rot, pos, e) if e is not None else P[:, SEGMENT_INDEX[src]]
            )
    tips = {}
    for s, i in m.tip.items():
        tips[s] = pos[:, i]
    for s, i in m.end_site.items():
        if s in m.copy:
            continue
        end = bvhmod.end_site_positions(b, rot, pos, i)
        if end is None:  # rigs only maps a leaf to a joint with an End Site; a hand-made Mapping may not
            raise SparseposeError(f"{b.path}: joint {b.names[i]!r}, the end of {s}, has no End Site")
        tips[s] = end
    return Kin(R, P, tips)


# -- up axis, facing, units ------------------------------------------------------------------------
_AXES = np.eye(3)


def up_axis(k: Kin) -> np.ndarray:
    """Signed unit world axis closest to the mean pelvis -> head direction."""
    d = np.nanmean(k.pos[:, SEGMENT_INDEX["Head"]] - k.pos[:, 0], axis=0)
    a = int(np.argmax(np.abs(d)))
    return _AXES[a] * np.sign(d[a])


def up_name(up: np.ndarray) -> str:
    a = int(np.argmax(np.abs(up)))
    return ("+" if up[a] > 0 else "-") + "XYZ"[a]


def left_vector(k: Kin, up: np.ndarray, frame: int = 0) -> np.ndarray:
    left = k.pos[frame, SEGMENT_INDEX["LeftUpperLeg"]] - k.pos[frame, SEGMENT_INDEX["RightUpperLeg"]]
    left = left - np.dot(left, up) * up
    n = np.linalg.norm(left)
    if not np.isfinite(n) or n < 1e-9:
        raise SparseposeError("cannot find the facing direction: left and right hip joints coincide")
    return left / n


def axis_change(up: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Quaternion C that maps BVH-world vectors to x forward, y left, z up."""
    fwd = np.cross(left, up)
    M = np.stack([fwd, left, up])  # rows: sparsepose axes expressed in BVH coordinates
    return qt.from_matrix(M)


def unit_scale(b: bvhmod.Bvh, m: Mapping) -> tuple[float, str]:
    """Metres per file unit, from the rest-pose thigh + shank length."""
    k = kinematics(b, m, rest=True)
    legs = []
    for side in SIDES:
        hip, knee, ankle = (k.pos[0, SEGMENT_INDEX[side + p]] for p in ("UpperLeg", "LowerLeg", "Foot"))
        legs.append(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))
    L = float(np.mean(legs))
    for lo, hi, scale, name in ((0.3, 1.5, 1.0, "m"), (45, 150, 0.01, "cm"), (300, 1500, 0.001, "mm"),
                                (25, 45, 0.0254, "inch"), (10, 25, 0.0254 / 0.45, "cmu-asf-unit")):  # fmt: skip
        if lo <= L <= hi:
            return scale, name
    raise SparseposeError(f"{b.path}: cannot tell the length unit: the legs are {L:.4g} file units long")


# -- reference pose and alignment ------------------------------------------------------------------
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), axis=-1), -1.0, 1.0)))


def pose_scores(k: Kin, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the worst deviation (degrees) from a T-pose and from an N-pose.

    Trunk (pelvis -> head) up, thighs and shanks down, and the upper and lower arms lateral
    (T-pose, in the hip line's direction) or down (N-pose).
    """
    P = k.pos
    S = SEGMENT_INDEX
    trunk = _angle(P[:, S["Head"]] - P[:, 0], up)
    legs = [
        _angle(P[:, S[side + b]] - P[:, S[side + a]], -up)
        for side in SIDES
        for a, b in (("UpperLeg", "LowerLeg"), ("LowerLeg", "Foot"))
    ]
    left = _unit(P[:, S["LeftUpperLeg"]] - P[:, S["RightUpperLeg"]])
    left = _unit(left - np.sum(left * up, axis=-1, keepdims=True) * up)
    t_arms, n_arms = [], []
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        for a, b in (("UpperArm", "ForeArm"), ("ForeArm", "Hand")):
            d = P[:, S[side + b]] - P[:, S[side + a]]
            t_arms.append(_angle(d, sign * left))
            n_arms.append(_angle(d, -up))
    body = np.max(np.stack([trunk / 1.5] + legs), axis=0)  # a trunk lean of 30 deg counts as 20
    return np.maximum(body, np.max(np.stack(t_arms), axis=0)), np.maximum(body, np.max(np.stack(n_arms), axis=0))


@dataclass
class Reference:
    """A pose with known segment frames: the source of the alignment rotations ``A_s``."""

    kind: str  # "tpose-frame", "rest", "npose-like-frame"
    source: str
    frame: int
    score: float
    align: dict[str, np.ndarray]  # driven segment -> A_s (4,)


def _frame(primary: str, p: np.ndarray, secondary: str, s: np.ndarray) -> np.ndarray:
    """Rotation matrix whose column ``primary`` is along ``p`` and ``secondary`` as close to ``s``."""
    idx = "xyz"
    p = _unit(p)
    s = _unit(s - np.dot(s, p) * p)
    i, j = idx.index(primary), idx.index(secondary)
    cols: dict[int, np.ndarray] = {i: p, j: s}
    k = 3 - i - j
    # right-handed: x = y cross z, y = z cross x, z = x cross y
    cols[k] = np.cross(cols[(k + 1) % 3], cols[(k + 2) % 3])
    return np.stack([cols[0], cols[1], cols[2]], axis=-1)


def segment_frames(k: Kin, frame: int, up: np.ndarray) -> dict[str, np.ndarray]:
    """Segment frames (3x3, BVH world) of the driven segments in a standing reference pose."""
    P = k.pos[frame]
    S = SEGMENT_INDEX
    left = P[S["LeftUpperLeg"]] - P[S["RightUpperLeg"]]
    left = _unit(left - np.dot(left, up) * up)
    fwd = np.cross(left, up)
    out: dict[str, np.ndarray] = {}
    out["Pelvis"] = _frame("y", left, "z", up)
    for s in ("L5", "L3", "T12", "T8", "Neck", "Head"):
        if s not in k.rot:
            continue
        if s == "Head":
            d = k.tip["Head"][frame] - P[S["Head"]] if "Head" in k.tip else P[S["Head"]] - P[S["Neck"]]
        else:
            d = P[S[tables.TRUNK_CHILD[s]]] - P[S[s]]
        out[s] = _frame("z", d, "y", left)
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        for part in tables.LIMBS:
            seg = side + part
            if seg not in k.rot:
                continue
            if part == "Shoulder":
                out[seg] = _frame("y", sign * (P[S[side + "UpperArm"]] - P[S[seg]]), "z", up)
            elif part in ("Foot", "Toe"):
                if part == "Foot":
                    d = P[S[side + "Toe"]] - P[S[seg]]
                else:
                    d = k.tip[seg][frame] - P[S[seg]] if seg in k.tip else P[S[seg]] - P[S[side + "Foot"]]
                d = d - np.dot(d, up) * up
                if np.linalg.norm(d) < 1e-9:
                    d = fwd
                out[seg] = _frame("z", up, "x", d)
            else:
                if part == "Hand":
                    d = k.tip[seg][frame] - P[S[seg]] if seg in k.tip else P[S[seg]] - P[S[side + "ForeArm"]]
                else:
                    d = P[S[side + tables.LIMB_CHILD[part]]] - P[S[seg]]
                out[seg] = _frame("z", -d, "x", fwd)
    return out


def alignment(k: Kin, frame: int, up: np.ndarray) -> dict[str, np.ndarray]:
    """``A_s = G_s(ref)^-1 F_s`` for every driven segment."""
    frames = segment_frames(k, frame, up)
    return {s: qt.multiply(qt.conjugate(k.rot[s][frame]), qt.from_matrix(F)) for s, F in frames.items()}


# -- conversion ------------------------------------------------------------------------------------
@dataclass
class Converted:
    quat: np.ndarray  # (F, 23, 4) float32, sparsepose world
    position: np.ndarray  # (F, 3) float32, pelvis origin, metres
    joints: np.ndarray  # (F, 23, 3) proximal joint positions, metres, sparsepose world
    tips: dict[str, np.ndarray]  # leaf end points (F, 3) metres, sparsepose world
    offsets: np.ndarray  # (23, 3) float64
    ends: np.ndarray  # (23, 3) float64
    up: str
    unit: str


def convert(b: bvhmod.Bvh, m: Mapping, align: dict[str, np.ndarray], frames: slice | None = None) -> Converted:
    """Segment orientations (identity = N-pose), pelvis positions, offsets and ends of one file."""
    scale, unit = unit_scale(b, m)
    k = kinematics(b, m, frames=frames)
    up = up_axis(k)
    left = left_vector(k, up, 0)
    C = axis_change(up, left)
    nf = k.pos.shape[0]
    quat = np.zeros((nf, NUM_SEGMENTS, 4))
    for s, G in k.rot.items():
        quat[:, SEGMENT_INDEX[s]] = qt.multiply(C, qt.multiply(G, align[s]))
    for s, (a, c, f) in m.interp.items():
        quat[:, SEGMENT_INDEX[s]] = qt.slerp(quat[:, SEGMENT_INDEX[a]], quat[:, SEGMENT_INDEX[c]], np.asarray(f))
    for s, src in m.copy.items():
        quat[:, SEGMENT_INDEX[s]] = quat[:, SEGMENT_INDEX[src]]
    quat = qt.canonical(qt.normalize(quat))
    Cb = np.broadcast_to(C, (nf, 4))
    P = qt.rotate(Cb[:, None, :], k.pos) * scale
    tips = {s: qt.rotate(Cb, t) * scale for s, t in k.tip.items()}
    offsets = np.zeros((NUM_SEGMENTS, 3))
    for i in range(1, NUM_SEGMENTS):
        p = PARENTS[i]
        v = qt.rotate(qt.conjugate(quat[:, p]), P[:, i] - P[:, p])
        offsets[i] = np.mean(v, axis=0)
    height_scale = _height_scale(offsets)
    ends = REFERENCE_ENDS * height_scale
    for s, t in tips.items():
        i = SEGMENT_INDEX[s]
        ends[i] = np.mean(qt.rotate(qt.conjugate(quat[:, i]), t - P[:, i]), axis=0)
    # the toe end of a rig without toe joints: keep the reference length
    return Converted(
        quat=quat.astype(np.float32), position=P[:, 0].astype(np.float32), joints=P, tips=tips,
        offsets=offsets, ends=ends, up=up_name(up), unit=unit,
    )  # fmt: skip


def _height_scale(offsets: np.ndarray) -> float:
    legs = [SEGMENT_INDEX[s] for s in ("RightLowerLeg", "RightFoot", "LeftLowerLeg", "LeftFoot")]
    ref = np.linalg.norm(REFERENCE_OFFSETS[legs], axis=-1).sum()
    got = np.linalg.norm(offsets[legs], axis=-1).sum()
    return float(got / ref) if ref > 0 and got > 0 else 1.0


def tpose_first_frame(b: bvhmod.Bvh, m: Mapping, threshold: float = 20.0) -> tuple[bool, float]:
    """Whether frame 0 is a prepended T-pose: T-pose-like and a jump to frame 1."""
    if b.frames < 2:
        return False, float("inf")
    k = kinematics(b, m, frames=slice(0, 2))
    up = up_axis(k)
    t, _ = pose_scores(k, up)
    if t[0] > threshold:
        return False, float(t[0])
    jump = max(float(np.degrees(qt.angle_between(r[0], r[1]))) for r in k.rot.values())
    return (t[1] > threshold or jump > 10.0), float(t[0])


def find_reference(items: list[tuple[bvhmod.Bvh, Mapping, int]], threshold: float = 20.0) -> Reference:
    """Choose the reference pose for a group of files sharing one rig (same mapped joints).

    ``items``: (bvh, mapping, first frame to use) per file. Preference: the best T-pose frame 0;
    the rest pose if it is a T- or N-pose; the most N-pose-like frame of all files.
    """
    best: tuple[float, str, bvhmod.Bvh, Mapping, int, Kin | None] | None = None
    for b, m, _start in items:
        if b.frames == 0:
            continue
        k = kinematics(b, m, frames=slice(0, 1))
        t, _ = pose_scores(k, _file_up(b, m))
        if t[0] <= threshold and (best is None or t[0] < best[0]):
            best = (float(t[0]), "tpose-frame", b, m, 0, k)
    if best is None:
        b, m, _ = items[0]
        k = kinematics(b, m, rest=True)
        up = up_axis(k)
        t, n = pose_scores(k, up)
        if min(t[0], n[0]) <= threshold:
            best = (float(min(t[0], n[0])), "rest", b, m, -1, k)
    if best is None:
        for b, m, start in items:
            step = max(1, (b.frames - start) // 400)
            k = kinematics(b, m, frames=slice(start, None, step))
            if k.pos.shape[0] == 0:
                continue
            _, n = pose_scores(k, up_axis(k))
            f = int(np.argmin(n))
            if best is None or n[f] < best[0]:
                best = (float(n[f]), "npose-like-frame", b, m, start + f * step, None)
    if best is None:
        raise SparseposeError("no frames to choose a reference pose from")
    score, kind, b, m, frame, rest_k = best
    if kind == "rest":
        assert rest_k is not None  # the "rest" candidate always carries its kinematics
        up = up_axis(rest_k)
        align = alignment(rest_k, 0, up)
    else:
        k = kinematics(b, m, frames=slice(frame, frame + 1))
        align = alignment(k, 0, _file_up(b, m))
    return Reference(kind, b.path, frame, score, align)


def _file_up(b: bvhmod.Bvh, m: Mapping) -> np.ndarray:
    step = max(1, b.frames // 200)
    return up_axis(kinematics(b, m, frames=slice(0, None, step)))
