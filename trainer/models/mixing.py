"""Other movement databases mixed into a learner's training frames (never into its test data).

CMU, Bandai-Namco and the synthetic default data all map to the same 23-segment body model, so the
frames of one can train a learner for another: more people and more kinds of movement than one
recording holds. Each mixed database contributes whole trials, in a seeded random order, up to
``max_frames`` frames (:func:`thin_trials`), so that a large one does not swamp the recording the
learner is for. The mixed frames train the learner only: they are never validation frames (early
stopping stays on the recording's own subjects) and the stored mean-pose baseline stays the
recording's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

from ..data import synth
from ..data.preprocess import downsample

#: Frames each mixed database contributes at most (the recipe's default).
MIX_MAX_FRAMES = 8_000
SYNTHETIC_SUBJECTS = 6


def thin_trials(ds: Dataset, max_frames: int, seed: int = 0) -> Dataset:
    """Whole trials of ``ds`` in a seeded random order until ``max_frames`` are reached."""
    keep, n = [], 0
    for i in np.random.default_rng(seed).permutation(len(ds.trials)):
        if n >= max_frames:
            break
        keep.append(int(i))
        n += ds.trials[i].frames
    return ds.select_trials(sorted(keep))


def at_rate(ds: Dataset, rate: float, name: str) -> Dataset:
    """``ds`` at ``rate`` Hz: as it is, or down-sampled by the integer factor that gets it there."""
    if abs(ds.frame_rate - rate) < 1e-6:
        return ds
    factor = ds.frame_rate / rate
    if factor < 1 or abs(factor - round(factor)) > 1e-6:
        raise SparseposeError(
            f"{name} is at {ds.frame_rate:g} Hz, which an integer down-sampling does not bring "
            f"to the training data's {rate:g} Hz; import it with --rate {rate:g}"
        )
    return downsample(ds, int(round(factor)))


@lru_cache(maxsize=4)
def synthetic(minutes: float, rate: float, seed: int) -> Dataset:
    """The synthetic default data (``SYNTHETIC_SUBJECTS`` subjects × ``minutes``) at ``rate`` Hz."""
    return synth.generate(subjects=SYNTHETIC_SUBJECTS, minutes=minutes, rate=rate, seed=seed)


def mixed_frames(mix: Sequence[Dataset], names: Sequence[str], rate: float, max_frames: int, seed: int) -> np.ndarray:
    """(M, 23, 4) world orientations of all mixed databases (M = 0 when there are none)."""
    parts = [thin_trials(at_rate(d, rate, n), max_frames, seed).quat for d, n in zip(mix, names, strict=True)]
    if not parts:
        return np.zeros((0, 23, 4))
    return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])


def synthetic_minutes_for(max_frames: int, rate: float) -> float:
    """Minutes per synthetic subject that give about ``max_frames`` frames in all."""
    return math.ceil(10 * max_frames / (SYNTHETIC_SUBJECTS * 60 * rate)) / 10
