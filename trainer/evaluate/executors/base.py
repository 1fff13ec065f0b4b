"""The executor interface shared by every backend, and the per-worker setup.

Each backend retries a failed task (``retries`` more times, on another worker where it has several)
before it reports the error; the caller names the tasks that still failed.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

#: Environment variable: torch threads of every task process (default 1, see :func:`worker_setup`).
TORCH_THREADS_ENV = "SPARSEPOSE_TORCH_THREADS"
#: How many more times a failed task is run before its error is reported.
RETRIES = 1


@dataclass
class Done:
    """One finished task: its key, and its result or (after the retries) its error."""

    key: str
    result: object = None
    error: BaseException | None = None


class Executor(Protocol):
    """Submit tasks, collect results as they complete, cancel the rest."""

    spec: str
    workers: int

    def submit(self, key: str, fn: Callable[..., object], *args: object) -> None: ...

    def results(self) -> Iterator[Done]:
        """Every task submitted since the last call, in completion order, each exactly once."""
        ...

    def cancel(self) -> None: ...

    def close(self) -> None: ...


def torch_threads() -> int:
    """Torch threads per task process: ``$SPARSEPOSE_TORCH_THREADS`` or 1."""
    raw = os.environ.get(TORCH_THREADS_ENV, "1")
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        from sparsepose.core.errors import SparseposeError

        raise SparseposeError(f"{TORCH_THREADS_ENV} must be a positive integer, not {raw!r}")
    return n


_SET_UP = False


def worker_setup() -> None:
    """Pin torch to :func:`torch_threads` threads in this process (once).

    Every executor runs tasks with the same thread count (one by default), so a parallel run computes
    exactly what a sequential one does, and N worker processes on N cores never oversubscribe them
    (torch's default is one thread per core in *each* process). It is called at the start of every
    task, so a Dask worker needs no plugin.
    """
    global _SET_UP
    if _SET_UP:
        return
    import torch

    n = torch_threads()
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    _SET_UP = True
