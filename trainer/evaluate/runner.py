"""Run a predictor on some trials of a dataset and measure it against the truth.

A predictor is anything with ``predict(world) -> (N, 23, 4)`` pelvis-relative orientations and a
``config`` (a :class:`PoseModel` or the :class:`MeanPoseModel` baseline). Only the sensed segments'
world orientations are handed to it, so test-time sensor noise touches exactly what a real rig
would measure; the truth is always the clean recording.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sparsepose.core.body import SEGMENT_INDEX, SensorConfiguration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.motion import past_rows

from ..data.preprocess import relative_to_pelvis
from ..data.sensors import NoiseModel, apply_noise
from . import metrics
from .smoothing import smooth_sequence

PREDICT_CHUNK = 4096


class Predictor(Protocol):
    config: SensorConfiguration

    def predict(self, world: np.ndarray) -> np.ndarray: ...


@dataclass
class TestData:
    """The frames of some trials, gathered contiguously, with per-frame subject offsets."""

    world: np.ndarray  # (N, 23, 4) float64
    offsets: np.ndarray  # (N, 23, 3)
    ends: np.ndarray  # (N, 23, 3)
    segments: list[tuple[int, int]]  # one range per trial
    trials: list[int]
    frame_rate: float

    @property
    def frames(self) -> int:
        return int(self.world.shape[0])


def gather(ds: Dataset, trials: list[int], max_frames: int | None = None) -> TestData:
    """Frames of the given trials (each trial strided evenly when ``max_frames`` caps the total)."""
    if not trials:
        raise SparseposeError("no test trials selected")
    total = sum(ds.trials[i].frames for i in trials)
    if total == 0:
        raise SparseposeError("the selected test trials have no frames")
    keep_trials = list(trials)
    if max_frames is not None and total > max_frames:
        # Keep whole trials (jitter needs contiguous frames): take trials in a spread order until full.
        order = np.random.default_rng(0).permutation(len(trials))
        keep_trials, n = [], 0
        for j in order:
            t = ds.trials[trials[j]]
            if n and n + t.frames > max_frames:
                continue
            keep_trials.append(trials[j])
            n += t.frames
        keep_trials.sort()
    worlds, offs, ends, segs, start = [], [], [], [], 0
    for i in keep_trials:
        t = ds.trials[i]
        if max_frames is not None and t.frames > max_frames:
            stop = t.start + max_frames
        else:
            stop = t.stop
        q = np.asarray(ds.quat[t.start : stop], dtype=np.float64)
        worlds.append(q)
        offs.append(np.broadcast_to(ds.offsets[t.subject], (len(q), 23, 3)))
        ends.append(np.broadcast_to(ds.ends[t.subject], (len(q), 23, 3)))
        segs.append((start, start + len(q)))
        start += len(q)
    return TestData(np.concatenate(worlds), np.concatenate(offs), np.concatenate(ends), segs, keep_trials,
                    float(ds.frame_rate))  # fmt: skip


def sensed_inputs(
    data: TestData, config: SensorConfiguration, noise: NoiseModel | None = None, seed: int = 0
) -> np.ndarray:
    """World orientations of the sensed segments (N, len(config.segments), 4), optionally noisy."""
    x = data.world[:, list(config.indices)]
    if noise is not None and not noise.is_zero:
        x = apply_noise(x, noise, np.random.default_rng(seed))
    return x


def predict_all(
    model: Predictor,
    inputs: np.ndarray,
    chunk: int = PREDICT_CHUNK,
    fake_quant: bool = False,
    past: np.ndarray | None = None,
) -> np.ndarray:
    """Predictions for all frames, chunked to bound memory (NNS distance blocks); ``past``: the
    inputs Δ earlier, for a model with motion features (:func:`past_inputs`)."""
    # Callable[..., ...]: a model that gets ``past`` (and fake_quant) is a PoseModel, whose predict takes
    # (world, past); the Predictor protocol only promises predict(world).
    fn: Callable[..., np.ndarray] = model.predict_fake_quant if fake_quant else model.predict  # type: ignore[attr-defined]
    if past is None:
        parts = [np.asarray(fn(inputs[a : a + chunk]), dtype=np.float64) for a in range(0, len(inputs), chunk)]
    else:
        parts = [
            np.asarray(fn(inputs[a : a + chunk], past[a : a + chunk]), dtype=np.float64)
            for a in range(0, len(inputs), chunk)
        ]
    return np.concatenate(parts)


def past_inputs(model: Predictor, inputs: np.ndarray, data: TestData) -> np.ndarray | None:
    """The sensed inputs Δ before each frame, per trial in time order (its first frame before Δ
    frames), for a model with motion features (``PoseModel.motion``); None for any other predictor."""
    motion = getattr(model, "motion", None)
    if motion is None:
        return None
    return inputs[past_rows(data.segments, len(inputs), motion.frames(data.frame_rate))]


def estimated_columns(config: SensorConfiguration) -> list[int]:
    sensed = set(config.indices)
    return [i for i in range(len(SEGMENT_INDEX)) if i not in sensed and i != SEGMENT_INDEX["Pelvis"]]


def evaluate(
    model: Predictor,
    data: TestData,
    noise: NoiseModel | None = None,
    seed: int = 0,
    smooth: dict | None = None,
    fake_quant: bool = False,
) -> tuple[metrics.PoseErrors, np.ndarray]:
    """Errors of ``model`` on ``data`` and its (N, 23, 4) estimates.

    ``smooth``: parameters of the causal output smoother (applied to the estimated segments only,
    restarting at every trial), or None for the paper's snapshot estimate.
    """
    inputs = sensed_inputs(data, model.config, noise, seed)
    est = predict_all(model, inputs, fake_quant=fake_quant, past=past_inputs(model, inputs, data))
    if smooth is not None:
        est = smooth_sequence(est, data.frame_rate, data.segments, estimated_columns(model.config), **smooth)
    truth = relative_to_pelvis(data.world)
    err = metrics.compare(est, truth, data.offsets, data.ends, data.frame_rate, data.segments)
    return err, est


def report_block(err: metrics.PoseErrors, baseline: metrics.PoseErrors | None) -> dict:
    """The common results block: the summary plus the mean-pose baseline's two errors."""
    out = err.summary()
    if baseline is not None:
        out["baseline"] = {
            "kind": "mean-pose",
            "joint_position_error_cm": baseline.position_summary(),
            "joint_angle_error_deg": baseline.angle_summary(),
            "jitter": baseline.jitter_summary(),
        }
    return out
