"""Temporal context for the MLP: each sensor's rotation over the last Δ seconds as extra inputs.

The paper's learners see one frame. Motion tells apart poses that one frame cannot (a leg swinging
forward or back through the same angle, an arm rising or falling), so this learner adds, for each
Δ of :class:`MotionSpec`, the rotation of every input sensor since t − Δ
(:func:`sparsepose.core.features.motion_quaternions`)::

    m_s(t) = q_s(t − Δ)⁻¹ ⊗ q_s(t)            (frame "sensor": what a gyroscope integrates over Δ)

and feeds its vector part, times a power-of-two gain ``g``, after the paper's orientation features::

    x(t) = [ x_paper(t),  clip(g · vec(m_s(t)), ±(2 − 2⁻¹⁴)) for each Δ and s ]

The vector part is ``sin(θ/2) · axis`` (≈ ω Δ / 2 for angular velocity ω); ``w`` is redundant
(``√(1 − |v|²)``) and left out. The gain (``2^round(log2(0.4 s / Δ))``: 16 at 1/30 s, 4 at 0.1 s)
spreads typical limb motion over the Q14 input range; the clip is the int16 saturation of the
firmware's inputs, applied in float training too so that float and integer inputs agree.

Δ is given in seconds so that a feature means the same at every frame rate; it becomes
``max(1, round(Δ · rate))`` frames. Before the first Δ of a trial (or a device stream), the history
is the trial's first frame: zero motion (``m = identity``), which is also what a stateless inference
gets. The model is a standard MLP (250-100, hardtanh, QAT) over the longer input; it stores the
mean pose of its training frames, the honest baseline.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import HALVES, NUM_SEGMENTS, SEGMENT_INDEX, SensorConfiguration
from sparsepose.core.dataset import Dataset
from sparsepose.core.features import (
    HalfLayout,
    from_reference,
    input_quaternions,
    mean_pose,
    motion_quaternions,
    to_reference,
)
from sparsepose.core.model import DenseLayer, MeanPose, mlp_forward, mlp_forward_fake_quant
from sparsepose.core.motion import past_index, trial_starts
from sparsepose.core.quantisation import Q_ONE

from . import mlp
from .samples import select_frames, validation_split

#: Largest real input of the integer scheme (int16 in Q14).
INPUT_MAX = (2**15 - 1) / Q_ONE


@dataclass(frozen=True)
class MotionSpec:
    """Which motion inputs: one block per Δ (seconds), measured in ``frame`` (see the module doc)."""

    deltas_s: tuple[float, ...] = (0.1,)
    frame: str = "sensor"
    #: Training only: each epoch, the motion block of this fraction of the rows is zeroed (a still
    #: sensor), so that the MLP uses motion as a hint on top of the pose, never instead of it.
    dropout: float = 0.0

    def frames(self, rate: float) -> tuple[int, ...]:
        """Δ in frames at ``rate`` Hz (at least one)."""
        return tuple(max(1, int(round(d * rate))) for d in self.deltas_s)

    def gains(self) -> tuple[float, ...]:
        """The power-of-two gain of each Δ block: ``2^round(log2(0.4 s / Δ))``."""
        return tuple(float(2 ** round(math.log2(0.4 / d))) for d in self.deltas_s)

    @property
    def label(self) -> str:
        if not self.deltas_s:
            return "none"
        text = self.frame + ":" + "+".join(f"{d:g}" for d in self.deltas_s)
        return text + (f"/d{self.dropout:g}" if self.dropout else "")


def motion_inputs(layout: HalfLayout, now: np.ndarray, pasts: list[np.ndarray], spec: MotionSpec) -> np.ndarray:
    """The motion block of the input vector: (N, len(deltas) · n_motion · 3), gained and clipped."""
    blocks = []
    for past, gain in zip(pasts, spec.gains(), strict=True):
        m = motion_quaternions(layout, now, past, spec.frame)
        blocks.append(np.clip(gain * m[..., 1:], -INPUT_MAX, INPUT_MAX).reshape(len(now), -1))
    return np.concatenate(blocks, axis=1) if blocks else np.zeros((len(now), 0))


@dataclass
class TemporalHalf:
    layout: HalfLayout
    input_ref: np.ndarray  # (n_features, 4)
    output_ref: np.ndarray  # (n_out, 4)
    layers: list[DenseLayer] = field(default_factory=list)

    def inputs(self, now: np.ndarray, pasts: list[np.ndarray], spec: MotionSpec) -> np.ndarray:
        """The MLP's input vectors (N, n_in) from world orientations at t and at each t − Δ."""
        feats = to_reference(input_quaternions(self.layout, now), self.input_ref).reshape(len(now), -1)
        return np.concatenate([feats, motion_inputs(self.layout, now, pasts, spec)], axis=1)

    def predict(self, now: np.ndarray, pasts: list[np.ndarray], spec: MotionSpec, quantized: bool) -> np.ndarray:
        x = self.inputs(now, pasts, spec)
        y = (mlp_forward_fake_quant if quantized else mlp_forward)(self.layers, x)
        return from_reference(y.reshape(len(now), -1, 4), self.output_ref)


@dataclass
class TemporalModel:
    """An MLP per half over orientation and motion inputs; predicts whole trials (it needs the past)."""

    config: SensorConfiguration
    spec: MotionSpec
    frame_rate: float
    halves: dict[str, TemporalHalf]
    baseline: MeanPose
    meta: dict = field(default_factory=dict)

    def predict_trial(self, world: np.ndarray, quantized: bool = False) -> np.ndarray:
        """(N, 23, 4) world orientations of one contiguous trial → (N, 23, 4) pelvis-relative."""
        world = np.asarray(world, dtype=np.float64)
        n = len(world)
        pasts = [world[past_index(np.arange(n), np.zeros(n), d)] for d in self.spec.frames(self.frame_rate)]
        out = np.zeros((n, NUM_SEGMENTS, 4))
        out[..., 0] = 1.0
        idx = list(self.config.indices)
        out[:, idx] = qt.canonical(qt.normalize(qt.relative(world[:, :1], world[:, idx])))
        for hm in self.halves.values():
            if hm.layout.outputs:
                cols = [SEGMENT_INDEX[s] for s in hm.layout.outputs]
                out[:, cols] = hm.predict(world, pasts, self.spec, quantized)
        return out


def feats_width(layout: HalfLayout) -> int:
    """Columns of the paper's orientation features at the start of the input vector."""
    return 4 * layout.n_features


def _with_dropout(x: np.ndarray, start: int, fraction: float, seed: int) -> np.ndarray | Callable[[int], np.ndarray]:
    """``x``, or a function of the epoch that zeroes columns ``start:`` of a fresh ``fraction`` of the rows."""
    if fraction <= 0 or start >= x.shape[1]:
        return x
    rng = np.random.default_rng(seed + 11)

    def epoch(_epoch: int) -> np.ndarray:
        out = x.copy()
        out[rng.random(len(x)) < fraction, start:] = 0.0
        return out

    return epoch


@dataclass
class TemporalOptions:
    hidden: tuple[int, ...] = mlp.DEFAULT_HIDDEN
    max_epochs: int = 1000
    patience: int = 6
    qat_epochs: int = 100
    seed: int = 0
    frame_stride: int = 1


def train_temporal(
    ds: Dataset,
    config: SensorConfiguration,
    spec: MotionSpec,
    opts: TemporalOptions,
    exclude_subjects: tuple[str, ...] = (),
) -> TemporalModel:
    """Train both halves on the (strided) trial frames of ``ds``; the past frames come from the full
    recording (the stride thins the training rows, never the history)."""
    frames = select_frames(ds, exclude_subjects=exclude_subjects, stride=opts.frame_stride)
    starts = trial_starts(ds)[frames]
    now = np.asarray(ds.quat[frames], dtype=np.float64)
    pasts = [np.asarray(ds.quat[past_index(frames, starts, d)], dtype=np.float64) for d in spec.frames(ds.frame_rate)]
    subject = ds.frame_subject()[frames]
    used = sorted({ds.subjects[s] for s in np.unique(subject)})
    baseline = MeanPose.fit(now, used)
    tr, va = validation_split(subject, opts.seed)
    cfg = mlp.FitConfig(
        hidden=tuple(opts.hidden),
        max_epochs=opts.max_epochs,
        patience=opts.patience,
        qat_epochs=opts.qat_epochs,
        seed=opts.seed,
    )
    halves: dict[str, TemporalHalf] = {}
    info: dict[str, dict] = {}
    for half in HALVES:
        layout = HalfLayout.of(config, half, False)
        in_ref = mean_pose(input_quaternions(layout, now)).astype(np.float32)
        outs = qt.relative(now[:, :1], now[:, [SEGMENT_INDEX[s] for s in layout.outputs]])
        out_ref = mean_pose(outs).astype(np.float32)
        hm = TemporalHalf(layout, in_ref, out_ref)
        if layout.outputs:
            x = hm.inputs(now, pasts, spec)
            y = to_reference(outs, out_ref).reshape(len(now), -1)
            result = mlp.fit(
                _with_dropout(x[tr], int(feats_width(layout)), spec.dropout, opts.seed), y[tr], x[va], y[va], cfg
            )
            hm.layers = result.layers
            info[half] = {"n_in": int(x.shape[1]), "epochs": result.info["float"]["epochs"]}
        halves[half] = hm
    meta = {"spec": {"deltas_s": list(spec.deltas_s), "frame": spec.frame}, "training_subjects": used, "halves": info}
    return TemporalModel(config, spec, float(ds.frame_rate), halves, baseline, meta)
