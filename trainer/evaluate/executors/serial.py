"""``--executor local``: every task in this process, one after the other (the default)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

from .base import RETRIES, Done, TaskStats, timed, worker_setup


class SerialExecutor:
    """Runs each task when its results are asked for; a failed task is run again ``retries`` times."""

    spec = "local"
    workers = 1

    def __init__(self, retries: int = RETRIES) -> None:
        self.retries = retries
        self.stats = TaskStats()
        self._queue: list[tuple[str, Callable[..., object], tuple[object, ...]]] = []

    def submit(self, key: str, fn: Callable[..., object], *args: object) -> None:
        self._queue.append((key, fn, args))

    def results(self) -> Iterator[Done]:
        worker_setup()
        while self._queue:
            key, fn, args = self._queue.pop(0)
            error: BaseException | None = None
            for _ in range(self.retries + 1):
                try:
                    result = self.stats.add(timed(fn, *args))
                except Exception as e:  # noqa: BLE001 - reported by key to the caller
                    error = e
                    continue
                yield Done(key, result)
                break
            else:
                yield Done(key, error=error)

    def cancel(self) -> None:
        self._queue.clear()

    def close(self) -> None:
        self.cancel()
