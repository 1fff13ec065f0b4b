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
    OMP_NUM_THREADS=1 python3 bench/bench_executor.py --phases --data synth.spd     # the overhead, step by step
    OMP_NUM_THREADS=1 python3 bench/bench_executor.py --runs local,dask --data /tmp/r6/synth.spd --experiment configs \
        --full --max-folds 6 --configs D --learners mlp --max-test-frames 3000   # MLP training tasks, no local:2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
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


def _seconds(fn: Callable[[], object]) -> tuple[float, object]:
    t0 = time.perf_counter()
    value = fn()
    return round(time.perf_counter() - t0, 3), value


def phases(data: Path) -> dict:
    """What a worker pays besides computing (``--phases``): each step once, timed in this process.

    Start-up: ``import torch`` and the task module in a fresh interpreter (what every new worker process
    pays once). Per worker and run: the dataset load. Per fold and worker: its training and test data.
    Per model: storing it in the hand-off folder and loading it back (the model cache traffic). Per
    test task: pickling its result (what travels back). Per task: the round trip of a task that does
    nothing, through ``local:2`` and through a 2-worker ``LocalCluster``.
    """
    import pickle
    import subprocess

    from distributed import LocalCluster

    from sparsepose.core.body import sensor_configuration
    from sparsepose.trainer.evaluate import splits
    from sparsepose.trainer.evaluate.executors.base import worker_setup
    from sparsepose.trainer.evaluate.executors.processes import PRELOAD
    from sparsepose.trainer.evaluate.executors.registry import make
    from sparsepose.trainer.evaluate.experiments import data as dataref
    from sparsepose.trainer.evaluate.experiments import workstate
    from sparsepose.trainer.evaluate.learners import LearnSettings, train_kind
    from sparsepose.trainer.evaluate.runner import evaluate

    out: dict[str, object] = {}
    code = "import time; t = time.perf_counter(); import {}; print(time.perf_counter() - t)"
    for name, module in (("import_torch_s", "torch"), ("import_torch_and_task_module_s", PRELOAD)):
        res = subprocess.run([sys.executable, "-c", code.format(module)], capture_output=True, text=True, check=True)
        out[name] = round(float(res.stdout), 3)
    worker_setup()
    ref = dataref.DataRef.of_file(str(data), None)
    out["dataset_load_s"], ds = _seconds(lambda: workstate.dataset(ref))
    fold = splits.leave_one_subject_out(ds)[0]  # type: ignore[arg-type]
    out["fold_training_data_s"], train = _seconds(lambda: workstate.train_ds(ref, tuple(fold.train)))
    out["fold_test_data_s"], test = _seconds(lambda: workstate.test_data(ref, tuple(fold.test), 3000))
    with tempfile.TemporaryDirectory() as tmp:
        cache = workstate.cache(tmp)
        for kind in ("nns", "mlp"):
            learn = LearnSettings(epochs=2, qat_epochs=1)
            model = train_kind(train, kind, sensor_configuration("D"), learn).model  # type: ignore[arg-type]
            key = cache.key(train, kind, sensor_configuration("D"), learn)  # type: ignore[arg-type]
            out[f"{kind}_model_store_s"], _ = _seconds(lambda: cache.store(key, model))  # noqa: B023
            out[f"{kind}_model_load_s"], _ = _seconds(lambda: cache.load(key))  # noqa: B023
            out[f"{kind}_model_file_bytes"] = cache.path(key).stat().st_size
        errors = evaluate(model, test)[0]  # type: ignore[arg-type]
        out["test_result_pickle_s"], blob = _seconds(lambda: pickle.dumps(errors))
        out["test_result_bytes"] = len(blob)  # type: ignore[arg-type]

    def round_trips(ex: object, n: int = 40) -> float:
        for i in range(n):
            ex.submit(f"noop {i}", int, i)  # type: ignore[attr-defined]
        list(ex.results())  # type: ignore[attr-defined]  # warm: workers started, modules imported
        t0 = time.perf_counter()
        for i in range(n):
            ex.submit(f"noop again {i}", int, i)  # type: ignore[attr-defined]
        list(ex.results())  # type: ignore[attr-defined]
        return round((time.perf_counter() - t0) / n * 1000, 2)

    ex = make("local:2")
    try:
        out["local2_noop_task_ms"] = round_trips(ex)
    finally:
        ex.close()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=":0") as cluster:  # fmt: skip
        ex = make("dask://" + cluster.scheduler_address.removeprefix("tcp://"))
        try:
            out["dask_noop_task_ms"] = round_trips(ex)
        finally:
            ex.close()
    out["load_average_1min"] = os.getloadavg()[0]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", default="subjects")
    p.add_argument("--subjects", type=int, default=4)
    p.add_argument("--minutes", type=float, default=2.0)
    p.add_argument("--max-folds", type=int, default=4)
    p.add_argument("--full", action="store_true", help="the experiment's default settings instead of --quick")
    p.add_argument("--data", help="an existing .spd file instead of a generated one (--subjects/--minutes unused)")
    p.add_argument("--runs", default="local,local:2,dask", help="which of local, local:2, dask to run (local always)")
    p.add_argument("--phases", action="store_true", help="time the executors' overhead step by step (needs --data)")
    args, passed = p.parse_known_args(argv)  # other options go to `sparsepose experiment` as they are
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.phases:
        if not args.data:
            raise SystemExit("error: --phases needs --data FILE.spd")
        print(json.dumps(phases(Path(args.data)), indent=2))
        return 0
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
        if "local:2" in args.runs.split(","):
            runs["local:2"] = _experiment(args.experiment, data, root / "local2", "local:2", extra)
        if "dask" in args.runs.split(","):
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
