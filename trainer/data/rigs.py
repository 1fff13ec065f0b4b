"""Rig mappings: which joint of a BVH skeleton drives which of the 23 segments of the Xsens MVN model.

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

The joint-name tables are data in :mod:`.rig_tables`; turning a mapping into segment orientations,
offsets and units is :mod:`.retarget`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import bvh as bvhmod
from . import rig_tables as tables
from .rig_tables import REQUIRED, RIGS, SIDES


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
        table, tip_table = tables.TABLES[rig]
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
            if m and m.group(2).lower() in {s for v in tables.STEMS.values() for s in v} | {"hipjoint"}:
                side, n = m.group(1), m.group(2)
    stem = re.sub(r"[^a-z0-9]", "", n.lower())
    return side, stem


def _match_names(b: bvhmod.Bvh) -> dict[str, int]:
    found: dict[str, int] = {}
    parsed = [_side_and_stem(n) for n in b.names]
    for i, (_side, stem) in enumerate(parsed):
        if stem == "head" and "Head" not in found:
            found["Head"] = i
    for part, stems in tables.STEMS.items():
        for side_name, s in (("Right", "r"), ("Left", "l")):
            seg = side_name + part
            best = None
            for st in stems:
                for i, (side, stem) in enumerate(parsed):
                    if side == s and stem == st and not tables.IGNORE.search(b.names[i].lower()):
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


def _has_end_site(b: bvhmod.Bvh, j: int) -> bool:
    """Whether joint ``j`` ends in an End Site of non-zero length (a usable distal end)."""
    end = b.joints[j].end_site
    return end is not None and float(np.linalg.norm(end)) > 1e-6


def _structure(b: bvhmod.Bvh, found: dict[str, int], m: Mapping) -> None:
    pelvis = _lca(b, found["RightUpperLeg"], found["LeftUpperLeg"])
    if "RightShoulder" in found and "LeftShoulder" in found:
        chest = _lca(b, found["RightShoulder"], found["LeftShoulder"])
    else:
        chest = _lca(b, found["RightUpperArm"], found["LeftUpperArm"])
    head = found["Head"]
    if chest not in b.ancestors(head):
        raise SparseposeError(
            f"{b.path}: the head joint {b.names[head]!r} is not above the chest "
            f"joint {b.names[chest]!r}; cannot map the neck"
        )
    base = _lca(b, pelvis, chest)
    spine = [a for a in b.ancestors(chest) if a not in b.ancestors(base)][::-1]
    spine = [a for a in spine if a == chest or not tables.IGNORE.search(b.names[a].lower())]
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
        for part in tables.LIMBS:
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
            kids = [c for c in b.children(j) if not tables.IGNORE.search(b.names[c].lower())]
            if kids:
                m.tip[seg] = kids[0]
            elif _has_end_site(b, j):
                m.end_site[seg] = j
    hj = m.joint["Head"]
    hk = [c for c in b.children(hj) if not tables.IGNORE.search(b.names[c].lower())]
    if _has_end_site(b, hj):
        m.end_site["Head"] = hj
    elif len(hk) == 1 and not b.children(hk[0]):
        m.tip["Head"] = hk[0]
    for s in ("Foot",):
        for side in SIDES:
            seg = side + s
            if side + "Toe" in m.copy:
                j = m.joint[seg]
                if _has_end_site(b, j):
                    m.end_site[side + "Toe"] = j
