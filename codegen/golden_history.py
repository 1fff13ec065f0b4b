"""The golden per-stream history: motion features in integer arithmetic, as the firmware computes them.

A temporal learner (``trainer/models/temporal.py``, ``trainer/models/weighted_nns.py``) reads, besides
the frame's sensor quaternions, each sensor's rotation since t − Δ::

    m_s(t) = canonical(q_s(t − Δ)* ⊗ q_s(t))         (Q14, golden.qmul: Q28 sums, round half up)

The device keeps the last ``depth`` = max Δ (in frames) sensor frames of the stream in a ring
(:class:`History`). The float definition (``past_index``) takes frame ``max(t − Δ, first)``: before
Δ frames have been seen the past is the stream's first frame, and the first frame itself has no past
(``m = identity``, zero motion). The ring gives exactly that: :meth:`History.past` returns the frame
``min(Δ, seen)`` back, and the caller pushes the frame *after* computing its features.

Protocol meaning (the lead wires it): STREAM_START and RESET clear the history; each STREAM frame
computes its features with the history, then pushes its sensor quaternions. A stateless INFER uses
an empty history — zero motion — which is the same as the first frame of a stream.

The MLP reads ``sat16(vec(m) << gain_shift)`` (:func:`motion_inputs_q14`, the gain ``2^gain_shift``
of ``MotionSpec.gains``); the NNS reads ``m`` as one more feature quaternion.
"""

from __future__ import annotations

import numpy as np

from sparsepose.codegen.golden import canonical, conj, qmul, sat16


class History:
    """Ring of the last ``depth`` frames of ``n_sensors`` Q14 quaternions (int16 range) of one stream."""

    def __init__(self, depth: int, n_sensors: int) -> None:
        if depth < 1 or n_sensors < 1:
            raise ValueError(f"history needs depth >= 1 and n_sensors >= 1, not {depth}, {n_sensors}")
        self.depth, self.n_sensors = depth, n_sensors
        self.ring = np.zeros((depth, n_sensors, 4), dtype=np.int64)
        self.seen = 0  # frames pushed since the last reset, saturating at depth
        self.head = 0  # the slot the next frame goes to

    def reset(self) -> None:
        """STREAM_START / RESET: forget every frame (the next frame has zero motion)."""
        self.seen, self.head = 0, 0

    def push(self, q: np.ndarray) -> None:
        """Append one frame (n_sensors, 4) after its features were computed."""
        self.ring[self.head] = np.asarray(q, dtype=np.int64)
        self.head = (self.head + 1) % self.depth
        self.seen = min(self.seen + 1, self.depth)

    def past(self, d: int, now: np.ndarray) -> np.ndarray:
        """The frame ``d`` back (1 <= d <= depth), or the oldest held when fewer were seen; ``now``
        itself when the history is empty."""
        if not 1 <= d <= self.depth:
            raise ValueError(f"Δ of {d} frames is outside the history depth 1..{self.depth}")
        if self.seen == 0:
            return np.asarray(now, dtype=np.int64)
        back = min(d, self.seen)
        return self.ring[(self.head - back) % self.depth].copy()


def motion_q14(past: np.ndarray, now: np.ndarray) -> np.ndarray:
    """``canonical(past* ⊗ now)`` per sensor, Q14 (the integer :func:`~sparsepose.core.features.motion_quaternions`)."""
    return canonical(qmul(conj(past), now))


def motion_inputs_q14(m: np.ndarray, gain_shift: int) -> np.ndarray:
    """The MLP's motion inputs: the vector parts times ``2^gain_shift``, int16-saturated: (..., 3)."""
    if not 0 <= gain_shift <= 14:
        raise ValueError(f"gain shift must be in 0..14, not {gain_shift}")
    return sat16(np.asarray(m, dtype=np.int64)[..., 1:] << np.int64(gain_shift))


def stream_motion(frames: np.ndarray, deltas: tuple[int, ...]) -> np.ndarray:
    """Motion quaternions of a whole stream (T, n_sensors, 4) Q14, as the device computes them frame
    by frame from a fresh history: (T, len(deltas), n_sensors, 4)."""
    frames = np.asarray(frames, dtype=np.int64)
    hist = History(max(deltas), frames.shape[1])
    out = np.zeros((len(frames), len(deltas)) + frames.shape[1:], dtype=np.int64)
    for t, q in enumerate(frames):
        for j, d in enumerate(deltas):
            out[t, j] = motion_q14(hist.past(d, q), q)
        hist.push(q)
    return out
