"""Input and output features shared by both learners (and mirrored in fixed point by the firmware).

A learner for one body half sees the calibrated orientations of its sensed segments in the world
frame, pelvis first. Features, in order:

1. pelvis-relative: ``r_s = q_pelvis⁻¹ ⊗ q_s`` for each non-pelvis input segment;
2. optionally the pelvis inclination ``remove_heading(q_pelvis)`` as one more feature quaternion
   (relative to itself the pelvis is the identity and carries nothing);
3. relative to the reference pose: ``x_s = ref_s⁻¹ ⊗ r_s``, then sign-canonicalised (w >= 0).
   The reference is the N-pose (identity by the dataset convention) or the training mean pose. Near
   the reference the double cover ``q ~ -q`` never flips, which a plain ``w >= 0`` rule on raw
   pelvis-relative limbs (often near 180°) would do erratically.

Outputs are the half's remaining segments, pelvis-relative, in the same reference-relative,
canonical form; a prediction maps back with ``r_o = ref_o ⊗ normalise(y_o)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import SEGMENT_INDEX, SensorConfiguration


@dataclass(frozen=True)
class HalfLayout:
    """Which segments one half-body learner reads and writes."""

    half: str
    inputs: tuple[str, ...]  # sensed segments, pelvis first
    outputs: tuple[str, ...]  # estimated segments
    pelvis_inclination: bool

    @classmethod
    def of(cls, config: SensorConfiguration, half: str, pelvis_inclination: bool) -> HalfLayout:
        return cls(half, config.inputs(half), config.outputs(half), pelvis_inclination)

    @property
    def feature_segments(self) -> tuple[str, ...]:
        """Names of the input feature quaternions (the inclination is called 'PelvisInclination')."""
        rel = tuple(s for s in self.inputs if s != "Pelvis")
        return rel + (("PelvisInclination",) if self.pelvis_inclination else ())

    @property
    def n_features(self) -> int:
        return len(self.feature_segments)


def input_quaternions(layout: HalfLayout, world: np.ndarray) -> np.ndarray:
    """Pelvis-relative input quaternions (before the reference): (N, n_features, 4).

    ``world``: (N, 23, 4) segment orientations, or (N, len(layout.inputs), 4) in ``layout.inputs`` order.
    """
    world = np.asarray(world, dtype=np.float64)
    if world.shape[-2] == len(SEGMENT_INDEX):
        world = world[..., [SEGMENT_INDEX[s] for s in layout.inputs], :]
    pelvis = world[..., :1, :]
    rel = qt.relative(pelvis, world[..., 1:, :])
    if layout.pelvis_inclination:
        rel = np.concatenate([rel, qt.remove_heading(pelvis)], axis=-2)
    return rel


def to_reference(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``canonical(ref⁻¹ ⊗ q)``: quaternions relative to the reference pose, w >= 0."""
    return qt.canonical(qt.relative(ref, q))


def from_reference(y: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_reference` on (possibly unnormalised) predictions: unit, w >= 0."""
    return qt.canonical(qt.multiply(ref, qt.normalize(y)))


def mean_pose(q: np.ndarray) -> np.ndarray:
    """Mean orientation per column of (N, S, 4): sign-aligned to a first estimate, averaged."""
    q = np.asarray(q, dtype=np.float64)
    first = qt.normalize(qt.canonical(q).mean(axis=0))
    aligned = qt.align_signs(q, first)
    return qt.canonical(qt.normalize(aligned.mean(axis=0)))


def output_quaternions(layout: HalfLayout, world: np.ndarray) -> np.ndarray:
    """Pelvis-relative orientations of a half's output segments: (N, n_out, 4)."""
    world = np.asarray(world, dtype=np.float64)
    idx = [SEGMENT_INDEX[s] for s in layout.outputs]
    return qt.relative(world[..., :1, :], world[..., idx, :])


#: How a motion feature measures the change of a sensor over Δ (:func:`motion_quaternions`).
MOTION_FRAMES = ("sensor", "pelvis")


def motion_quaternions(layout: HalfLayout, now: np.ndarray, past: np.ndarray, frame: str = "sensor") -> np.ndarray:
    """The rotation of each input sensor over the last Δ: (N, n_motion, 4), canonical (w >= 0).

    ``now``/``past``: (N, 23, 4) or (N, len(layout.inputs), 4) world orientations at t and t − Δ.

    * ``frame="sensor"``: ``m_s = q_s(t−Δ)⁻¹ ⊗ q_s(t)`` for every input sensor, pelvis included — the
      rotation a gyroscope integrates over Δ, in the sensor's own frame. A world heading ``h`` cancels
      (``(h q₁)⁻¹ (h q₂) = q₁⁻¹ q₂``), so it is as heading-free as the pelvis-relative features.
    * ``frame="pelvis"``: ``m_s = r_s(t−Δ)⁻¹ ⊗ r_s(t)`` of the pelvis-relative ``r_s = q_p⁻¹ ⊗ q_s``
      (non-pelvis inputs only): the limb's motion relative to the pelvis.

    Near the identity for any Δ of a tenth of a second or so, so the sign rule ``w >= 0`` never flips.
    """
    if frame not in MOTION_FRAMES:
        raise ValueError(f"motion frame must be one of {MOTION_FRAMES}, not {frame!r}")
    now = np.asarray(now, dtype=np.float64)
    past = np.asarray(past, dtype=np.float64)
    if now.shape[-2] == len(SEGMENT_INDEX):
        cols = [SEGMENT_INDEX[s] for s in layout.inputs]
        now, past = now[..., cols, :], past[..., cols, :]
    if frame == "pelvis":
        now = qt.relative(now[..., :1, :], now[..., 1:, :])
        past = qt.relative(past[..., :1, :], past[..., 1:, :])
    return qt.canonical(qt.relative(past, now))
