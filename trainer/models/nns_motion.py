"""The ``nns-motion`` learner's training samples: the paper's NNS features plus each sensor's motion.

The learner is the paper's NNS (eqs. 1–3, Wouda et al. 2016) whose database rows are, per half,
the orientation features ``x_s = canonical(ref_s⁻¹ ⊗ q_p⁻¹ ⊗ q_s)`` followed by, for each input
sensor of the half (pelvis first), its rotation over the last Δ (:mod:`sparsepose.core.motion`)::

    m_s(t) = canonical(q_s(t − Δ)⁻¹ ⊗ q_s(t))

all unweighted in eq. 1 (``d_n = 2 / S · Σ_s arccos|⟨f_s, p_n,s⟩|`` over the S = n_features +
n_inputs quaternions), pruned by default to ``DEFAULT_PROTOTYPES`` k-means prototypes with
k = ``train.DEFAULT_K_PRUNED``: the recipe measured as the most accurate learner on Bandai-Namco
(docs/results/beyond-paper.md sections 7–8; ``weighted_nns.py`` is its research code, all weights 1).

Samples follow the device's rule (firmware ``sp_history``): the past of a frame is the frame Δ
earlier in its trial, or the trial's first frame before Δ frames (zero motion at the first frame), so
that the database holds what a stream computes.
"""

from __future__ import annotations

import numpy as np

from sparsepose.core.dataset import Dataset
from sparsepose.core.features import HalfLayout, motion_quaternions
from sparsepose.core.motion import MotionFeatures, past_index, trial_starts

#: Prototypes of each half's pruned database (the size measured in beyond-paper.md section 7).
DEFAULT_PROTOTYPES = 1024
#: Δ of the learner, seconds (the only Δ measured for the NNS, beyond-paper.md section 6).
DEFAULT_DELTA_S = 0.1


def past_world(ds: Dataset, frames: np.ndarray, motion: MotionFeatures) -> np.ndarray:
    """(N, 23, 4) world orientations Δ before each frame of ``frames``, clamped to its trial's start."""
    frames = np.asarray(frames, dtype=np.int64)
    d = motion.frames(float(ds.frame_rate))
    return np.asarray(ds.quat[past_index(frames, trial_starts(ds)[frames], d)], dtype=np.float64)


def motion_features(layout: HalfLayout, now: np.ndarray, past: np.ndarray) -> np.ndarray:
    """(N, len(layout.inputs), 4) float32: ``canonical(past⁻¹ ⊗ now)`` per input sensor of the half."""
    return motion_quaternions(layout, now, past, "sensor").astype(np.float32)
