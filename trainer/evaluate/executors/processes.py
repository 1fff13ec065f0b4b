"""``--executor local:N``: N worker processes on this machine (``concurrent.futures``, forkserver).

Workers are forked from a *fork server*, a fresh interpreter that has imported the task code (and
so torch) once but run nothing, never from this process: a fork of a process whose torch thread
pool has started can deadlock, and spawning N fresh interpreters pays the import N times. Each
worker pins torch's threads (:func:`base.worker_setup`) and ignores SIGINT: Ctrl-C in a terminal
reaches the whole process group, and only this process handles it (``cancel`` terminates the
workers), so an interrupted run prints no worker tracebacks and leaves no worker behind. A worker
whose command ended without that (SIGTERM, SIGKILL) exits within a second on its own.
A task whose worker dies (killed, out of memory) breaks the pool; the pool is then started again and
the unfinished tasks are resubmitted, each counting one try.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from .base import RETRIES, Done, TaskStats, Timed, timed, worker_setup

#: Imported by the fork server before it forks the workers (the tasks and what they import).
PRELOAD = "sparsepose.trainer.evaluate.experiments.tasks"


#: How often a worker checks that the command that started it is still there (seconds).
PARENT_CHECK_S = 1.0


def _worker_init(parent: int) -> None:
    """A pool worker: Ctrl-C is the parent's to handle (see the module docstring); torch threads set;
    and it exits when ``parent`` (the command) is gone, however that ended (SIGTERM, SIGKILL, out of
    memory): its pool can no longer send it work, and a worker left computing would be an orphan."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    worker_setup()
    threading.Thread(target=_exit_without, args=(parent,), daemon=True, name="sparsepose-parent-check").start()


def _exit_without(parent: int) -> None:
    while True:
        time.sleep(PARENT_CHECK_S)
        try:
            os.kill(parent, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:  # pragma: no cover - the pid was reused by another user's process
            os._exit(1)


class ProcessExecutor:
    """A spawned process pool with per-task retries."""

    def __init__(self, workers: int, retries: int = RETRIES) -> None:
        self.workers, self.retries = workers, retries
        self.spec = f"local:{workers}"
        self.stats = TaskStats()
        self._pool: ProcessPoolExecutor | None = None
        #: future -> (key, function, arguments, tries so far, the pool it runs in)
        self._running: dict[Future, tuple[str, Callable[..., object], tuple[object, ...], int, object]] = {}

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload([PRELOAD])
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
            )
        return self._pool

    def _start(self, key: str, fn: Callable[..., object], args: tuple[object, ...], tries: int) -> None:
        pool = self._get_pool()
        self._running[pool.submit(timed, fn, *args)] = (key, fn, args, tries, pool)

    def submit(self, key: str, fn: Callable[..., object], *args: object) -> None:
        self._start(key, fn, args, 0)

    def results(self) -> Iterator[Done]:
        while self._running:
            done, _ = wait(list(self._running), return_when=FIRST_COMPLETED)
            for fut in done:
                key, fn, args, tries, pool = self._running.pop(fut)
                error = fut.exception()
                if error is None:
                    timing = fut.result()
                    assert isinstance(timing, Timed)
                    yield Done(key, self.stats.add(timing))
                    continue
                if isinstance(error, BrokenProcessPool) and pool is self._pool:
                    self._restart()
                if tries < self.retries:
                    self._start(key, fn, args, tries + 1)
                else:
                    yield Done(key, error=error)

    def _restart(self) -> None:
        """A dead worker broke the pool: start a new one (the old one's tasks fail and are retried)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = None

    def cancel(self) -> None:
        for fut in self._running:
            fut.cancel()
        self._running.clear()
        if self._pool is not None:
            for p in list(getattr(self._pool, "_processes", {}).values()):
                p.terminate()  # a running task would otherwise finish first
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def close(self) -> None:
        if self._running:
            self.cancel()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
