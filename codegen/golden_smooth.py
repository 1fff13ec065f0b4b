"""The stream output smoother in integers: the golden twin of firmware/src/sp_smooth.c.

Why: the learners' poses jitter more than the recordings (Bandai-Namco 178 m/s³ for ``mlp+nns``
against 134 in the recording; docs/results/beyond-paper.md section 11); a causal one-euro filter
per estimated segment (the float twin is ``trainer/evaluate/smoothing.py``) brings it below the
recording's for +0.0–0.04 cm. It runs on the device, in the stream only (STREAM_START flag bit 1,
docs/protocol.md 3.4): it has state, and INFER stays stateless.

Per stream, from ``rate_hz`` (1..1000) and the constants of :mod:`sparsepose.core.quantisation`
(``SMOOTH_*``), with ``A(c) = round(2^14 · ω_c / (ω_c + 1000 · rate))``, ``ω_c = (c · TWO_PI_Q16) >> 16``
(2π·c for a cutoff ``c`` in mHz; unsigned 64-bit, integer division rounding half up):

* ``a_d = A(SMOOTH_SPEED_CUTOFF_MHZ)``, the speed estimate's low-pass factor (Q14).

Per stream frame, for every estimated segment (the model's output segments; pelvis and sensed
segments pass through) with the pose's unit Q14 quaternion ``x``:

1. The first frame after a (re)start: ``y = prev = x``, ``s = 0``; ``x`` is answered unchanged.
2. ``p = prev``, negated when ``Σ x·prev < 0`` (the near hemisphere); the chord
   ``c = isqrt(Σ (x − p)²)`` (Q14; exact, ≤ 2^29.1 under the root). For unit quaternions the chord is
   ``2 sin(θ/4)`` for a rotation by ``θ``, so ``θ ≈ 2c``: the angular speed ``v = 2 · c · rate``
   (rad/s in Q14, ≤ 4.7·10^7).
3. ``s ← s + ((a_d · (v − s) + 2^13) >> 14)`` (64-bit product, arithmetic shift).
4. The cutoff ``f = SMOOTH_MIN_CUTOFF_MHZ + ((SMOOTH_BETA_MHZ · s + 2^13) >> 14)`` mHz; the factor
   ``α = max(A(f), SMOOTH_ALPHA_MIN_Q14)`` (α ≥ ½: at most one frame of lag).
5. ``y ← canonical(combine(x, y, α))``: the normalised ``α·x + (1 − α)·y`` with ``y`` flipped to
   ``x``'s hemisphere — the ``mlp+nns`` rule of :mod:`.golden_combine` (``sp_combine``), here with
   the new frame as the first member; ``prev ← x``; ``y`` is answered.

With STREAM_START flag bit 2 (``stages = 2``) a second filter, the same steps 1–5 with its own
state, smooths the first one's answers ``y`` as its ``x``: at most two frames of lag.

The float filter differs on purpose where the device would need trigonometry: slerp → nlerp and the
rotation angle → twice the chord (within 1 % below 60° per frame).
"""

from __future__ import annotations

import numpy as np

from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import (
    Q_FRAC_BITS,
    Q_ONE,
    SMOOTH_ALPHA_MIN_Q14,
    SMOOTH_BETA_MHZ,
    SMOOTH_MAX_STAGES,
    SMOOTH_MIN_CUTOFF_MHZ,
    SMOOTH_SPEED_CUTOFF_MHZ,
    TWO_PI_Q16,
    round_shift,
)

from . import golden


def cutoff_alpha_q14(cutoff_mhz: np.ndarray | int, rate_hz: int) -> np.ndarray:
    """``A(c)`` of the module doc: the exponential factor of cutoff ``c`` mHz at ``rate_hz``, Q14."""
    c = np.asarray(cutoff_mhz, dtype=np.int64)
    omega = (c * np.int64(TWO_PI_Q16)) >> np.int64(16)
    den = omega + np.int64(1000 * int(rate_hz))
    return (omega * np.int64(Q_ONE) + den // 2) // den


def _nlerp(x: np.ndarray, y: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``combine_q14(x, y, a)`` with one ``a`` per quaternion (``golden_combine`` steps 1–6)."""
    ux, uy = golden.normalize(x), golden.normalize(y)
    dot = np.sum(ux * uy, axis=-1, keepdims=True)
    uy = np.where(dot < 0, -uy, uy)
    a = a[..., None]
    mixed = golden.normalize(round_shift(a * ux + (np.int64(Q_ONE) - a) * uy, Q_FRAC_BITS))
    return np.where(a == Q_ONE, ux, mixed)


class _Stage:
    """One filter of the module doc, over the smoothed rows only: steps 1–5 per frame."""

    def __init__(self, rate_hz: int, speed_alpha: int) -> None:
        self.rate, self.speed_alpha = rate_hz, speed_alpha
        self.y: np.ndarray | None = None
        self.prev = np.zeros((0, 4), dtype=np.int64)
        self.speed = np.zeros(0, dtype=np.int64)

    def step(self, x: np.ndarray) -> np.ndarray:
        if self.y is None:
            self.y, self.prev, self.speed = x.copy(), x.copy(), np.zeros(len(x), dtype=np.int64)
            return x
        dot = np.sum(x * self.prev, axis=-1, keepdims=True)
        near = np.where(dot < 0, -self.prev, self.prev)
        chord = golden.isqrt(np.sum((x - near) ** 2, axis=-1))
        v = 2 * chord * self.rate
        self.speed = self.speed + round_shift(np.int64(self.speed_alpha) * (v - self.speed), Q_FRAC_BITS)
        cutoff = SMOOTH_MIN_CUTOFF_MHZ + round_shift(np.int64(SMOOTH_BETA_MHZ) * self.speed, Q_FRAC_BITS)
        alpha = np.maximum(cutoff_alpha_q14(cutoff, self.rate), SMOOTH_ALPHA_MIN_Q14)
        self.y = golden.canonical(_nlerp(x, self.y, alpha))
        self.prev = x
        return self.y


class StreamSmoother:
    """The smoother of one stream (module doc): :meth:`step` per answered frame, :meth:`reset` at a
    (re)start. ``segments``: the pose rows it smooths (the others pass through); ``stages``: filters
    in series (STREAM_START flag bit 2: 2), each smoothing the previous one's answer."""

    def __init__(self, rate_hz: int, segments: tuple[int, ...], stages: int = 1) -> None:
        if not 1 <= int(rate_hz) <= 1000:
            raise SparseposeError(f"stream rate must be 1..1000 Hz, not {rate_hz}")
        if not 1 <= int(stages) <= SMOOTH_MAX_STAGES:
            raise SparseposeError(f"smoother stages must be 1..{SMOOTH_MAX_STAGES}, not {stages}")
        self.rate = int(rate_hz)
        self.stages = int(stages)
        self.cols = np.asarray(sorted(set(segments)), dtype=np.int64)
        self.speed_alpha = int(cutoff_alpha_q14(SMOOTH_SPEED_CUTOFF_MHZ, self.rate))
        self.reset()

    def reset(self) -> None:
        self._stages = [_Stage(self.rate, self.speed_alpha) for _ in range(self.stages)]

    def step(self, pose: np.ndarray) -> np.ndarray:
        """One answered pose (23, 4) Q14 → the smoothed pose (23, 4) int64."""
        out = np.asarray(pose, dtype=np.int64).copy()
        x = out[self.cols]
        for stage in self._stages:
            x = stage.step(x)
        out[self.cols] = x
        return out


def smoothed_segments(im: golden.IntegerModel) -> tuple[int, ...]:
    """The pose rows the device smooths: every half's output segments (the estimated ones)."""
    return tuple(sorted({s for h in im.halves for s in h.output_segments}))


def smooth_stream(poses: np.ndarray, rate_hz: int, segments: tuple[int, ...], stages: int = 1) -> np.ndarray:
    """The smoothed answers of a fresh stream's poses (T, 23, 4) Q14: (T, 23, 4) int64."""
    f = StreamSmoother(rate_hz, segments, stages)
    return np.stack([f.step(p) for p in np.asarray(poses)]) if len(poses) else np.asarray(poses, dtype=np.int64)
