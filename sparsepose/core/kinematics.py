"""Forward kinematics and anatomical joint angles on the 23-segment model.

Joint angle convention (documented in docs/body_model.md): the joint rotation is the child's
orientation relative to its parent, ``q_joint = q_parent⁻¹ ⊗ q_child``, decomposed as intrinsic
Cardan angles in the order y-x-z of the parent frame (x forward, y left, z up in the N-pose):

* flexion/extension about y (lateral axis),
* abduction/adduction about the once-rotated x (anterior axis),
* internal/external rotation about the twice-rotated z (longitudinal axis).

Signs are those of right-handed rotations about these axes (docs/body_model.md has a table):
knee and trunk flexion are positive; hip, shoulder and elbow flexion and ankle dorsiflexion are
negative; for the right side, rotation about +x moves a hanging limb towards the midline
(adduction positive). Left-side joints have their x and z angles negated so that mirrored motion
reads the same on both sides.
"""

from __future__ import annotations

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import JOINTS, LEAVES, NUM_SEGMENTS, PARENTS

ANGLE_AXES: tuple[str, str, str] = ("flexion_extension", "abduction_adduction", "internal_external_rotation")
JOINT_ANGLE_SEQUENCE = "yxz"
_LEFT_SIGN = np.array([1.0, -1.0, -1.0])


def joint_positions(quat: np.ndarray, offsets: np.ndarray, ends: np.ndarray | None = None) -> np.ndarray:
    """Positions of each segment's proximal joint, pelvis origin at zero.

    ``quat``: (..., 23, 4) orientations (in any common frame, e.g. pelvis-relative or world);
    ``offsets``: (23, 3) or (..., 23, 3) per-subject segment offsets. Returns (..., 23, 3); with
    ``ends`` (23, 3) given, returns (..., 23 + len(LEAVES), 3) with the leaf end points appended.
    """
    quat = np.asarray(quat, dtype=float)
    offsets = np.asarray(offsets, dtype=float)
    pos = np.zeros(quat.shape[:-1] + (3,))
    for i in range(1, NUM_SEGMENTS):
        p = PARENTS[i]
        pos[..., i, :] = pos[..., p, :] + qt.rotate(quat[..., p, :], offsets[..., i, :])
    if ends is None:
        return pos
    ends = np.asarray(ends, dtype=float)
    leaf = [pos[..., i, :] + qt.rotate(quat[..., i, :], ends[..., i, :]) for i in LEAVES]
    return np.concatenate([pos, np.stack(leaf, axis=-2)], axis=-2)


def joint_rotations(quat: np.ndarray) -> np.ndarray:
    """Relative rotation of each joint (child in parent frame): (..., 22, 4)."""
    quat = np.asarray(quat, dtype=float)
    parents = np.array(PARENTS[1:])
    return qt.relative(quat[..., parents, :], quat[..., 1:, :])


def joint_angles(quat: np.ndarray) -> np.ndarray:
    """Anatomical joint angles in radians: (..., 22, 3) ordered as :data:`ANGLE_AXES`."""
    ang = qt.to_euler(JOINT_ANGLE_SEQUENCE, joint_rotations(quat))
    left = np.array([name.startswith("jLeft") for name in JOINTS])
    return np.where(left[:, None], ang * _LEFT_SIGN, ang)
