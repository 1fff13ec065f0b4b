"""The executor interface shared by every backend, and the per-worker setup.

Each backend retries a failed task (``retries`` more times, on another worker where it has several)
before it reports the error; the caller names the tasks that still failed.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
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


@dataclass(frozen=True)
class Timed:
    """What :func:`timed` sends back: the task's result, where it ran, when, and how long (wall clock
    and its process's CPU time, seconds)."""

    result: object
    worker: str
    start: float
    seconds: float
    cpu_seconds: float = 0.0


def timed(fn: Callable[..., object], *args: object) -> Timed:
    """Run ``fn(*args)`` and time it where it runs (every executor submits tasks through this).

    The time of a task is what it computes, including what it loads into its process for the first
    time (the dataset, a fold's data, a model); what lies outside it (starting workers, imports,
    sending arguments and results, waiting for the scheduler) is the executor's overhead, see
    :class:`TaskStats`.
    """
    t0, c0 = time.time(), time.process_time()
    result = fn(*args)
    return Timed(result, f"{socket.gethostname()}:{os.getpid()}", t0, time.time() - t0, time.process_time() - c0)


@dataclass
class TaskStats:
    """Where a run's wall-clock time went: inside tasks, or in the executor (the ``timing`` of results.json).

    busy = Σ task seconds / (workers × wall seconds): 1 means the workers computed all the time; the
    rest is start-up, transfers, scheduling and idle workers (too few tasks left to keep all busy).
    task CPU seconds: the same tasks' CPU time (one torch thread: one core's work), which other jobs
    on a shared machine do not inflate, unlike the wall-clock task seconds.
    start-up = the latest of the workers' first task starts after the executor was made (seconds; the
    workers' clocks, so on one host only).
    """

    created: float = field(default_factory=time.time)
    tasks: int = 0
    task_seconds: float = 0.0
    task_cpu_seconds: float = 0.0
    first_start: dict[str, float] = field(default_factory=dict)

    def add(self, t: Timed) -> object:
        """Count ``t``; its result."""
        self.tasks += 1
        self.task_seconds += t.seconds
        self.task_cpu_seconds += t.cpu_seconds
        self.first_start[t.worker] = min(self.first_start.get(t.worker, t.start), t.start)
        return t.result

    def summary(self, wall: float, workers: int) -> dict[str, float | int]:
        starts = [s - self.created for s in self.first_start.values()]
        return {"task_seconds": round(self.task_seconds, 3), "task_cpu_seconds": round(self.task_cpu_seconds, 3),
                "worker_processes": len(self.first_start),
                "busy": round(self.task_seconds / (workers * wall), 3) if wall > 0 else 0.0,
                "startup_seconds": round(max(starts), 3) if starts else 0.0}  # fmt: skip


class Executor(Protocol):
    """Submit tasks, collect results as they complete, cancel the rest."""

    spec: str
    workers: int
    stats: TaskStats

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
