"""Training samples for one body half from a movement database.

The sensed segments are read as perfectly calibrated sensors (the world segment orientations of the
dataset); an optional :class:`~sparsepose.trainer.data.sensors.NoiseModel` perturbs those sensor
readings (never the targets) through ``data.sensors.apply_noise``. Targets are the half's output
segments relative to the pelvis.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from sparsepose.core.body import SEGMENT_INDEX
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import HalfLayout, output_quaternions

from ..data.sensors import NoiseModel, apply_noise


@dataclass
class HalfSamples:
    layout: HalfLayout
    inputs: np.ndarray  # (N, len(layout.inputs), 4) world orientations of the half's sensors, pelvis first
    outputs: np.ndarray  # (N, n_out, 4) pelvis-relative output orientations
    subject: np.ndarray  # (N,) subject index per sample
    frames: np.ndarray  # (N,) dataset frame index per sample

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    def subset(self, rows: np.ndarray) -> HalfSamples:
        return HalfSamples(self.layout, self.inputs[rows], self.outputs[rows], self.subject[rows], self.frames[rows])

    def noisy_inputs(self, noise: NoiseModel | None, rng: np.random.Generator) -> np.ndarray:
        """The sensor inputs with fresh noise drawn from ``noise`` (unchanged when it is None/zero)."""
        if noise is None or noise.is_zero:
            return self.inputs
        return apply_noise(self.inputs.astype(np.float64), noise, rng)


def select_frames(
    ds: Dataset, exclude_subjects: Iterable[str] = (), subjects: Iterable[str] | None = None, stride: int = 1
) -> np.ndarray:
    """Frame indices of the dataset's trials, without the excluded subjects (names must exist)."""
    if stride < 1:
        raise SparseposeError(f"frame stride must be at least 1, not {stride}")
    excl = {ds.subject_index(s) for s in exclude_subjects}
    keep = None if subjects is None else {ds.subject_index(s) for s in subjects}
    fs = ds.frame_subject()
    mask = fs >= 0
    if excl:
        mask &= ~np.isin(fs, sorted(excl))
    if keep is not None:
        mask &= np.isin(fs, sorted(keep))
    idx = np.flatnonzero(mask)[::stride]
    if idx.size == 0:
        raise SparseposeError(
            "no training frames left after excluding subjects "
            f"{', '.join(exclude_subjects) or '(none)'}; subjects are {', '.join(ds.subjects)}"
        )
    return idx


def half_samples(
    ds: Dataset,
    layout: HalfLayout,
    frames: np.ndarray | None = None,
    noise: NoiseModel | None = None,
    rng: np.random.Generator | None = None,
) -> HalfSamples:
    """Samples of one half at the given frame indices (all trial frames by default)."""
    if frames is None:
        frames = select_frames(ds)
    frames = np.asarray(frames, dtype=np.int64)
    world = np.asarray(ds.quat[frames], dtype=np.float64)
    samples = samples_from_world(layout, world, ds.frame_subject()[frames], frames)
    if noise is not None and not noise.is_zero:
        samples.inputs = samples.noisy_inputs(noise, rng if rng is not None else np.random.default_rng(0))
    return samples


def samples_from_world(layout: HalfLayout, world: np.ndarray, subject: np.ndarray, frames: np.ndarray) -> HalfSamples:
    """Samples of one half from (N, 23, 4) world orientations (e.g. augmented frames, see
    :mod:`.augment`) with their subject and source frame index per row."""
    world = np.asarray(world, dtype=np.float64)
    inputs = world[:, [SEGMENT_INDEX[s] for s in layout.inputs]]
    return HalfSamples(
        layout, inputs, output_quaternions(layout, world), np.asarray(subject), np.asarray(frames, dtype=np.int64)
    )


def validation_split(subject: np.ndarray, seed: int, fraction: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Rows for training and validation: subject-wise (about ``fraction`` of the subjects, at least one)
    when there are two or more subjects, else a random 10 % of the rows. Rows with a negative subject
    (frames mixed in from other databases, see :mod:`.mixing`) are always training rows."""
    rng = np.random.default_rng(seed)
    subject = np.asarray(subject)
    own = np.flatnonzero(subject >= 0)
    subs = np.unique(subject[own])
    if len(subs) >= 2:
        n_val = max(1, int(round(fraction * len(subs))))
        val_subs = rng.choice(subs, size=n_val, replace=False)
        val = np.isin(subject, val_subs)
    else:
        val = np.zeros(len(subject), dtype=bool)
        val[rng.choice(own, size=max(1, len(own) // 10), replace=False)] = True
    return np.flatnonzero(~val), np.flatnonzero(val)
