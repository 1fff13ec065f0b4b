"""Preprocessing of the paper (section 2.4): pelvis-relative orientations and resampling."""

from __future__ import annotations

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core import resources
from sparsepose.core.body import SEGMENT_INDEX
from sparsepose.core.dataset import Dataset, Trial
from sparsepose.core.errors import SparseposeError

PELVIS = SEGMENT_INDEX["Pelvis"]


def relative_to_pelvis(quat: np.ndarray) -> np.ndarray:
    """Express every segment (or sensor) orientation in the pelvis frame: ``q_pelvis⁻¹ ⊗ q``.

    ``quat``: (..., 23, 4) with the pelvis at index 0. The pelvis itself becomes the identity.
    """
    quat = np.asarray(quat)
    return qt.relative(quat[..., PELVIS : PELVIS + 1, :], quat).astype(quat.dtype, copy=False)


def resample_times(frames: int, source_rate: float, target_rate: float) -> np.ndarray:
    """Source-frame positions (fractional indices) of the target samples of one trial."""
    if frames == 0:
        return np.zeros(0)
    duration = (frames - 1) / source_rate
    n = int(np.floor(duration * target_rate + 1e-9)) + 1
    return np.arange(n) * (source_rate / target_rate)


def resample_quat(quat: np.ndarray, source_rate: float, target_rate: float) -> np.ndarray:
    """Resample (F, ..., 4) orientations by slerp between neighbouring frames.

    An integer down-sampling factor (240 → 24 Hz) reduces to taking every n-th frame exactly.
    """
    t = resample_times(quat.shape[0], source_rate, target_rate)
    if len(t) == 0:
        return quat[:0].copy()
    i0 = np.minimum(np.floor(t + 1e-9).astype(int), quat.shape[0] - 1)
    i1 = np.minimum(i0 + 1, quat.shape[0] - 1)
    frac = np.clip(t - i0, 0.0, 1.0)
    exact = frac < 1e-9
    out = qt.slerp(quat[i0], quat[i1], frac.reshape((-1,) + (1,) * (quat.ndim - 2)))
    out = np.where(exact.reshape((-1,) + (1,) * (quat.ndim - 1)), quat[i0], out)
    return out.astype(np.float32)


def resample_linear(x: np.ndarray, source_rate: float, target_rate: float) -> np.ndarray:
    t = resample_times(x.shape[0], source_rate, target_rate)
    if len(t) == 0:
        return x[:0].copy()
    i0 = np.minimum(np.floor(t + 1e-9).astype(int), x.shape[0] - 1)
    i1 = np.minimum(i0 + 1, x.shape[0] - 1)
    frac = (t - i0).reshape((-1,) + (1,) * (x.ndim - 1))
    return ((1 - frac) * x[i0] + frac * x[i1]).astype(x.dtype)


def resampled_frames(ds: Dataset, target_rate: float) -> int:
    """Frames the resampled dataset will have: per trial ``floor((F - 1) / r_src · r_dst) + 1``."""
    total = 0.0
    for t in ds.trials:
        if t.frames:
            total += np.floor((t.frames - 1) / ds.frame_rate * target_rate + 1e-9) + 1
    return int(min(total, 2**62))


def resample(ds: Dataset, target_rate: float) -> Dataset:
    """Resample every trial of a dataset to ``target_rate`` (Hz).

    The output size is known in advance (:func:`resampled_frames`), so a rate that would need more
    memory than the limit (``--rate 1e7`` on a 120 Hz recording: 83 000 × the frames) is refused
    before anything is allocated.
    """
    if not np.isfinite(target_rate) or target_rate <= 0:
        raise SparseposeError(f"target rate must be a positive number of Hz, not {target_rate}")
    if abs(target_rate - ds.frame_rate) < 1e-9:
        return ds
    out = resampled_frames(ds, target_rate)
    resources.check_frames(
        out, f"resampling {ds.frames} frames from {ds.frame_rate:g} to {target_rate:g} Hz ({out} frames)"
    )
    quats, positions, trials, start = [], [], [], 0
    assert ds.position is not None
    for t in ds.trials:
        q = resample_quat(np.asarray(ds.quat[t.start : t.stop]), ds.frame_rate, target_rate)
        p = resample_linear(np.asarray(ds.position[t.start : t.stop]), ds.frame_rate, target_rate)
        quats.append(q)
        positions.append(p)
        trials.append(Trial(t.subject, t.name, t.activity, start, start + len(q), t.source))
        start += len(q)
    return Dataset(
        quat=np.concatenate(quats) if quats else ds.quat[:0],
        frame_rate=float(target_rate),
        subjects=list(ds.subjects),
        trials=trials,
        offsets=ds.offsets,
        ends=ds.ends,
        position=np.concatenate(positions) if positions else ds.position[:0],
        npose=ds.npose,
        meta={**ds.meta, "resampled_from_hz": ds.frame_rate},
    )


def downsample(ds: Dataset, factor: int = 10) -> Dataset:
    """The paper's ×10 decimation (240 → 24 Hz); any integer factor."""
    if factor < 1:
        raise SparseposeError(f"down-sampling factor must be >= 1, not {factor}")
    return resample(ds, ds.frame_rate / factor)
