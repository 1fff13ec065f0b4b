"""A causal output smoother for the snapshot estimators ("beyond the paper": less jitter).

The filter is a one-euro filter on the unit sphere: per estimated segment an exponential slerp
``y_t = slerp(y_{t-1}, x_t, alpha_t)`` whose smoothing factor rises with the (filtered) angular speed
of the input, so slow poses are smoothed hard and fast motion is followed closely.

Latency bound: ``alpha_t`` is clamped to ``[alpha_min, 1]`` with ``alpha_min = 0.5``. An exponential
filter with factor ``alpha`` lags a constant-speed input by ``(1 - alpha) / alpha`` frames, which is
at most 1 frame for ``alpha >= 0.5``; a step reaches half its height in the very frame it arrives
(``alpha >= 0.5``) and 75 % one frame later. So the smoother adds at most one frame of latency at any
frame rate. It is causal (uses only the present and past frames) and resets at trial boundaries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core import quantisation as q
from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import SMOOTH_MAX_STAGES

ALPHA_MIN_BOUND = 0.5  # the one-frame-latency guarantee


def _alpha(cutoff_hz: np.ndarray | float, rate: float) -> np.ndarray:
    tau = 1.0 / (2.0 * np.pi * np.asarray(cutoff_hz, dtype=np.float64))
    return 1.0 / (1.0 + tau * rate)


@dataclass
class OneEuroQuaternion:
    """Streaming smoother of (S, 4) orientations, one call to :meth:`step` per frame."""

    # Defaults: the device's smoother (sp_smooth.c, codegen/golden_smooth.py), whose integer form
    # follows this one within 0.5 degrees (tests/test_smooth_rule.py).
    frame_rate: float
    min_cutoff_hz: float = q.SMOOTH_MIN_CUTOFF_MHZ / 1000
    beta: float = q.SMOOTH_BETA_MHZ / 1000  # cutoff increase (Hz) per rad/s of angular speed
    speed_cutoff_hz: float = q.SMOOTH_SPEED_CUTOFF_MHZ / 1000
    alpha_min: float = q.SMOOTH_ALPHA_MIN_Q14 / q.Q_ONE

    def __post_init__(self) -> None:
        if not self.frame_rate > 0:
            raise SparseposeError(f"smoother frame rate must be positive, not {self.frame_rate}")
        if not ALPHA_MIN_BOUND <= self.alpha_min <= 1.0:
            raise SparseposeError(
                f"smoother alpha_min {self.alpha_min} outside [{ALPHA_MIN_BOUND}, 1]: below 0.5 the filter "
                "would add more than one frame of latency"
            )
        self.reset()

    def reset(self) -> None:
        self._y: np.ndarray | None = None
        self._speed: np.ndarray | None = None
        self._prev: np.ndarray | None = None

    def step(self, x: np.ndarray) -> np.ndarray:
        x = qt.normalize(np.asarray(x, dtype=np.float64))
        if self._y is None or self._prev is None or self._speed is None:
            self._y = x.copy()
            self._prev = x.copy()
            self._speed = np.zeros(x.shape[:-1])
            return x.copy()
        raw_speed = qt.angle_between(x, self._prev) * self.frame_rate
        a_d = _alpha(self.speed_cutoff_hz, self.frame_rate)
        self._speed = self._speed + a_d * (raw_speed - self._speed)
        cutoff = self.min_cutoff_hz + self.beta * self._speed
        alpha = np.clip(_alpha(cutoff, self.frame_rate), self.alpha_min, 1.0)
        self._y = qt.slerp(self._y, x, alpha)
        self._prev = x
        return self._y.copy()


def smooth_sequence(
    q: np.ndarray,
    frame_rate: float,
    segments: list[tuple[int, int]] | None = None,
    columns: list[int] | None = None,
    stages: int = 1,
    **params: float,
) -> np.ndarray:
    """Smooth (N, S, 4) orientations causally, restarting at every (start, stop) segment.

    ``columns``: which of the S orientations to smooth (default all); the others pass through.
    ``stages``: filters in series, each smoothing the previous one's output (the device's STREAM_START
    flag bit 2 runs 2: at most two frames of lag).
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 3 or q.shape[-1] != 4:
        raise SparseposeError(f"smoother expects (frames, segments, 4) orientations, got {q.shape}")
    cols = list(range(q.shape[1])) if columns is None else list(columns)
    out = q.copy()
    if not cols:
        return out
    if not 1 <= int(stages) <= SMOOTH_MAX_STAGES:
        raise SparseposeError(f"smoother stages must be 1..{SMOOTH_MAX_STAGES}, not {stages}")
    filters = [OneEuroQuaternion(frame_rate, **params) for _ in range(int(stages))]
    for a, b in segments if segments is not None else [(0, q.shape[0])]:
        for filt in filters:
            filt.reset()
        for t in range(a, b):
            x = q[t, cols]
            for filt in filters:
                x = filt.step(x)
            out[t, cols] = x
    return out
