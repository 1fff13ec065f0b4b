"""Speed-up of ``--executor local:2`` and of a 2-worker Dask cluster over ``--executor local``.

One experiment on one synthetic dataset, run three times in this process one after the other:
sequential, 2 worker processes, and a ``distributed.LocalCluster`` of 2 worker processes with one
thread each (started before its run, not timed, with the task module preloaded as docs/evaluation.md
starts cluster workers: a cluster outlives a run, so its workers import torch once, not per run).
The ratios are wall-clock seconds of ``local`` over each, measured in the same run, and each run's
results.json is checked to be the same as the sequential one's (apart from ``timing`` and
``command``). Prints one JSON object, with each run's ``timing`` breakdown (executors.base.TaskStats).

    OMP_NUM_THREADS=1 python3 bench/bench_executor.py --subjects 4 --minutes 2 --experiment subjects --max-folds 4
    OMP_NUM_THREADS=1 python3 bench/bench_executor.py --subjects 4 --minutes 3 --max-folds 4 --epochs 300 \
        --max-train-frames 4000 --max-test-frames 1500      # options after ours go to `sparsepose experiment`
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

#: results.json ``timing`` fields that say where the time went (executors.base.TaskStats).
OVERHEAD = ("task_seconds", "task_cpu_seconds", "busy", "startup_seconds", "worker_processes")


def _experiment(name: str, data: Path, out: Path, executor: str, extra: list[str]) -> tuple[float, dict]:
    from sparsepose.cli import main

    t0 = time.perf_counter()
    rc = main(["experiment", name, "--data", str(data), "--out", str(out), "--quiet", "--executor", executor, *extra])
    seconds = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"error: the {executor} run failed (exit {rc})")
    return seconds, json.loads((out / "results.json").read_text())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", default="subjects")
    p.add_argument("--subjects", type=int, default=4)
    p.add_argument("--minutes", type=float, default=2.0)
    p.add_argument("--max-folds", type=int, default=4)
    p.add_argument("--full", action="store_true", help="the experiment's default settings instead of --quick")
    p.add_argument("--data", help="an existing .spd file instead of a generated one (--subjects/--minutes unused)")
    args, passed = p.parse_known_args(argv)  # other options go to `sparsepose experiment` as they are
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from distributed import LocalCluster

    from sparsepose.core import dataset
    from sparsepose.trainer.data import synth
    from sparsepose.trainer.evaluate.executors.processes import PRELOAD
    from sparsepose.trainer.evaluate.experiments.driver import RUN_KEYS

    extra = ([] if args.full else ["--quick"]) + ["--max-folds", str(args.max_folds), *passed]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = Path(args.data) if args.data else \
            dataset.save(synth.generate(subjects=args.subjects, minutes=args.minutes, rate=24.0, seed=1),
                         root / "synth.spd")  # fmt: skip
        runs: dict[str, tuple[float, dict]] = {}
        runs["local"] = _experiment(args.experiment, data, root / "local", "local", extra)
        runs["local:2"] = _experiment(args.experiment, data, root / "local2", "local:2", extra)
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=":0", preload=[PRELOAD]) as cluster:  # fmt: skip
            address = cluster.scheduler_address.removeprefix("tcp://")
            runs["dask 2 workers"] = _experiment(args.experiment, data, root / "dask", f"dask://{address}", extra)

    def same(r: dict) -> bool:
        strip = lambda d: json.dumps({k: v for k, v in d.items() if k not in RUN_KEYS})  # noqa: E731
        return strip(r) == strip(runs["local"][1])

    base = runs["local"][0]
    out = {
        "experiment": args.experiment,
        "settings": {
            "data": args.data or f"generated: {args.subjects} subjects x {args.minutes} min, 24 Hz, seed 1",
            "max_folds": args.max_folds,
            "quick": not args.full,
            "experiment_options": passed,
        },  # fmt: skip
        "tasks": runs["local"][1]["timing"]["tasks"],
        "models_trained": runs["local"][1]["models"]["trained"],
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "runs": {
            name: {
                "seconds": round(s, 2),
                "speedup_over_local": round(base / s, 3),
                "same_results_as_local": same(r),
                **{k: r["timing"][k] for k in OVERHEAD if k in r["timing"]},
            }
            for name, (s, r) in runs.items()
        },  # fmt: skip
    }
    print(json.dumps(out, indent=2))
    return 0 if all(v["same_results_as_local"] for v in out["runs"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
