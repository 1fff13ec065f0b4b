"""Progress reports of the learners, and the torch thread count.

Training code reports through a :class:`Progress`: ``stage(name, total, unit)`` starts a stage
(``total`` steps, None when unknown), ``step(postfix, n)`` advances it by ``n`` (default 1). Library calls get no
reports unless they pass one; ``sparsepose train`` passes a tqdm-backed one (``trainer/cli.py``).
For backward compatibility a plain ``callable(message)`` is accepted too and receives one line per
step.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from sparsepose.core.errors import SparseposeError

#: Environment variable: threads for torch while training the MLP (default 1; on small machines
#: several training processes each with a thread per core thrash).
THREADS_ENV = "SPARSEPOSE_TORCH_THREADS"


class Progress:
    """No-op progress; subclasses show it."""

    def stage(self, name: str, total: int | None = None, unit: str = "it") -> None:
        pass

    def step(self, postfix: str = "", n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def prefixed(self, prefix: str) -> Progress:
        """The same reports with ``prefix`` before every stage name (e.g. the body half)."""
        return _Prefixed(self, prefix)

    def counter(self, name: str, unit: str = "it") -> Callable[[str, int, int], None]:
        """A ``(stage, done, total)`` callback (as :mod:`.quatcluster` reports) feeding this
        progress: a new stage ``"{name} {stage}"`` whenever ``stage`` changes."""
        current: str | None = None  # the stage being reported
        reported = 0  # its steps reported so far

        def report(stage: str, done: int, total: int) -> None:
            nonlocal current, reported
            if stage != current:
                self.stage(f"{name} {stage}", total, unit if stage != "seeding" else "seed")
                current, reported = stage, 0
            self.step(f"{done}/{total}", n=done - reported)
            reported = done

        return report


class _Prefixed(Progress):
    def __init__(self, inner: Progress, prefix: str) -> None:
        self.inner, self.prefix = inner, prefix

    def stage(self, name: str, total: int | None = None, unit: str = "it") -> None:
        self.inner.stage(f"{self.prefix} {name}", total, unit)

    def step(self, postfix: str = "", n: int = 1) -> None:
        self.inner.step(postfix, n)


class CallbackProgress(Progress):
    """Adapter for the older ``progress(message)`` callbacks: one ``"stage: postfix"`` line per step."""

    def __init__(self, fn: Callable[[str], None]) -> None:
        self.fn = fn
        self.name = ""

    def stage(self, name: str, total: int | None = None, unit: str = "it") -> None:
        self.name = name

    def step(self, postfix: str = "", n: int = 1) -> None:
        self.fn(f"{self.name}: {postfix}" if postfix else self.name)


def as_progress(progress: Progress | Callable[[str], None] | None) -> Progress:
    if progress is None:
        return Progress()
    if isinstance(progress, Progress):
        return progress
    return CallbackProgress(progress)


def torch_threads() -> int:
    """The torch thread count for training: ``$SPARSEPOSE_TORCH_THREADS`` or 1."""
    text = os.environ.get(THREADS_ENV, "").strip()
    if not text:
        return 1
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise SparseposeError(f"{THREADS_ENV}={text!r}: give a positive number of threads")
    return n


@contextmanager
def torch_thread_limit() -> Iterator[int]:
    """Run a block with :func:`torch_threads` torch threads, restoring the previous count after."""
    import torch

    n = torch_threads()
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield n
    finally:
        torch.set_num_threads(before)
