"""The units of work of an experiment, as pure descriptions, and the functions that run them.

A :class:`ModelTask` trains (or loads from the model cache) one learner on one fold's training data;
a :class:`TestTask` evaluates one learner (or the mean-pose baseline) on one fold under one condition
(test noise, output smoother, learner variant). Both are frozen dataclasses of plain values, so they
pickle to any worker, and equal descriptions are the same task. :func:`run_model` and
:func:`run_test` run in a worker: the dataset comes from the :class:`.data.DataRef` (loaded once per
worker process, :mod:`.workstate`), the model goes through a folder every worker sees (``--cache``,
or a hand-off folder in the output folder) and only its cache key comes back.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

from sparsepose.core.body import SensorConfiguration
from sparsepose.core.errors import SparseposeError

from ...data.sensors import NoiseModel
from .. import splits
from ..learners import LearnSettings, train_baseline, train_kind
from ..metrics import PoseErrors
from ..runner import evaluate
from . import workstate
from .data import DataRef


@dataclass(frozen=True)
class Context:
    """What every task of one run shares: the dataset, the model folder, whether that is the user's cache."""

    data: DataRef
    store: str
    user_cache: bool


@dataclass(frozen=True)
class ModelTask:
    """Train ``kind`` with ``learn`` on the training trials of fold ``fold`` (its name: for messages)."""

    fold: str
    train: tuple[int, ...]
    kind: str
    config: SensorConfiguration
    learn: LearnSettings

    @property
    def key(self) -> str:
        return f"train {self.kind} ({self.config.name}) {self.fold} {_digest(self)}"


@dataclass(frozen=True)
class TestTask:
    """Evaluate ``kind`` (a learner, or ``"baseline"``) on fold ``fold`` under one test condition."""

    fold: str
    train: tuple[int, ...]
    test: tuple[int, ...]
    kind: str
    config: SensorConfiguration
    max_test_frames: int | None
    seed: int = 0
    learn: LearnSettings | None = None
    noise: NoiseModel | None = None
    smooth: tuple[tuple[str, float], ...] | None = None

    @property
    def model(self) -> ModelTask | None:
        if self.kind == "baseline":
            return None
        assert self.learn is not None
        return ModelTask(self.fold, self.train, self.kind, self.config, self.learn)

    @property
    def key(self) -> str:
        return f"test {self.kind} ({self.config.name}) {self.fold} {_digest(self)}"


def _digest(task: object) -> str:
    return hashlib.sha256(repr(task).encode()).hexdigest()[:12]


@dataclass(frozen=True)
class ModelDone:
    """A finished :class:`ModelTask`: the model's key in the folder, and whether it was already cached."""

    key: str
    loaded_from_cache: bool


def fold_of(fold: splits.Fold) -> tuple[str, tuple[int, ...], tuple[int, ...]]:
    return fold.name, tuple(fold.train), tuple(fold.test)


def _run_is_live(ctx: Context) -> None:
    """A hand-off folder that is gone means the run ended (Ctrl-C): a task still running on a cluster
    worker must not create it again (``ModelCache`` and the atomic write would) inside the output folder."""
    if not ctx.user_cache and not os.path.isdir(ctx.store):
        raise SparseposeError(f"{ctx.store} is gone: the run of this task was cancelled or has ended")


def run_model(ctx: Context, task: ModelTask) -> ModelDone:
    """Train the model of ``task`` unless the user's cache has it; store it in the shared folder."""
    from ..executors.base import worker_setup

    worker_setup()
    _run_is_live(ctx)
    train_ds = workstate.train_ds(ctx.data, task.train)
    cache = workstate.cache(ctx.store)
    key = cache.key(train_ds, task.kind, task.config, task.learn)
    if ctx.user_cache and cache.load(key) is not None:
        return ModelDone(key, True)
    model = train_kind(train_ds, task.kind, task.config, task.learn).model
    _run_is_live(ctx)
    cache.store(key, model)
    return ModelDone(key, False)


def run_test(ctx: Context, task: TestTask, model_key: str | None) -> PoseErrors:
    """The errors of ``task``'s model (``model_key`` in the shared folder) or of the mean-pose baseline."""
    from ..executors.base import worker_setup

    worker_setup()
    _run_is_live(ctx)
    data = workstate.test_data(ctx.data, task.test, task.max_test_frames)
    if task.kind == "baseline":
        return evaluate(train_baseline(workstate.train_ds(ctx.data, task.train), task.config), data)[0]
    assert model_key is not None
    model = workstate.model(ctx.store, model_key)
    if model is None:
        raise SparseposeError(f"model {model_key} is not in {ctx.store}: every worker must see the model "
                              f"folder (pass --cache with a shared folder)")  # fmt: skip
    smooth = dict(task.smooth) if task.smooth is not None else None
    return evaluate(model, data, noise=task.noise, seed=task.seed, smooth=smooth)[0]
