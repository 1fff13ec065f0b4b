"""What a worker process keeps between tasks: the dataset, one fold's training data, test data, models.

The dataset is loaded once per process per :class:`.data.DataRef` (memory-mapped, then down-sampled);
the command's own process registers the dataset it already has (:func:`register`), so ``--executor
local`` never reads it twice. Training data, test frames and models are kept for the last few
folds only (bounded memory). A lock makes it safe for a Dask worker with several threads.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import TypeVar

from sparsepose.core.dataset import Dataset

from ..cache import ModelCache
from ..learners import training_data
from ..runner import TestData, gather
from .data import DataRef

KEEP = 4  # folds (training data, test data) and models kept per process

_lock = threading.RLock()
_datasets: dict[DataRef, Dataset] = {}
_caches: dict[str, ModelCache] = {}
_lru: OrderedDict[tuple, object] = OrderedDict()

T = TypeVar("T")


def register(ref: DataRef, ds: Dataset) -> None:
    """This process already holds the dataset of ``ref`` (the command's own process)."""
    with _lock:
        _datasets[ref] = ds


def forget(ref: DataRef) -> None:
    with _lock:
        _datasets.pop(ref, None)
        for k in [k for k in _lru if k[1] == ref]:
            del _lru[k]


def dataset(ref: DataRef) -> Dataset:
    with _lock:
        if ref not in _datasets:
            _datasets.clear()  # one run's dataset at a time
            _lru.clear()
            _datasets[ref] = ref.load()
        return _datasets[ref]


def _kept(key: tuple, make: Callable[[], T]) -> T:
    with _lock:
        if key in _lru:
            _lru.move_to_end(key)
            return _lru[key]  # type: ignore[return-value]
        value = make()
        _lru[key] = value
        while len([k for k in _lru if k[0] == key[0]]) > KEEP:
            del _lru[next(k for k in _lru if k[0] == key[0])]
        return value


def train_ds(ref: DataRef, trials: tuple[int, ...]) -> Dataset:
    return _kept(("train", ref, trials), lambda: training_data(dataset(ref), list(trials)))


def test_data(ref: DataRef, trials: tuple[int, ...], max_frames: int | None) -> TestData:
    return _kept(("test", ref, trials, max_frames), lambda: gather(dataset(ref), list(trials), max_frames))


def cache(folder: str) -> ModelCache:
    with _lock:
        if folder not in _caches:
            _caches[folder] = ModelCache(folder)
        return _caches[folder]


def model(folder: str, key: str):  # noqa: ANN201 -> PoseModel | None
    found = _kept(("model", None, folder, key), lambda: cache(folder).load(key))
    if found is None:
        with _lock:
            _lru.pop(("model", None, folder, key), None)  # not there yet: look again next time
    return found
