"""Where a run's time went (``executors.base.TaskStats``): time inside tasks, workers seen, start-up.

Fast: the ``local`` executor in this process, with tasks whose duration is known (a sleep).
"""

from __future__ import annotations

import os
import time

from sparsepose.trainer.evaluate.executors.base import TaskStats, Timed, timed, worker_setup
from sparsepose.trainer.evaluate.executors.serial import SerialExecutor


def _sleep(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_timed_reports_the_task_duration_and_where_it_ran() -> None:
    t = timed(_sleep, 0.05)
    assert t.result == 0.05 and 0.05 <= t.seconds < 1.0
    assert 0 <= t.cpu_seconds < 0.04  # sleeping is not computing
    assert t.worker.endswith(f":{os.getpid()}") and abs(t.start - time.time()) < 5


def test_serial_executor_counts_task_time_not_the_time_between_tasks() -> None:
    worker_setup()  # torch's import, paid once by the executor before its first task, outside the timing here
    ex = SerialExecutor()
    for i in range(3):
        ex.submit(f"t{i}", _sleep, 0.04)
    t0 = time.perf_counter()
    results = []
    for d in ex.results():
        results.append(d.result)
        time.sleep(0.04)  # the caller's own work between tasks: not task time
    wall = time.perf_counter() - t0
    summary = ex.stats.summary(wall, ex.workers)
    assert results == [0.04] * 3 and ex.stats.tasks == 3
    assert 0.12 <= summary["task_seconds"] < wall
    assert summary["worker_processes"] == 1
    assert 0.3 < summary["busy"] < 0.75  # about half the wall time was spent outside the tasks


def test_busy_is_task_time_over_workers_times_wall() -> None:
    stats = TaskStats(created=100.0)
    for worker, start in [("a:1", 101.0), ("b:2", 103.0), ("a:1", 104.0)]:
        stats.add(Timed(None, worker, start, 2.0, 1.5))
    s = stats.summary(wall=10.0, workers=2)
    assert s == {"task_seconds": 6.0, "task_cpu_seconds": 4.5, "worker_processes": 2, "busy": 0.3,
                 "startup_seconds": 3.0}  # fmt: skip
