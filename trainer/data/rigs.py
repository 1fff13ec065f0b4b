"""Rig mappings: from the joints of a BVH skeleton to the 23 segments of the Xsens MVN model.

Rules (also in docs/data_sources.md):

* **Segment = proximal joint.** A segment's orientation is the global rotation of the BVH joint at
  its proximal end (UpperArm = shoulder joint, ForeArm = elbow joint, ...). Twist, share, finger,
  toe-digit and face bones are ignored (their rotations do not enter the segment's orientation).
* **Structure, not names, for the trunk.** Pelvis = the lowest common ancestor of the two upper-leg
  joints; chest = the lowest common ancestor of the two shoulder (clavicle) joints; the rig's spine
  chain = the chest's ancestors below the joint the pelvis and the chest share (inclusive of the
  chest); Neck = the first joint on the path from the chest to the head.
* **Spine distribution** (the model has four trunk segments L5, L3, T12, T8; rigs have 1-4+). With
  ``k`` rig spine joints ``r1..rk`` (``rk`` = chest):

  - k = 1: T8 = r1; L5, L3, T12 are interpolated between Pelvis and T8 at 1/4, 2/4, 3/4;
  - k = 2: L5 = r1, T8 = r2; L3, T12 interpolated between L5 and T8 at 1/3, 2/3;
  - k = 3: L5 = r1, L3 = r2, T8 = r3; T12 interpolated halfway between L3 and T8;
  - k >= 4: L5 = r1, L3 = r[round((k-1)/3)], T12 = r[round(2(k-1)/3)], T8 = rk.

  An interpolated segment's orientation is ``slerp(q_lower, q_upper, f)`` of the two driven
  segments (after alignment), and its proximal joint lies at the same fraction ``f`` on the straight
  line between their proximal joints, so the rig's rotation between them is spread evenly.
* **Missing leaves.** A rig without toe joints gets Toe = Foot orientation; without clavicles,
  Shoulder = T8 orientation with its joint at the upper-arm joint. These are listed as notes.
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

import re
from dataclasses import dataclass, field

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import NUM_SEGMENTS, PARENTS, REFERENCE_ENDS, SEGMENT_INDEX, SEGMENTS
from sparsepose.core.errors import SparseposeError

from . import bvh as bvhmod

RIGS = ("auto", "cc", "bandai", "cmu-asf", "names")
SPINE = ("L5", "L3", "T12", "T8")
SIDES = ("Right", "Left")
_LIMBS = ("Shoulder", "UpperArm", "ForeArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toe")
REQUIRED = tuple(f"{s}{p}" for s in SIDES for p in ("UpperArm", "ForeArm", "Hand", "UpperLeg", "LowerLeg", "Foot"))
_TRUNK_CHILD = {"Pelvis": "L5", "L5": "L3", "L3": "T12", "T12": "T8", "T8": "Neck", "Neck": "Head"}
_LIMB_CHILD = {"UpperArm": "ForeArm", "ForeArm": "Hand", "UpperLeg": "LowerLeg", "LowerLeg": "Foot",
               "Foot": "Toe", "Shoulder": "UpperArm"}  # fmt: skip

# Explicit tables: segment -> candidate joint names (first present wins); tips: leaf -> distal joint.
_CC = {
    "Head": ["CC_Base_Head"],
    **{f"{S}{p}": [f"CC_Base_{s}_{n}"] for S, s in (("Right", "R"), ("Left", "L")) for p, n in (
        ("Shoulder", "Clavicle"), ("UpperArm", "Upperarm"), ("ForeArm", "Forearm"), ("Hand", "Hand"),
        ("UpperLeg", "Thigh"), ("LowerLeg", "Calf"), ("Foot", "Foot"), ("Toe", "ToeBase"))},
}  # fmt: skip
_CC_TIPS = {
    **{f"{S}Hand": [f"CC_Base_{s}_Mid1"] for S, s in (("Right", "R"), ("Left", "L"))},
    **{f"{S}Toe": [f"CC_Base_{s}_MidToe1"] for S, s in (("Right", "R"), ("Left", "L"))},
}
_BANDAI = {
    "Head": ["Head"],
    **{f"{S}{p}": [f"{n}_{s}"] for S, s in (("Right", "R"), ("Left", "L")) for p, n in (
        ("Shoulder", "Shoulder"), ("UpperArm", "UpperArm"), ("ForeArm", "LowerArm"), ("Hand", "Hand"),
        ("UpperLeg", "UpperLeg"), ("LowerLeg", "LowerLeg"), ("Foot", "Foot"), ("Toe", "Toes"))},
}  # fmt: skip
# The classic CMU skeleton: ASF bone names (lhumerus ...) or the Daz/Poser-friendly BVH names (lShldr ...).
_CMU_ASF = {
    "Head": ["head"],
    **{f"{S}{p}": [a.format(s=s) for a in alts] for S, s in (("Right", "r"), ("Left", "l")) for p, alts in (
        ("Shoulder", ["{s}clavicle", "{s}Collar"]), ("UpperArm", ["{s}humerus", "{s}Shldr"]),
        ("ForeArm", ["{s}radius", "{s}ForeArm"]), ("Hand", ["{s}wrist", "{s}Hand"]),
        ("UpperLeg", ["{s}femur", "{s}Thigh"]), ("LowerLeg", ["{s}tibia", "{s}Shin"]),
        ("Foot", ["{s}foot", "{s}Foot"]), ("Toe", ["{s}toes"]))},
}  # fmt: skip
_CMU_ASF_TIPS = {f"{S}Hand": [f"{s}hand", f"{s}fingers"] for S, s in (("Right", "r"), ("Left", "l"))}
_TABLES = {"cc": (_CC, _CC_TIPS), "bandai": (_BANDAI, {}), "cmu-asf": (_CMU_ASF, _CMU_ASF_TIPS)}

# Name matching (fallback): normalised stems per limb part, most specific first.
_STEMS = {
    "Shoulder": ("clavicle", "collar", "shoulder"),
    "UpperArm": ("upperarm", "uparm", "arm", "shldr", "humerus"),
    "ForeArm": ("forearm", "lowerarm", "elbow", "radius", "loarm"),
    "Hand": ("hand", "wrist"),
    "UpperLeg": ("upperleg", "upleg", "thigh", "femur", "hip"),
    "LowerLeg": ("lowerleg", "leg", "calf", "shin", "knee", "tibia", "loleg"),
    "Foot": ("foot", "ankle"),
    "Toe": ("toebase", "toes", "toe", "ball"),
}
_IGNORE = re.compile(r"twist|share|roll|finger|thumb|index|mid|ring|pinky|eye|jaw|tongue|teeth|breast|ribs|"
                     r"end|nub|helper|ik|pole|bigtoe|pinkytoe")  # fmt: skip


@dataclass
class Mapping:
    """Where every model segment comes from in one skeleton."""

    rig: str
    joint: dict[str, int]  # driven segment -> BVH joint index
    interp: dict[str, tuple[str, str, float]]  # segment -> (lower, upper, fraction)
    copy: dict[str, str]  # segment -> segment whose orientation it copies (missing leaves)
    tip: dict[str, int]  # leaf / segment -> BVH joint giving its distal end
    end_site: dict[str, int]  # leaf -> BVH joint whose End Site is the distal end
    notes: list[str] = field(default_factory=list)

    def joints_needed(self) -> list[int]:
        return sorted(set(self.joint.values()) | set(self.tip.values()) | set(self.end_site.values()))

    def key(self, b: bvhmod.Bvh) -> tuple:
        return (self.rig, tuple(sorted((s, b.names[i]) for s, i in self.joint.items())))


# -- rig detection and resolution ------------------------------------------------------------------
def detect_rig(b: bvhmod.Bvh) -> str:
    names = set(b.names)
    if sum(n.startswith("CC_Base_") for n in names) >= 10:
        return "cc"
    if {"Hips", "Spine", "Chest", "UpperArm_L", "UpperLeg_R", "LowerLeg_L"} <= names:
        return "bandai"
    if {"lhumerus", "rfemur", "ltibia"} <= names or {"lShldr", "rThigh", "lShin"} <= names:
        return "cmu-asf"
    return "names"


def resolve(b: bvhmod.Bvh, rig: str = "auto") -> Mapping:
    """Map a skeleton onto the model. Raises a clear error listing segments it could not map."""
    rig = rig.lower()
    if rig not in RIGS:
        raise SparseposeError(f"unknown rig {rig!r}; rigs are: {', '.join(RIGS)}")
    if rig == "auto":
        rig = detect_rig(b)
    found: dict[str, int] = {}
    tips: dict[str, int] = {}
    if rig == "names":
        found = _match_names(b)
    else:
        table, tip_table = _TABLES[rig]
        for seg, alts in table.items():
            for a in alts:
                if a in b.names:
                    found[seg] = b.names.index(a)
                    break
        for seg, alts in tip_table.items():
            for a in alts:
                if a in b.names:
                    tips[seg] = b.names.index(a)
                    break
    missing = [s for s in REQUIRED + ("Head",) if s not in found]
    if missing:
        hint = "" if rig == "names" else f" (rig {rig!r}; try --rig names or another rig)"
        raise SparseposeError(
            f"{b.path}: cannot map segments {', '.join(missing)} to joints of this skeleton{hint}; "
            f"joints are: {', '.join(b.names[:60])}{' ...' if len(b.names) > 60 else ''}"
        )
    m = Mapping(rig, {}, {}, {}, tips, {})
    _structure(b, found, m)
    return m


def _side_and_stem(name: str) -> tuple[str | None, str]:
    n = name.split(":")[-1].split("|")[-1]
    n = re.sub(r"^(cc_base_|bip0?1_?|def[-_]|mixamorig_?)", "", n, flags=re.I)
    side = None
    m = re.match(r"^(left|right)[_\-. ]?(.*)$", n, re.I) or re.match(r"^(.*?)[_\-. ]?(left|right)$", n, re.I)
    if m:
        groups = m.groups()
        word = groups[0] if groups[0].lower() in ("left", "right") else groups[1]
        rest = groups[1] if word is groups[0] else groups[0]
        side, n = word.lower()[0], rest
    else:
        m = re.match(r"^([lLrR])[_\-. ](.*)$", n) or re.match(r"^(.*)[_\-. ]([lLrR])$", n)
        if m:
            a, c = m.groups()
            side, n = (a.lower(), c) if len(a) == 1 else (c.lower(), a)
        else:
            m = re.match(r"^([lr])([A-Z].*)$", n) or re.match(r"^([lr])([a-z]{3,})$", n)
            if m and m.group(2).lower() in {s for v in _STEMS.values() for s in v} | {"hipjoint"}:
                side, n = m.group(1), m.group(2)
    stem = re.sub(r"[^a-z0-9]", "", n.lower())
    return side, stem


def _match_names(b: bvhmod.Bvh) -> dict[str, int]:
    found: dict[str, int] = {}
    parsed = [_side_and_stem(n) for n in b.names]
    for i, (_side, stem) in enumerate(parsed):
        if stem == "head" and "Head" not in found:
            found["Head"] = i
    for part, stems in _STEMS.items():
        for side_name, s in (("Right", "r"), ("Left", "l")):
            seg = side_name + part
            best = None
            for st in stems:
                for i, (side, stem) in enumerate(parsed):
                    if side == s and stem == st and not _IGNORE.search(b.names[i].lower()):
                        if i not in found.values():
                            best = i
                            break
                if best is not None:
                    break
            if best is not None:
                found[seg] = best
    # "hip" as an upper-leg stem only if nothing better; a 'hipjoint' (ASF) is not the thigh.
    return found


def _lca(b: bvhmod.Bvh, i: int, j: int) -> int:
    anc = b.ancestors(i)
    for a in b.ancestors(j):
        if a in anc:
            return a
    raise SparseposeError(f"{b.path}: joints {b.names[i]!r} and {b.names[j]!r} share no ancestor")


def _structure(b: bvhmod.Bvh, found: dict[str, int], m: Mapping) -> None:
    pelvis = _lca(b, found["RightUpperLeg"], found["LeftUpperLeg"])
    if "RightShoulder" in found and "LeftShoulder" in found:
        chest = _lca(b, found["RightShoulder"], found["LeftShoulder"])
    else:
        chest = _lca(b, found["RightUpperArm"], found["LeftUpperArm"])
    head = found["Head"]
    if chest not in b.ancestors(head):
        raise SparseposeError(f"{b.path}: the head joint {b.names[head]!r} is not above the chest "
                              f"joint {b.names[chest]!r}; cannot map the neck")
    base = _lca(b, pelvis, chest)
    spine = [a for a in b.ancestors(chest) if a not in b.ancestors(base)][::-1]
    spine = [a for a in spine if a == chest or not _IGNORE.search(b.names[a].lower())]
    if not spine:  # chest is the pelvis joint itself (very small rigs)
        spine = [chest]
        m.notes.append("the rig has no spine joint above the pelvis; trunk segments are interpolated")
    neck_path = [a for a in b.ancestors(head) if a not in b.ancestors(chest)][::-1]
    m.joint["Pelvis"] = pelvis
    k = len(spine)
    if k == 1:
        m.joint["T8"] = spine[0]
        for f, s in zip((0.25, 0.5, 0.75), ("L5", "L3", "T12"), strict=True):
            m.interp[s] = ("Pelvis", "T8", f)
    elif k == 2:
        m.joint["L5"], m.joint["T8"] = spine
        m.interp["L3"] = ("L5", "T8", 1 / 3)
        m.interp["T12"] = ("L5", "T8", 2 / 3)
    elif k == 3:
        m.joint["L5"], m.joint["L3"], m.joint["T8"] = spine
        m.interp["T12"] = ("L3", "T8", 0.5)
    else:
        m.joint["L5"] = spine[0]
        m.joint["L3"] = spine[round((k - 1) / 3)]
        m.joint["T12"] = spine[round(2 * (k - 1) / 3)]
        m.joint["T8"] = spine[-1]
    if len(neck_path) >= 2:
        m.joint["Neck"] = neck_path[0]
    else:
        m.interp["Neck"] = ("T8", "Head", 0.5)
        m.notes.append("no neck joint between chest and head; Neck interpolated")
    m.joint["Head"] = head
    for side in SIDES:
        for part in _LIMBS:
            seg = side + part
            if seg in found:
                m.joint[seg] = found[seg]
        if side + "Shoulder" not in found:
            m.copy[side + "Shoulder"] = "T8"
            m.notes.append(f"no {side.lower()} clavicle joint: {side}Shoulder copies T8")
        if side + "Toe" not in found:
            m.copy[side + "Toe"] = side + "Foot"
            m.notes.append(f"no {side.lower()} toe joint: {side}Toe copies {side}Foot")
        # distal ends of leaves: explicit tip joint, else a child joint chain, else an End Site
        for leaf in ("Hand", "Toe"):
            seg = side + leaf
            if seg in m.tip or seg not in m.joint:
                continue
            j = m.joint[seg]
            kids = [c for c in b.children(j) if not _IGNORE.search(b.names[c].lower())]
            if kids:
                m.tip[seg] = kids[0]
            elif b.joints[j].end_site is not None and np.linalg.norm(b.joints[j].end_site) > 1e-6:
                m.end_site[seg] = j
    hj = m.joint["Head"]
    hk = [c for c in b.children(hj) if not _IGNORE.search(b.names[c].lower())]
    if b.joints[hj].end_site is not None and np.linalg.norm(b.joints[hj].end_site) > 1e-6:
        m.end_site["Head"] = hj
    elif len(hk) == 1 and not b.children(hk[0]):
        m.tip["Head"] = hk[0]
    for s in ("Foot",):
        for side in SIDES:
            seg = side + s
            if side + "Toe" in m.copy:
                j = m.joint[seg]
                if b.joints[j].end_site is not None and np.linalg.norm(b.joints[j].end_site) > 1e-6:
                    m.end_site[side + "Toe"] = j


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
        tips[s] = bvhmod.end_site_positions(b, rot, pos, i)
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
    cols = [None, None, None]
    i, j = idx.index(primary), idx.index(secondary)
    cols[i], cols[j] = p, s
    k = 3 - i - j
    # right-handed: x = y cross z, y = z cross x, z = x cross y
    cols[k] = np.cross(cols[(k + 1) % 3], cols[(k + 2) % 3])
    return np.stack(cols, axis=-1)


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
            d = P[S[_TRUNK_CHILD[s]]] - P[S[s]]
        out[s] = _frame("z", d, "y", left)
    for side, sign in (("Right", -1.0), ("Left", 1.0)):
        for part in _LIMBS:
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
                    d = P[S[side + _LIMB_CHILD[part]]] - P[S[seg]]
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
        quat[:, SEGMENT_INDEX[s]] = qt.slerp(quat[:, SEGMENT_INDEX[a]], quat[:, SEGMENT_INDEX[c]], f)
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
    from sparsepose.core.body import REFERENCE_OFFSETS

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
    score, kind, b, m, frame, k = best
    if kind == "rest":
        assert k is not None
        up = up_axis(k)
        align = alignment(k, 0, up)
    else:
        k = kinematics(b, m, frames=slice(frame, frame + 1))
        align = alignment(k, 0, _file_up(b, m))
    return Reference(kind, b.path, frame, score, align)


def _file_up(b: bvhmod.Bvh, m: Mapping) -> np.ndarray:
    step = max(1, b.frames // 200)
    return up_axis(kinematics(b, m, frames=slice(0, None, step)))


def segment_names() -> tuple[str, ...]:
    return SEGMENTS
