"""The motion features of a model: each input sensor's rotation over the last Δ seconds.

A model with motion (``PoseModel.motion``, model format version 3) reads, after each half's
orientation features (:mod:`.features`), one more feature quaternion per input sensor of the half,
pelvis first::

    m_s(t) = canonical(q_s(t − Δ)⁻¹ ⊗ q_s(t))          (frame "sensor", features.motion_quaternions)

the rotation a gyroscope integrates over Δ, in the sensor's own frame (heading-free). Δ is stored in
seconds so that a feature means the same at every frame rate; at ``rate`` Hz it is :meth:`frames`
frames, ``max(1, ⌊Δ_µs · rate / 10⁶ + ½⌋)`` with Δ_µs = round(Δ · 10⁶) — half up, in integers, the
rule the device applies to the ``rate_hz`` of STREAM_START (docs/protocol.md 3.4). Before Δ frames of
a trial (or a device stream) the past is its first frame; the first frame has no past (m = identity,
zero motion), which is also what a stateless prediction (``past=None``, a device's INFER) sees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

#: Δ in 1 µs .. 1 s (the device computes Δ_µs · rate_hz in 32 bits: 10⁶ · 1000 < 2³²).
MAX_DELTA_S = 1.0
#: The frames the motion features are measured in that the firmware implements.
FRAMES = ("sensor",)


@dataclass(frozen=True)
class MotionFeatures:
    """Δ in seconds, and the frame the rotation is measured in (only ``"sensor"``)."""

    delta_s: float = 0.1
    frame: str = "sensor"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delta_s) and 1e-6 <= self.delta_s <= MAX_DELTA_S):
            raise SparseposeError(f"motion Δ must be in 0.000001..{MAX_DELTA_S:g} s, not {self.delta_s}")
        if self.frame not in FRAMES:
            raise SparseposeError(f"motion frame must be one of {', '.join(FRAMES)}, not {self.frame!r}")

    @property
    def delta_us(self) -> int:
        """Δ in whole microseconds (what the model image carries)."""
        return int(round(self.delta_s * 1e6))

    def frames(self, rate_hz: float) -> int:
        """Δ in frames at ``rate_hz``: ``max(1, ⌊Δ_µs · rate + 5·10⁵⌋ / 10⁶)`` (integer when the rate is)."""
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise SparseposeError(f"frame rate must be a positive number of Hz, not {rate_hz}")
        if float(rate_hz).is_integer():
            n = (self.delta_us * int(rate_hz) + 500_000) // 1_000_000
        else:
            n = math.floor(self.delta_us * float(rate_hz) / 1e6 + 0.5)
        return max(1, int(n))

    def to_json(self) -> dict:
        return {
            "delta_s": float(self.delta_s),
            "frame": self.frame,
            "features": "per input sensor of each half, pelvis first: canonical(q_s(t - delta)^-1 * q_s(t)), "
            "after the half's orientation features; before delta frames of a trial the past is its first frame",
        }

    @classmethod
    def from_json(cls, entry: object) -> MotionFeatures | None:
        if entry is None:
            return None
        if not isinstance(entry, dict):
            raise SparseposeError(f"motion is {type(entry).__name__}, not an object")
        return cls(float(entry["delta_s"]), str(entry.get("frame", "sensor")))


def past_rows(segments: Sequence[tuple[int, int]], n: int, d: int) -> np.ndarray:
    """Row of frame t − d for every row t of ``n`` rows made of contiguous trials ``segments``
    ([start, stop) each), clamped to the trial's first row; rows outside every segment are their own
    past (zero motion)."""
    idx = np.arange(n, dtype=np.int64)
    out = idx.copy()
    for a, b in segments:
        out[a:b] = np.maximum(idx[a:b] - d, a)
    return out


def past_index(frames: np.ndarray, trial_start: np.ndarray, d: int) -> np.ndarray:
    """Index of frame t − d for every frame t, clamped to its trial's first frame (zero motion there)."""
    frames = np.asarray(frames, dtype=np.int64)
    return np.maximum(frames - d, np.asarray(trial_start, dtype=np.int64))


def trial_starts(ds: Dataset) -> np.ndarray:
    """First frame of each frame's trial, (F,) int64 (−1 outside trials)."""
    out = np.full(ds.frames, -1, dtype=np.int64)
    for t in ds.trials:
        out[t.start : t.stop] = t.start
    return out
