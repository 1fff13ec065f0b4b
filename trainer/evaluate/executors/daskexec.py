"""``--executor dask://HOST:PORT``: the tasks on a Dask distributed cluster.

Each task is one ``Client.submit`` with ``retries`` (an exception or a lost worker: Dask runs it
again, on another worker when the first is gone), ``pure=False`` and the caller's key, so the
scheduler's dashboard names the fold, condition and learner. ``cancel`` cancels every future of this
client on the cluster (``force=True``: also those other clients share).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

from sparsepose.core.errors import SparseposeError

from .base import RETRIES, Done, TaskStats, Timed, timed

if TYPE_CHECKING:
    from distributed import Future

CONNECT_TIMEOUT_S = 5


class DaskExecutor:
    """A client of a running Dask scheduler."""

    def __init__(self, address: str, retries: int = RETRIES) -> None:
        try:
            from distributed import Client, as_completed
        except ImportError as e:  # pragma: no cover - a dependency of the package
            raise SparseposeError(
                "the dask executor needs the distributed package: pip install 'dask[distributed]'"
            ) from e
        self.spec, self.retries = f"dask://{address}", retries
        self.stats = TaskStats()
        try:
            self.client = Client(f"tcp://{address}", timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise SparseposeError(f"cannot reach the Dask scheduler at dask://{address} "
                                  f"(within {CONNECT_TIMEOUT_S} s): {e}") from None  # fmt: skip
        self.workers = max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()))
        self._futures: dict[str, Future] = {}
        self._pending = as_completed(loop=self.client.loop)  # submit adds futures, also while iterating

    def submit(self, key: str, fn: Callable[..., object], *args: object) -> None:
        fut = self.client.submit(timed, fn, *args, key=key, retries=self.retries, pure=False)
        self._futures[key] = fut
        self._pending.add(fut)

    def results(self) -> Iterator[Done]:
        for fut in self._pending:
            key = fut.key
            self._futures.pop(key, None)
            if fut.status == "finished":
                timing = fut.result()
                assert isinstance(timing, Timed)
                yield Done(key, self.stats.add(timing))
            else:
                try:
                    error = fut.exception()
                except Exception as e:  # noqa: BLE001 - cancelled or lost: report it as the error
                    error = e
                yield Done(key, error=error if isinstance(error, BaseException) else RuntimeError(str(error)))
            fut.release()

    def cancel(self) -> None:
        if self._futures:
            self.client.cancel(list(self._futures.values()), force=True)
            self._futures.clear()
            self._pending.clear()

    def close(self) -> None:
        self.cancel()
        self.client.close()
