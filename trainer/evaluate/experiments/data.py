"""The dataset an experiment runs on, loaded the same way by the command and by every worker.

:func:`load` reads the ``.spd`` file (memory-mapped) and down-samples it by an integer factor to at
most ``max_rate`` Hz. A :class:`DataRef` names that result (path, rate cap, file size and mtime), so a
worker loads the training data once from the shared path instead of receiving it with every task.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError


def load(path: str, max_rate: float | None = None) -> Dataset:
    """The dataset at ``path`` down-sampled by ``ceil(rate / max_rate)`` (no change when that is 1)."""
    from sparsepose.core import dataset

    from ...data.preprocess import downsample

    ds = dataset.load(path)
    if max_rate is not None:
        if not max_rate > 0:
            raise SparseposeError(f"--max-rate must be positive, not {max_rate}")
        factor = int(math.ceil(ds.frame_rate / max_rate - 1e-9))
        if factor > 1:
            ds = downsample(ds, factor)
    return ds


@dataclass(frozen=True)
class DataRef:
    """Which dataset the tasks use: a file path and rate cap, or (``path=None``) this process's own."""

    path: str | None
    max_rate: float | None = None
    stamp: tuple[int, int] | None = None  # (size, mtime_ns) when the run started

    @classmethod
    def of_file(cls, path: str, max_rate: float | None) -> DataRef:
        st = os.stat(path)
        return cls(os.path.abspath(path), max_rate, (st.st_size, st.st_mtime_ns))

    def load(self) -> Dataset:
        if self.path is None:
            raise SparseposeError("this run's dataset lives in the command's process only; run worker "
                                  "processes with a dataset file (--data)")  # fmt: skip
        try:
            st = os.stat(self.path)
        except OSError:
            raise SparseposeError(f"{self.path}: the dataset is not visible on this worker (workers need the "
                                  f"same path, e.g. a shared file system)") from None  # fmt: skip
        if self.stamp is not None and (st.st_size, st.st_mtime_ns) != self.stamp:
            raise SparseposeError(f"{self.path} changed since the experiment started")
        return load(self.path, self.max_rate)
