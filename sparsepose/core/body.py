"""The Xsens MVN 23-segment body model: segments, joints, partition, sensor sites and configurations.

Frames: every segment frame coincides with the reference (world) frame in the model's reference
pose, the N-pose (standing upright, arms beside the body, palms facing the body). Axes follow Xsens:
x forward, y to the subject's left, z up. Segment offsets are expressed in that pose, so forward
kinematics with identity orientations draws the N-pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core.errors import SparseposeError

SEGMENTS: tuple[str, ...] = (
    "Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head",
    "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand",
    "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe",
    "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe",
)  # fmt: skip
NUM_SEGMENTS = len(SEGMENTS)
SEGMENT_INDEX = {name: i for i, name in enumerate(SEGMENTS)}

_PARENT_NAMES = {
    "L5": "Pelvis", "L3": "L5", "T12": "L3", "T8": "T12", "Neck": "T8", "Head": "Neck",
    "RightShoulder": "T8", "RightUpperArm": "RightShoulder", "RightForeArm": "RightUpperArm",
    "RightHand": "RightForeArm",
    "LeftShoulder": "T8", "LeftUpperArm": "LeftShoulder", "LeftForeArm": "LeftUpperArm",
    "LeftHand": "LeftForeArm",
    "RightUpperLeg": "Pelvis", "RightLowerLeg": "RightUpperLeg", "RightFoot": "RightLowerLeg",
    "RightToe": "RightFoot",
    "LeftUpperLeg": "Pelvis", "LeftLowerLeg": "LeftUpperLeg", "LeftFoot": "LeftLowerLeg",
    "LeftToe": "LeftFoot",
}  # fmt: skip
#: ``PARENTS[i]`` is the index of segment i's parent; -1 for the pelvis (the root).
PARENTS: tuple[int, ...] = tuple(-1 if name == "Pelvis" else SEGMENT_INDEX[_PARENT_NAMES[name]] for name in SEGMENTS)

#: Joint j sits at the proximal end of segment j + 1 and connects it to its parent (Xsens names).
JOINTS: tuple[str, ...] = (
    "jL5S1", "jL4L3", "jL1T12", "jT9T8", "jT1C7", "jC1Head",
    "jRightT4Shoulder", "jRightShoulder", "jRightElbow", "jRightWrist",
    "jLeftT4Shoulder", "jLeftShoulder", "jLeftElbow", "jLeftWrist",
    "jRightHip", "jRightKnee", "jRightAnkle", "jRightBallFoot",
    "jLeftHip", "jLeftKnee", "jLeftAnkle", "jLeftBallFoot",
)  # fmt: skip
NUM_JOINTS = len(JOINTS)
#: ``JOINT_CHILD[j]`` is the segment whose proximal end is joint j.
JOINT_CHILD: tuple[int, ...] = tuple(range(1, NUM_SEGMENTS))

LOWER_BODY: tuple[str, ...] = (
    "Pelvis", "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe",
    "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe",
)  # fmt: skip
UPPER_BODY: tuple[str, ...] = tuple(s for s in SEGMENTS if s not in LOWER_BODY)

#: Sensor sites 1-12 of the paper's Figure 3 (the pelvis, site "P", is always a sensor).
SENSOR_SITES: dict[int, str] = {
    1: "RightUpperArm", 2: "RightForeArm", 3: "RightHand",
    4: "LeftUpperArm", 5: "LeftForeArm", 6: "LeftHand",
    7: "RightUpperLeg", 8: "RightLowerLeg", 9: "RightFoot",
    10: "LeftUpperLeg", 11: "LeftLowerLeg", 12: "LeftFoot",
}  # fmt: skip
CONFIGURATION_SITES: dict[str, tuple[int, ...]] = {
    "A": (1, 4, 7, 10),
    "B": (2, 5, 8, 11),
    "C": (3, 6, 9, 12),
    "D": (2, 4, 8, 10),
    "E": (1, 2, 7, 8),
    "F": (1, 2, 10, 11),
}

# Reference segment offsets of a 1.77 m subject (metres, N-pose, parent-frame = world in N-pose):
# the vector from the parent's proximal joint to this segment's proximal joint. The pelvis origin
# lies midway between the hip joints.
_REFERENCE_OFFSETS = {
    "Pelvis": (0.0, 0.0, 0.0),
    "L5": (-0.02, 0.0, 0.10), "L3": (0.0, 0.0, 0.10), "T12": (0.0, 0.0, 0.10), "T8": (0.0, 0.0, 0.12),
    "Neck": (0.0, 0.0, 0.23), "Head": (0.0, 0.0, 0.10),
    "RightShoulder": (0.0, -0.03, 0.16), "RightUpperArm": (0.0, -0.16, 0.0),
    "RightForeArm": (0.0, 0.0, -0.29), "RightHand": (0.0, 0.0, -0.26),
    "LeftShoulder": (0.0, 0.03, 0.16), "LeftUpperArm": (0.0, 0.16, 0.0),
    "LeftForeArm": (0.0, 0.0, -0.29), "LeftHand": (0.0, 0.0, -0.26),
    "RightUpperLeg": (0.0, -0.09, 0.0), "RightLowerLeg": (0.0, 0.0, -0.44),
    "RightFoot": (0.0, 0.0, -0.43), "RightToe": (0.14, 0.0, -0.07),
    "LeftUpperLeg": (0.0, 0.09, 0.0), "LeftLowerLeg": (0.0, 0.0, -0.44),
    "LeftFoot": (0.0, 0.0, -0.43), "LeftToe": (0.14, 0.0, -0.07),
}  # fmt: skip
# Where each segment ends (for drawing leaves and end-effector positions), in its own frame.
_REFERENCE_ENDS = {
    "Head": (0.0, 0.0, 0.20),
    "RightHand": (0.0, 0.0, -0.18),
    "LeftHand": (0.0, 0.0, -0.18),
    "RightToe": (0.06, 0.0, 0.0),
    "LeftToe": (0.06, 0.0, 0.0),
}
REFERENCE_HEIGHT_M = 1.77

REFERENCE_OFFSETS = np.array([_REFERENCE_OFFSETS[s] for s in SEGMENTS], dtype=np.float64)
REFERENCE_ENDS = np.array([_REFERENCE_ENDS.get(s, (0.0, 0.0, 0.0)) for s in SEGMENTS], dtype=np.float64)

#: Leaf segments (no child), whose end points FK also reports.
LEAVES: tuple[int, ...] = tuple(i for i in range(NUM_SEGMENTS) if i not in PARENTS)


def segment_index(name: str) -> int:
    """Index of a segment by its name (case-insensitive); a clear error names the known ones."""
    for i, s in enumerate(SEGMENTS):
        if s.lower() == name.strip().lower():
            return i
    raise SparseposeError(f"unknown segment {name!r}; segments are: {', '.join(SEGMENTS)}")


def children(index: int) -> list[int]:
    return [i for i, p in enumerate(PARENTS) if p == index]


@dataclass(frozen=True)
class SensorConfiguration:
    """A set of sensed segments; the pelvis is always one of them.

    ``name`` is "A".."F" for the paper's configurations or the comma-joined segment list.
    """

    name: str
    segments: tuple[str, ...]

    @property
    def indices(self) -> tuple[int, ...]:
        return tuple(SEGMENT_INDEX[s] for s in self.segments)

    def inputs(self, half: str) -> tuple[str, ...]:
        """Sensed segments used for one half (``'upper'`` or ``'lower'``): its own sensors plus the pelvis."""
        part = _half(half)
        return tuple(s for s in self.segments if s == "Pelvis" or s in part)

    def outputs(self, half: str) -> tuple[str, ...]:
        """Segments of a half that the learner estimates: all of it but the pelvis and the sensed ones."""
        part = _half(half)
        return tuple(s for s in part if s != "Pelvis" and s not in self.segments)

    def to_json(self) -> dict:
        return {"name": self.name, "segments": list(self.segments)}


def _half(half: str) -> tuple[str, ...]:
    if half == "upper":
        return UPPER_BODY
    if half == "lower":
        return LOWER_BODY
    raise SparseposeError(f"unknown body half {half!r}; use 'upper' or 'lower'")


HALVES: tuple[str, ...] = ("upper", "lower")


def sensor_configuration(spec: str) -> SensorConfiguration:
    """Parse "A".."F" or a comma-separated list of segment names (the pelvis is added if missing)."""
    spec = spec.strip()
    if spec.upper() in CONFIGURATION_SITES:
        key = spec.upper()
        names = ["Pelvis"] + [SENSOR_SITES[i] for i in CONFIGURATION_SITES[key]]
        return SensorConfiguration(key, tuple(sorted(names, key=SEGMENT_INDEX.__getitem__)))
    parts = [p for p in spec.split(",") if p.strip()]
    if not parts:
        raise SparseposeError(
            f"empty sensor configuration {spec!r}; use one of {', '.join(CONFIGURATION_SITES)} "
            "or a comma-separated list of segment names"
        )
    if len(parts) == 1 and len(parts[0].strip()) == 1:
        raise SparseposeError(
            f"unknown sensor configuration {spec!r}; configurations are {', '.join(CONFIGURATION_SITES)}"
        )
    chosen = {SEGMENTS[segment_index(p)] for p in parts} | {"Pelvis"}
    ordered = tuple(sorted(chosen, key=SEGMENT_INDEX.__getitem__))
    return SensorConfiguration(",".join(ordered), ordered)


def scaled_offsets(height_m: float = REFERENCE_HEIGHT_M, proportions: np.ndarray | None = None) -> np.ndarray:
    """Reference offsets scaled to a body height, optionally times per-segment proportion factors."""
    off = REFERENCE_OFFSETS * (height_m / REFERENCE_HEIGHT_M)
    if proportions is not None:
        off = off * np.asarray(proportions, dtype=float)[:, None]
    return off


def scaled_ends(height_m: float = REFERENCE_HEIGHT_M) -> np.ndarray:
    return REFERENCE_ENDS * (height_m / REFERENCE_HEIGHT_M)
