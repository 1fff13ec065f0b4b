"""Training the two learners for an evaluation fold (a thin layer over ``trainer.models.train``).

Experiments split by *trials* (Table 3 keeps some trials of a subject out), so a fold's training data
is the dataset restricted to its training trials; ``max_train_frames`` thins it with an even frame
stride so that a run stays within minutes on 2 cores.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

from sparsepose.core.body import SensorConfiguration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.model import PoseModel

from ..models.train import TrainOptions, train
from .baseline import MeanPoseModel


@dataclass(frozen=True)
class LearnSettings:
    epochs: int = 1000  # MLP max epochs (early stopping after ``patience``)
    patience: int = 6
    qat: bool = True
    qat_epochs: int = 100
    hidden: tuple[int, ...] = (250, 100)
    k: int = 500
    max_train_frames: int | None = 20_000
    max_seconds: float | None = None  # per half, MLP
    pelvis_inclination: bool = False
    augment_heading_deg: float = 0.0
    prototypes: int | None = None
    seed: int = 0

    def with_(self, **changes: object) -> LearnSettings:
        return replace(self, **changes)  # type: ignore[arg-type]


@dataclass
class Trained:
    model: PoseModel
    seconds: float  # wall clock
    cpu_seconds: float | None = None  # CPU time of this process (unaffected by other jobs' load)


def training_data(ds: Dataset, trials: list[int]) -> Dataset:
    if not trials:
        raise SparseposeError("no training trials in this fold")
    return ds.select_trials(sorted(trials))


def stride_for(frames: int, max_frames: int | None) -> int:
    if max_frames is None or frames <= max_frames:
        return 1
    return int(math.ceil(frames / max_frames))


def train_kind(train_ds: Dataset, kind: str, config: SensorConfiguration, s: LearnSettings) -> Trained:
    """Train one learner on all frames of ``train_ds`` (thinned to ``max_train_frames``)."""
    opts = TrainOptions(
        kind=kind,
        pelvis_inclination=s.pelvis_inclination,
        hidden=tuple(s.hidden),
        max_epochs=s.epochs,
        patience=s.patience,
        qat=s.qat,
        qat_epochs=min(s.qat_epochs, s.epochs),
        max_seconds=s.max_seconds,
        augment_heading_deg=s.augment_heading_deg,
        k=s.k,
        prototypes=s.prototypes,
        seed=s.seed,
        frame_stride=stride_for(train_ds.frames, s.max_train_frames),
    )
    t0, c0 = time.perf_counter(), time.process_time()
    model = train(train_ds, config, opts)
    return Trained(model, time.perf_counter() - t0, time.process_time() - c0)


def train_baseline(train_ds: Dataset, config: SensorConfiguration) -> MeanPoseModel:
    return MeanPoseModel.fit(train_ds.quat, config)
