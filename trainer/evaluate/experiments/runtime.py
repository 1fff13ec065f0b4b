"""One experiment run's executor and shared state: runs tasks, collects results, names failures.

:meth:`Runtime.run` submits every :class:`.tasks.ModelTask` and the tasks that need no model (the
baselines) at once, and each learner's :class:`.tasks.TestTask` as soon as its model is in the
folder, so evaluation overlaps training. Results are returned keyed by task; the experiment reads
them in its own order. A task that still fails after the executor's retries is collected; when the
rest are done :class:`TasksFailed` names them all (the driver writes them into report.md). Ctrl-C
cancels every task of the run on the executor (on a cluster: its futures) before it propagates.
Progress: one tqdm bar counting the tasks done wherever they ran.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

from ..executors.base import Executor
from ..executors.serial import SerialExecutor
from ..metrics import PoseErrors
from . import workstate
from .data import DataRef
from .settings import Settings
from .tasks import Context, ModelDone, ModelTask, TestTask, run_model, run_test


class TasksFailed(SparseposeError):
    """Tasks that failed after their retries: ``failed`` is (task key, reason) in submission order."""

    def __init__(self, failed: list[tuple[str, str]]) -> None:
        self.failed = failed
        names = "; ".join(f"{k}: {r}" for k, r in failed[:5]) + (" ..." if len(failed) > 5 else "")
        super().__init__(f"{len(failed)} task(s) failed after retries: {names}")


@dataclass
class Runtime:
    """The executor of a run, the :class:`.tasks.Context` its tasks share, and whether to show progress."""

    executor: Executor
    context: Context
    progress: bool = False
    tasks_done: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    _handoff: str | None = None

    @classmethod
    def start(cls, ds: Dataset, s: Settings, executor: Executor, data: DataRef, out: Path) -> Runtime:
        """A run's runtime: models go to ``--cache``, else to a hand-off folder in ``out`` removed by :meth:`close`.

        This process registers ``ds`` for ``data``, so tasks it runs itself never load it again.
        """
        workstate.register(data, ds)
        handoff = None if s.cache_dir else tempfile.mkdtemp(prefix=".models-", dir=out)
        store = s.cache_dir or handoff
        assert store is not None
        ctx = Context(data, str(Path(store).resolve()), bool(s.cache_dir))
        return cls(executor, ctx, progress=s.progress is not None, _handoff=handoff)

    @classmethod
    def in_process(cls, ds: Dataset, s: Settings) -> Runtime:
        """For a Lab made outside the driver: this process, models in ``--cache`` or a temporary folder."""
        tmp = None if s.cache_dir else tempfile.TemporaryDirectory(prefix="sparsepose-models-")
        rt = cls.start(ds, s, SerialExecutor(), DataRef(None, None, (id(ds), 0)), Path(tmp.name if tmp else "."))
        rt._tmp = tmp  # type: ignore[attr-defined]  # removed with the runtime
        rt._handoff = None
        return rt

    def run(
        self, models: list[ModelTask], tests: list[TestTask], known: dict[ModelTask, str]
    ) -> tuple[dict[ModelTask, ModelDone], dict[TestTask, PoseErrors]]:
        """Run ``models`` and ``tests`` (whose models are in ``known`` or ``models``)."""
        from tqdm import tqdm

        ex, ctx = self.executor, self.context
        waiting: dict[ModelTask, list[TestTask]] = {}
        by_key: dict[str, ModelTask | TestTask] = {}
        done_models: dict[ModelTask, ModelDone] = {}
        errors: dict[TestTask, PoseErrors] = {}
        failed: list[tuple[str, str]] = []

        def submit_test(t: TestTask, model_key: str | None) -> None:
            by_key[t.key] = t
            ex.submit(t.key, run_test, ctx, t, model_key)

        for m in models:
            by_key[m.key] = m
            ex.submit(m.key, run_model, ctx, m)
        for t in tests:
            need = t.model
            if need is None or need in known:
                submit_test(t, known[need] if need is not None else None)
            else:
                waiting.setdefault(need, []).append(t)
        bar = tqdm(total=len(models) + len(tests), unit="task", disable=not self.progress, file=sys.stderr,
                   desc=f"tasks ({ex.spec})", leave=False)  # fmt: skip
        try:
            for d in ex.results():
                task = by_key[d.key]
                bar.update(1)
                self.tasks_done += 1
                if d.error is not None:
                    failed.append((d.key, f"{type(d.error).__name__}: {d.error}"))
                    bar.write(f"failed after retries: {d.key}: {d.error}", file=sys.stderr)
                    for t in waiting.pop(task, []) if isinstance(task, ModelTask) else []:
                        failed.append((t.key, "not run: its model failed"))
                        bar.update(1)
                elif isinstance(task, ModelTask):
                    assert isinstance(d.result, ModelDone)
                    done_models[task] = d.result
                    for t in waiting.pop(task, []):
                        submit_test(t, d.result.key)
                else:
                    errors[task] = d.result  # type: ignore[assignment]
        except KeyboardInterrupt:
            ex.cancel()
            raise
        finally:
            bar.close()
        if failed:
            self.failed.extend(failed)
            raise TasksFailed(failed)
        return done_models, errors

    def close(self) -> None:
        self.executor.close()
        workstate.forget(self.context.data)
        if self._handoff:
            shutil.rmtree(self._handoff, ignore_errors=True)
