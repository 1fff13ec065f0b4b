"""Skeleton geometry for the view: joint positions of pose tracks, bones, per-joint error colours.

Positions come from forward kinematics (:func:`sparsepose.core.kinematics.joint_positions`) of
pelvis-relative poses with the recording's subject offsets and leaf ends: 23 proximal joints plus
the 5 leaf end points (order ``body.LEAVES``), pelvis at the origin. The per-joint error of an
estimate is the Euclidean distance of each point to the truth's, ``e_j = ||p_j - p̂_j||`` in cm, and
a frame's error is the mean over the 27 points other than the pelvis (which is 0 by construction).
"""

from __future__ import annotations

import numpy as np

from sparsepose.core.body import LEAVES, NUM_SEGMENTS, PARENTS
from sparsepose.core.kinematics import joint_positions

N_POINTS = NUM_SEGMENTS + len(LEAVES)
#: Bones as (from, to) indices into an (N_POINTS, 3) position array.
BONES = np.array(
    [(PARENTS[i], i) for i in range(1, NUM_SEGMENTS)] + [(leaf, NUM_SEGMENTS + k) for k, leaf in enumerate(LEAVES)],
    dtype=np.intp,
)
#: Error (cm) at which a joint is drawn fully red; 0 cm is green, half of it yellow.
ERROR_FULL_SCALE_CM = 15.0
_RAMP = np.array([[40, 170, 70], [235, 190, 30], [215, 40, 40]], dtype=np.float64)


def positions(rel_quat: np.ndarray, offsets: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(..., 23, 4) pelvis-relative poses → (..., N_POINTS, 3) positions in metres.

    Non-finite poses (frames a device has not answered yet) give NaN positions.
    """
    q = np.asarray(rel_quat, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    return joint_positions(q, offsets, ends)


def joint_errors_cm(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-point distance (..., N_POINTS) in cm between two position arrays (..., N_POINTS, 3)."""
    return np.linalg.norm(np.asarray(estimate) - np.asarray(truth), axis=-1) * 100.0


def frame_error_cm(errors_cm: np.ndarray) -> np.ndarray:
    """Mean per-point error over all points but the pelvis: (..., N_POINTS) → (...)."""
    return np.asarray(errors_cm)[..., 1:].mean(axis=-1)


def bone_segments(pos: np.ndarray) -> np.ndarray:
    """(N_POINTS, 3) positions → (n_bones, 2, 3) line segments for viser."""
    return np.asarray(pos, dtype=np.float32)[BONES]


def error_colours(errors_cm: np.ndarray) -> np.ndarray:
    """Per-point uint8 RGB (N, 3): green at 0 cm, yellow at half, red at ``ERROR_FULL_SCALE_CM`` and beyond.

    Piecewise-linear in the error, so equal colour steps are equal error steps.
    """
    t = np.clip(np.nan_to_num(np.asarray(errors_cm, dtype=np.float64), nan=0.0) / ERROR_FULL_SCALE_CM, 0.0, 1.0) * 2
    lo = np.minimum(t.astype(int), 1)
    frac = (t - lo)[..., None]
    return np.round(_RAMP[lo] * (1 - frac) + _RAMP[lo + 1] * frac).astype(np.uint8)
