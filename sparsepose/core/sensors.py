"""Simulated IMU orientation readings and N-pose sensor-to-segment calibration.

A sensor strapped to a segment reads ``q_sensor = q_segment ⊗ q_mount`` (the mounting offset is the
sensor's orientation in the segment frame). Noise is applied in the world frame, where a fusion
filter's errors live: heading noise is a rotation about the vertical axis, inclination noise a small
rotation about a horizontal axis, both pre-multiplied: ``q_noisy = q_err ⊗ q_sensor``.

Calibration (the paper's N-pose, section 2.3): while the subject stands in the N-pose every segment
frame is aligned with the world frame, so the mounting is estimated as
``q_mount = q_segment,npose⁻¹ ⊗ q_sensor,npose`` and later readings map back to segments with
``q_segment = q_sensor ⊗ q_mount⁻¹``. A window of N-pose readings is reduced to one reading per
sensor by :func:`npose_mean` (sign-aligned sum, normalised), the float twin of the device's integer
calibration (``codegen/golden_calib.py``).

This module is shared by the trainer (noise-augmented training, the noise experiments) and the host
(``verify``/``stream --raw-sensors`` simulate real sensor readings), so it lives in the core.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError

Z_AXIS = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class NoiseModel:
    """White orientation noise of a fusion filter.

    ``heading_deg``: standard deviation of the Gaussian heading error (degrees), or, when
    ``heading_samples_deg`` is given, an empirical distribution to draw from with replacement.
    ``inclination_deg``: standard deviation of the tilt error about a random horizontal axis.
    """

    heading_deg: float = 0.0
    inclination_deg: float = 0.0
    heading_samples_deg: tuple[float, ...] | None = None

    @property
    def is_zero(self) -> bool:
        return self.heading_deg == 0 and self.inclination_deg == 0 and not self.heading_samples_deg


#: Figure 10 of the paper: indoor MTx error standard deviations (yaw 4.51°, roll 0.47°, pitch 0.51°).
PAPER_MEASURED_NOISE = NoiseModel(heading_deg=4.51, inclination_deg=0.49)


def random_mounts(n: int, max_angle_deg: float, rng: np.random.Generator) -> np.ndarray:
    """Random mounting offsets of at most ``max_angle_deg``: (n, 4)."""
    axis = rng.normal(size=(n, 3))
    ang = np.deg2rad(max_angle_deg) * rng.uniform(0, 1, size=n)
    return qt.from_axis_angle(axis, ang)


def simulate(
    segment_quat: np.ndarray,
    mounts: np.ndarray | None = None,
    noise: NoiseModel | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Sensor readings for segment orientations (..., S, 4) with mounts (S, 4) and noise."""
    q = np.asarray(segment_quat, dtype=np.float64)
    if mounts is not None:
        q = qt.multiply(q, np.asarray(mounts, dtype=np.float64))
    if noise is not None and not noise.is_zero:
        q = apply_noise(q, noise, rng if rng is not None else np.random.default_rng(0))
    return q


def apply_noise(q: np.ndarray, noise: NoiseModel, rng: np.random.Generator) -> np.ndarray:
    """Pre-multiply independent white heading and inclination errors onto every quaternion."""
    shape = q.shape[:-1]
    if noise.heading_samples_deg:
        samples = np.asarray(noise.heading_samples_deg, dtype=float)
        if not np.all(np.isfinite(samples)):
            raise SparseposeError("empirical heading noise samples must be finite numbers of degrees")
        yaw = np.deg2rad(rng.choice(samples, size=shape) * rng.choice([-1.0, 1.0], size=shape))
    else:
        yaw = np.deg2rad(noise.heading_deg) * rng.normal(size=shape)
    err = qt.from_axis_angle(np.broadcast_to(Z_AXIS, shape + (3,)), yaw)
    if noise.inclination_deg > 0:
        phi = rng.uniform(0, 2 * np.pi, size=shape)
        axis = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)
        tilt = qt.from_axis_angle(axis, np.deg2rad(noise.inclination_deg) * rng.normal(size=shape))
        err = qt.multiply(err, tilt)
    return qt.multiply(err, q)


def calibrate_mounts(sensor_npose: np.ndarray, segment_npose: np.ndarray | None = None) -> np.ndarray:
    """Estimate mounting offsets from readings taken in the N-pose: (S, 4).

    ``segment_npose`` defaults to the ideal N-pose (identity orientations).
    """
    sensor_npose = np.asarray(sensor_npose, dtype=np.float64)
    if segment_npose is None:
        segment_npose = np.broadcast_to(qt.IDENTITY, sensor_npose.shape)
    return qt.normalize(qt.relative(segment_npose, sensor_npose))


def sensor_to_segment(sensor_quat: np.ndarray, mounts: np.ndarray) -> np.ndarray:
    """Segment orientations from calibrated sensor readings: ``q_sensor ⊗ q_mount⁻¹``."""
    return qt.multiply(np.asarray(sensor_quat, dtype=np.float64), qt.conjugate(np.asarray(mounts, dtype=np.float64)))


def npose_mean(window: np.ndarray) -> np.ndarray:
    """One reading per sensor from a still N-pose window (W, S, 4): ``normalize(Σ_t align(q_t, q_0))``.

    The sign-aligned arithmetic mean, normalised, is the chordal mean of nearby orientations; it is
    what the device computes in integers (``golden_calib.window_mean``)."""
    w = np.asarray(window, dtype=np.float64)
    if w.ndim != 3 or w.shape[0] < 1 or w.shape[-1] != 4:
        raise SparseposeError(f"an N-pose window must be (frames >= 1, sensors, 4), got {w.shape}")
    return qt.mean(w, axis=0)


def simulate_raw(
    segment_quat: np.ndarray, max_mount_deg: float, noise: NoiseModel | None, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Seeded sensor readings for segment orientations (N, S, 4): random mounts of at most
    ``max_mount_deg`` (one per sensor), then the noise model. Returns (readings, mounts)."""
    q = np.asarray(segment_quat, dtype=np.float64)
    if q.ndim != 3 or q.shape[-1] != 4:
        raise SparseposeError(f"segment orientations must be (frames, sensors, 4), got {q.shape}")
    if not (np.isfinite(max_mount_deg) and 0.0 <= max_mount_deg <= 180.0):
        raise SparseposeError(f"the mounting offset bound must be 0..180 degrees, not {max_mount_deg}")
    rng = np.random.default_rng(seed)
    mounts = random_mounts(q.shape[1], max_mount_deg, rng)
    return simulate(q, mounts, noise, rng), mounts
