"""Training-data augmentation for the learners: poses a training set lacks, made from the ones it has.

All functions work on world segment orientations (..., 23, 4) (wxyz, the dataset convention that
every segment frame is the world frame in the N-pose, Xsens axes: x forward, y left, z up).

* :func:`mirror` — the left/right mirror image of a pose. Reflecting the world in the sagittal
  plane (``y → −y``, the matrix ``M = diag(1, −1, 1)``) maps a rotation ``R`` to ``M R M``; a rotation
  by θ about axis ``a`` becomes one by −θ about ``M a``, i.e. the quaternion ``(w, x, y, z)`` becomes
  ``(w, −x, y, −z)``. The mirrored pose puts the reflected orientation of each segment on its
  left/right partner (:data:`MIRROR_INDEX`; the body model's offsets are mirror-symmetric, so the
  mirrored skeleton is the same skeleton). Since conjugation by ``M`` is a homomorphism,
  pelvis-relative orientations mirror the same way.
* :func:`tilt_pelvis` — the pelvis alone rotated about its own lateral (pitch) and forward (roll)
  axes, ``q_pelvis ← q_pelvis ⊗ R_y(θ) ⊗ R_x(φ)``, every other segment unchanged in the world. Inputs
  and targets (both pelvis-relative) change together. It covers subjects and rigs whose pelvis sits
  at another angle to the trunk and legs (CMU subject 005's is pitched ~22° forward, the other
  three 6–9°), which a model trained on the others otherwise meets outside its training range.
* :func:`perturb_sensors` — a fresh small rotation ``m`` per sample and sensor, ``q ← q ⊗ m``, of
  angle ~ N(0, σ) about a uniformly random axis: calibration and mounting error of a worn sensor.
  Inputs only (the targets stay the clean recording).
"""

from __future__ import annotations

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import SEGMENT_INDEX, SEGMENTS

#: Sign flips of (w, x, y, z) that reflect an orientation in the sagittal plane (y → −y).
MIRROR_SIGNS = np.array([1.0, -1.0, 1.0, -1.0])


def _partner(name: str) -> str:
    if name.startswith("Left"):
        return "Right" + name[4:]
    if name.startswith("Right"):
        return "Left" + name[5:]
    return name


#: ``MIRROR_INDEX[i]``: the segment whose reflected orientation segment i takes in the mirror image.
MIRROR_INDEX: tuple[int, ...] = tuple(SEGMENT_INDEX[_partner(s)] for s in SEGMENTS)


def mirror(world: np.ndarray) -> np.ndarray:
    """The left/right mirror image of (..., 23, 4) world orientations (see the module docstring)."""
    world = np.asarray(world, dtype=np.float64)
    return world[..., list(MIRROR_INDEX), :] * MIRROR_SIGNS


def tilt_pelvis(world: np.ndarray, pitch_deg: float, roll_deg: float, rng: np.random.Generator) -> np.ndarray:
    """(N, 23, 4) with each frame's pelvis rotated by pitch ~ N(0, pitch_deg), roll ~ N(0, roll_deg)
    about its own y and x axes; the other segments keep their world orientations."""
    world = np.array(world, dtype=np.float64)
    n = world.shape[0]
    pitch = np.deg2rad(pitch_deg) * rng.standard_normal(n)
    roll = np.deg2rad(roll_deg) * rng.standard_normal(n)
    ry = qt.from_axis_angle(np.broadcast_to([0.0, 1.0, 0.0], (n, 3)), pitch)
    rx = qt.from_axis_angle(np.broadcast_to([1.0, 0.0, 0.0], (n, 3)), roll)
    p = SEGMENT_INDEX["Pelvis"]
    world[:, p] = qt.multiply(world[:, p], qt.multiply(ry, rx))
    return world


def random_rotations(shape: tuple[int, ...], sigma_deg: float, rng: np.random.Generator) -> np.ndarray:
    """Rotations (*shape, 4) about uniformly random axes by angles ~ N(0, sigma_deg)."""
    axis = rng.standard_normal(shape + (3,))
    ang = np.deg2rad(sigma_deg) * rng.standard_normal(shape)
    return qt.from_axis_angle(axis, ang)


def perturb_sensors(inputs: np.ndarray, sigma_deg: float, rng: np.random.Generator) -> np.ndarray:
    """Sensor orientations (N, S, 4) times a fresh random rotation per sample and sensor."""
    inputs = np.asarray(inputs, dtype=np.float64)
    if sigma_deg <= 0:
        return inputs
    return qt.multiply(inputs, random_rotations(inputs.shape[:-1], sigma_deg, rng))
