"""What the view can show from files: one recorded trial (the truth) and host models run on it.

A :class:`Track` is a named (N, 23, 4) pelvis-relative pose sequence with its joint positions.
The truth is ``q_pelvis⁻¹ ⊗ q_i`` of the recording (what the learners estimate); a model file
gives two estimates, :meth:`PoseModel.predict` (float) and :meth:`PoseModel.predict_fake_quant`
(the integer scheme emulated in float), both computed once for the whole trial at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import skeleton

#: Track colours (RGB): truth grey, float model blue, fake-quantised model purple, device orange.
COLOURS = {"truth": (110, 110, 110), "float": (31, 95, 191), "fake-quant": (140, 70, 190), "device": (230, 115, 20)}


@dataclass
class Recording:
    """One trial of a dataset: world orientations, subject geometry and frame rate."""

    path: str
    trial: int
    name: str
    world: np.ndarray  # (N, 23, 4) float64 world orientations
    offsets: np.ndarray  # (23, 3) the subject's segment offsets
    ends: np.ndarray  # (23, 3) the subject's leaf end vectors
    rate_hz: float

    @property
    def frames(self) -> int:
        return len(self.world)

    def truth(self) -> np.ndarray:
        from sparsepose.core.quaternion import relative

        return relative(self.world[:, :1], self.world)


@dataclass
class Track:
    """A named pose sequence and its positions; ``errors_cm`` (N, N_POINTS) against the truth."""

    name: str
    poses: np.ndarray  # (N, 23, 4) pelvis-relative
    pos: np.ndarray  # (N, N_POINTS, 3)
    errors_cm: np.ndarray | None = None

    @property
    def colour(self) -> tuple[int, int, int]:
        return COLOURS[self.name]


def load_recording(path: str | Path, trial: int, max_frames: int | None = None) -> Recording:
    """Trial ``trial`` of the dataset at ``path`` (a clear error for a bad file or trial index)."""
    from sparsepose.core.dataset import load

    return recording_of(load(path), path, trial, max_frames)


def recording_of(ds, path: str | Path, trial: int, max_frames: int | None = None) -> Recording:
    """Trial ``trial`` (its first ``max_frames`` frames) of the loaded dataset ``ds`` read from ``path``."""
    if not ds.trials:
        raise SparseposeError(f"{path} has no trials")
    if not 0 <= trial < len(ds.trials):
        raise SparseposeError(f"--trial {trial}: {path} has trials 0..{len(ds.trials) - 1}")
    tr = ds.trials[trial]
    stop = tr.stop if max_frames is None else min(tr.stop, tr.start + max_frames)
    if stop - tr.start < 1:
        raise SparseposeError(f"trial {trial} of {path} has no frames")
    return Recording(
        str(path),
        trial,
        tr.name,
        np.asarray(ds.quat[tr.start : stop], dtype=np.float64),
        np.asarray(ds.offsets[tr.subject], dtype=np.float64),
        np.asarray(ds.ends[tr.subject], dtype=np.float64),
        float(ds.frame_rate),
    )


def make_track(name: str, poses: np.ndarray, rec: Recording, truth_pos: np.ndarray | None) -> Track:
    pos = skeleton.positions(poses, rec.offsets, rec.ends)
    err = None if truth_pos is None else skeleton.joint_errors_cm(pos, truth_pos)
    return Track(name, np.asarray(poses, dtype=np.float64), pos, err)


def recording_tracks(rec: Recording, model=None, fake_quant: bool = True) -> list[Track]:
    """The truth, then (with a model) its float and, unless disabled, fake-quantised estimates."""
    truth = make_track("truth", rec.truth(), rec, None)
    tracks = [truth]
    if model is not None:
        tracks.append(make_track("float", model.predict(rec.world), rec, truth.pos))
        if fake_quant:
            tracks.append(make_track("fake-quant", model.predict_fake_quant(rec.world), rec, truth.pos))
    return tracks
