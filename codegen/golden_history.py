"""The golden per-stream history: motion features in integer arithmetic, as the firmware computes them.

A temporal learner (``trainer/models/temporal.py``, ``trainer/models/weighted_nns.py``) reads, besides
the frame's sensor quaternions, each sensor's rotation since t − Δ::

    m_s(t) = canonical(q_s(t − Δ)* ⊗ q_s(t))         (Q14, golden.qmul: Q28 sums, round half up)

The device keeps the last ``depth`` = max Δ (in frames) sensor frames of the stream in a ring
(:class:`History`). The float definition (``past_index``) takes frame ``max(t − Δ, first)``: before
Δ frames have been seen the past is the stream's first frame, and the first frame itself has no past
(``m = identity``, zero motion). The ring gives exactly that: :meth:`History.past` returns the frame
``min(Δ, seen)`` back, and the caller pushes the frame *after* computing its features.

Protocol meaning (firmware/src/protocol_device.c, docs/protocol.md 3.4): STREAM_START and RESET
clear the history; each STREAM frame (and each raw-CAN set) computes its features with the history,
then pushes its calibrated sensor quaternions — a frame whose inference fails is not pushed. A
stateless INFER uses an empty history — zero motion — which is the same as the first frame of a
stream. The history's Δ is the model's in frames at the stream's ``rate_hz``
(:func:`stream_depth`, ``MotionFeatures.frames``); above ``HISTORY_MAX_DEPTH`` frames (the device's
``SP_HISTORY_MAX_DEPTH``) the device refuses STREAM_START with BAD_INPUT detail 1 (the rate), and
:func:`stream_depth` raises.

The MLP reads ``sat16(vec(m) << gain_shift)`` (:func:`motion_inputs_q14`, the gain ``2^gain_shift``
of ``MotionSpec.gains``); the NNS reads ``m`` as one more feature quaternion.
"""

from __future__ import annotations

import numpy as np

from sparsepose.codegen.golden import HISTORY_MAX_DEPTH, IntegerModel, infer, motion_q14, sat16
from sparsepose.core.errors import SparseposeError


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


def delta_frames(delta_us: int, rate_hz: int) -> int:
    """Δ in frames at ``rate_hz`` as the device computes it: ``max(1, (Δ_µs · rate + 5·10⁵) / 10⁶)``
    (integer division; ``sparsepose.core.motion.MotionFeatures.frames`` for an integer rate)."""
    return max(1, (int(delta_us) * int(rate_hz) + 500_000) // 1_000_000)


def stream_depth(im: IntegerModel, rate_hz: int) -> int:
    """The history depth of a stream at ``rate_hz`` (1..1000): Δ in frames; refused (as the device's
    STREAM_START, BAD_INPUT detail 1) above :data:`HISTORY_MAX_DEPTH`. 1 for a model without motion."""
    if not 1 <= int(rate_hz) <= 1000:
        raise SparseposeError(f"stream rate must be 1..1000 Hz, not {rate_hz}")
    if not im.motion_delta_us:
        return 1
    d = delta_frames(im.motion_delta_us, rate_hz)
    if d > HISTORY_MAX_DEPTH:
        top = max(r for r in range(1, 1001) if delta_frames(im.motion_delta_us, r) <= HISTORY_MAX_DEPTH)
        raise SparseposeError(
            f"the model's motion Δ of {im.motion_delta_us / 1e6:g} s is {d} frames at {rate_hz} Hz; the device "
            f"history holds {HISTORY_MAX_DEPTH} (stream at {top} Hz or less)"
        )
    return d


def infer_stream(im: IntegerModel, frames: np.ndarray, rate_hz: int) -> np.ndarray:
    """The poses a device answers to a fresh stream's STREAM_FRAMEs (T, n_sensors, 4) Q14 at
    ``rate_hz``: per frame, features with the history, then push (:class:`History`): (T, 23, 4) int16.
    Every frame must be valid (an invalid one would be answered with an ERROR and not pushed)."""
    frames = np.asarray(frames, dtype=np.int64)
    d = stream_depth(im, rate_hz)
    hist = History(d, frames.shape[1])
    past = np.empty_like(frames)
    for t, q in enumerate(frames):
        past[t] = hist.past(d, q)
        hist.push(q)
    return infer(im, frames, past)
