"""The rig tables: which BVH joint names stand for which Xsens MVN segment, per known rig.

Data only; :mod:`.rigs` applies them (explicit tables first, name matching as the fallback) and
:mod:`.retarget` turns the mapped joints into segment orientations. A new rig with fixed joint
names is one more table here plus its entry in ``TABLES`` and ``RIGS`` (and a detection rule in
:func:`.rigs.detect_rig`). Tables map a segment to candidate joint names (the first present wins);
``*_TIPS`` tables map a leaf segment to the joint at its distal end.
"""

from __future__ import annotations

import re

RIGS = ("auto", "cc", "bandai", "cmu-asf", "names")
SIDES = ("Right", "Left")
LIMBS = ("Shoulder", "UpperArm", "ForeArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toe")
REQUIRED = tuple(f"{s}{p}" for s in SIDES for p in ("UpperArm", "ForeArm", "Hand", "UpperLeg", "LowerLeg", "Foot"))
TRUNK_CHILD = {"Pelvis": "L5", "L5": "L3", "L3": "T12", "T12": "T8", "T8": "Neck", "Neck": "Head"}
LIMB_CHILD = {"UpperArm": "ForeArm", "ForeArm": "Hand", "UpperLeg": "LowerLeg", "LowerLeg": "Foot",
              "Foot": "Toe", "Shoulder": "UpperArm"}  # fmt: skip

# Explicit tables: segment -> candidate joint names (first present wins); tips: leaf -> distal joint.
CC = {
    "Head": ["CC_Base_Head"],
    **{f"{S}{p}": [f"CC_Base_{s}_{n}"] for S, s in (("Right", "R"), ("Left", "L")) for p, n in (
        ("Shoulder", "Clavicle"), ("UpperArm", "Upperarm"), ("ForeArm", "Forearm"), ("Hand", "Hand"),
        ("UpperLeg", "Thigh"), ("LowerLeg", "Calf"), ("Foot", "Foot"), ("Toe", "ToeBase"))},
}  # fmt: skip
CC_TIPS = {
    **{f"{S}Hand": [f"CC_Base_{s}_Mid1"] for S, s in (("Right", "R"), ("Left", "L"))},
    **{f"{S}Toe": [f"CC_Base_{s}_MidToe1"] for S, s in (("Right", "R"), ("Left", "L"))},
}
BANDAI = {
    "Head": ["Head"],
    **{f"{S}{p}": [f"{n}_{s}"] for S, s in (("Right", "R"), ("Left", "L")) for p, n in (
        ("Shoulder", "Shoulder"), ("UpperArm", "UpperArm"), ("ForeArm", "LowerArm"), ("Hand", "Hand"),
        ("UpperLeg", "UpperLeg"), ("LowerLeg", "LowerLeg"), ("Foot", "Foot"), ("Toe", "Toes"))},
}  # fmt: skip
# The classic CMU skeleton: ASF bone names (lhumerus ...) or the Daz/Poser-friendly BVH names (lShldr ...).
CMU_ASF = {
    "Head": ["head"],
    **{f"{S}{p}": [a.format(s=s) for a in alts] for S, s in (("Right", "r"), ("Left", "l")) for p, alts in (
        ("Shoulder", ["{s}clavicle", "{s}Collar"]), ("UpperArm", ["{s}humerus", "{s}Shldr"]),
        ("ForeArm", ["{s}radius", "{s}ForeArm"]), ("Hand", ["{s}wrist", "{s}Hand"]),
        ("UpperLeg", ["{s}femur", "{s}Thigh"]), ("LowerLeg", ["{s}tibia", "{s}Shin"]),
        ("Foot", ["{s}foot", "{s}Foot"]), ("Toe", ["{s}toes"]))},
}  # fmt: skip
CMU_ASF_TIPS = {f"{S}Hand": [f"{s}hand", f"{s}fingers"] for S, s in (("Right", "r"), ("Left", "l"))}
TABLES = {"cc": (CC, CC_TIPS), "bandai": (BANDAI, {}), "cmu-asf": (CMU_ASF, CMU_ASF_TIPS)}

# Name matching (fallback): normalised stems per limb part, most specific first.
STEMS = {
    "Shoulder": ("clavicle", "collar", "shoulder"),
    "UpperArm": ("upperarm", "uparm", "arm", "shldr", "humerus"),
    "ForeArm": ("forearm", "lowerarm", "elbow", "radius", "loarm"),
    "Hand": ("hand", "wrist"),
    "UpperLeg": ("upperleg", "upleg", "thigh", "femur", "hip"),
    "LowerLeg": ("lowerleg", "leg", "calf", "shin", "knee", "tibia", "loleg"),
    "Foot": ("foot", "ankle"),
    "Toe": ("toebase", "toes", "toe", "ball"),
}
IGNORE = re.compile(r"twist|share|roll|finger|thumb|index|mid|ring|pinky|eye|jaw|tongue|teeth|breast|ribs|"
                     r"end|nub|helper|ik|pole|bigtoe|pinkytoe")  # fmt: skip
