"""The mean-pose predictor: every estimated segment gets its training-mean pelvis-relative orientation.

Sensed segments pass through pelvis-relative (as in the learners), the pelvis is the identity. It is
the floor both learners must beat: it knows the typical pose but nothing about the current one
beyond the sensed segments themselves.

The honest baseline of a trained model is the mean pose of *its own* training data, stored in the
model file (:class:`sparsepose.core.model.MeanPose`, format version 2): :func:`for_model`. A baseline
fitted on the evaluation data instead can only use the frames of subjects not under test — or, when
there are none, the test frames themselves, and then it has seen the answers and looks better than
it is. That is the fall-back for model files from before version 2, with a warning.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import NUM_SEGMENTS, SEGMENT_INDEX, SensorConfiguration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import mean_pose
from sparsepose.core.model import PoseModel

from ..data.preprocess import relative_to_pelvis


@dataclass
class MeanPoseModel:
    config: SensorConfiguration
    mean_rel: np.ndarray  # (23, 4) training mean pelvis-relative pose, pelvis = identity
    kind: str = "mean-pose"

    @classmethod
    def fit(cls, world: np.ndarray, config: SensorConfiguration, max_frames: int = 200_000) -> MeanPoseModel:
        """Mean pelvis-relative pose of (N, 23, 4) training orientations (strided to ``max_frames``)."""
        world = np.asarray(world)
        if world.ndim != 3 or world.shape[1:] != (NUM_SEGMENTS, 4) or world.shape[0] == 0:
            raise SparseposeError(f"mean-pose baseline needs (frames>0, 23, 4) training data, got {world.shape}")
        step = max(1, world.shape[0] // max_frames)
        rel = relative_to_pelvis(np.asarray(world[::step], dtype=np.float64))
        mean = mean_pose(rel)
        mean[0] = qt.IDENTITY
        return cls(config, mean)

    def predict(self, world: np.ndarray) -> np.ndarray:
        """(N, 23, 4) world orientations, or (N, len(config.segments), 4) in config order → (N, 23, 4)."""
        world = np.asarray(world, dtype=np.float64)
        idx = list(self.config.indices)
        if world.ndim != 3 or world.shape[-1] != 4:
            raise SparseposeError(f"expected (frames, segments, 4) orientations, got {world.shape}")
        if world.shape[1] == NUM_SEGMENTS:
            sensed = world[:, idx]
        elif world.shape[1] == len(idx):
            sensed = world
        else:
            raise SparseposeError(
                f"expected 23 or {len(idx)} segment orientations (configuration {self.config.name}), "
                f"got {world.shape[1]}"
            )
        out = np.broadcast_to(self.mean_rel, (world.shape[0], NUM_SEGMENTS, 4)).copy()
        pelvis = sensed[:, idx.index(SEGMENT_INDEX["Pelvis"]) : idx.index(SEGMENT_INDEX["Pelvis"]) + 1]
        out[:, idx] = qt.canonical(qt.relative(pelvis, sensed))
        return out

    def storage_bytes(self) -> int:
        return int(self.mean_rel.astype(np.float32).nbytes)


@dataclass
class Baseline:
    """The mean-pose predictor an evaluation uses, and where it came from."""

    model: MeanPoseModel
    source: str | list[str]  # "model" (the model file's own training mean), or the subjects fitted on
    fitted_on: list[str]  # the subjects whose frames it averages
    warnings: list[str] = field(default_factory=list)


def for_model(model: PoseModel, ds: Dataset, test_trials: list[int], model_name: str = "the model") -> Baseline:
    """The model's stored training mean pose; for an old model file without one, the mean of the
    trials of ``ds`` not under test (or of the test trials, when those are all), with a warning."""
    if model.baseline is not None:
        mean = np.asarray(model.baseline.rel, dtype=np.float64)
        return Baseline(MeanPoseModel(model.config, mean), "model", list(model.baseline.fitted_on))
    test = set(test_trials)
    train = [i for i in range(len(ds.trials)) if i not in test]
    subjects = sorted({ds.subjects[ds.trials[i].subject] for i in (train or sorted(test))})
    warning = (
        f"warning: {model_name} stores no mean pose of its training data (a model file from before "
        f"format version 2); the mean-pose baseline is fitted on {', '.join(subjects)} of the evaluation data"
    )
    if not train:
        warning += ", the test subjects themselves, so it has seen the answers and looks better than it is"
    warning += "; retrain the model for the honest baseline"
    fitted = MeanPoseModel.fit(ds.select_trials(train or sorted(test)).quat, model.config)
    return Baseline(fitted, subjects, subjects, [warning])
