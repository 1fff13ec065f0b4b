"""Run one experiment of the registry and write its outputs: ``results.json``, ``report.md`` and the plots.

``results.json`` = what the experiment returned (always with the headline keys
``joint_position_error_cm``, ``joint_angle_error_deg``, ``jitter``, ``frames`` and ``baseline``) plus
the command, the dataset, the settings, how many models were trained or loaded from the cache and,
under ``timing``, what depends on where and how fast it ran (seconds, executor, workers, tasks: the
only key besides ``command`` that differs between ``--executor local``, ``local:N`` and a cluster);
``report.md`` = the title, the command, a summary of the headline and the settings,
then the experiment's own sections. docs/evaluation.md describes each experiment and the schema.
"""

from __future__ import annotations

import io
import sys
import time
from pathlib import Path

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

from .. import report
from ..executors.registry import make as make_executor
from .data import DataRef
from .lab import Lab
from .registry import experiment
from .runtime import Runtime, TasksFailed
from .settings import Settings

#: The keys of results.json that depend on the run (where, how fast, the command line), not the result.
RUN_KEYS = ("timing", "command")


def run(
    name: str,
    ds: Dataset,
    out_dir: str | Path,
    s: Settings,
    force: bool = False,
    command: str = "",
    dataset_info: dict | None = None,
    executor: str = "local",
    data: DataRef | None = None,
) -> dict:
    """Run one experiment and write results.json, report.md and its PNG plots into ``out_dir``.

    Its tasks run on ``executor`` (``--executor``: local, local:N, dask://HOST:PORT); worker processes
    load the dataset from ``data`` (the file ``ds`` was loaded from), the command's own process uses ``ds``.
    """
    record = experiment(name)
    for c in (s.config, *(s.configs or ())):
        sensor_configuration(c)  # validate early
    for k in s.learners:
        if k not in ("mlp", "nns"):
            raise SparseposeError(f"unknown learner {k!r}; use mlp and/or nns")
    ex = make_executor(executor)
    created = not Path(out_dir).exists()
    try:
        if data is None and ex.spec != "local":
            raise SparseposeError(f"--executor {executor} needs the dataset as a file that its workers load")
        out = report.prepare_out_dir(out_dir, force)
        t0 = time.perf_counter()
        Lab.counts = {"trained": 0, "loaded_from_cache": 0}
        runtime = Runtime.start(ds, s, ex, data or DataRef(None, None, (id(ds), 0)), out)
        s.runtime = runtime
        try:
            outcome = record.function(ds, s, out)
        except TasksFailed as e:
            _report_failure(record.title, command or f"sparsepose experiment {name}", out, e)
            raise SparseposeError(f"{e} (named in {out / 'report.md'})") from None
        finally:
            s.runtime = None
            runtime.close()
    except KeyboardInterrupt:
        _interrupted(ex.spec, Path(out_dir), created)
        raise
    finally:
        ex.close()
    wall = time.perf_counter() - t0
    info = {"frames": ds.frames, "frame_rate": ds.frame_rate, "subjects": list(ds.subjects),
            "trials": len(ds.trials), "description": report.describe_dataset(dict(ds.meta)),
            **(dataset_info or {})}  # fmt: skip
    results = {"experiment": name, "command": command, "dataset": info, "settings": s.to_json(),
               **outcome.results, "models": dict(Lab.counts), "plots": outcome.plots,
               "timing": {"seconds": wall, "executor": ex.spec, "workers": ex.workers,
                          "tasks": runtime.tasks_done, **ex.stats.summary(wall, ex.workers)}}  # fmt: skip
    report.write_json(out / "results.json", results)
    head = results["headline"]
    summary = (
        f"Headline ({', '.join(f'{k}={v}' for k, v in head.items())}): joint position error "
        f"{results['joint_position_error_cm']['mean']:.2f} cm, joint angle error "
        f"{results['joint_angle_error_deg']['mean']:.2f}° over {results['frames']} frames; mean-pose baseline "
        f"{results['baseline']['joint_position_error_cm']['mean']:.2f} cm, "
        f"{results['baseline']['joint_angle_error_deg']['mean']:.2f}°."
    )
    settings_txt = io.StringIO()
    lr = s.learn
    # the configs experiment runs its own list of configurations, not the one --config names
    config_txt = f"configs {', '.join(s.configurations())}" if name == "configs" else f"config {s.config}"
    settings_txt.write(
        f"{config_txt}, learners {', '.join(s.learners)}, split {s.split}, quick {s.quick}, "
        f"MLP hidden {lr.hidden} max epochs {lr.epochs} (QAT {lr.qat}, {lr.qat_epochs} epochs), "
        f"NNS k {lr.k}, max train frames {lr.max_train_frames}, max test frames {s.max_test_frames}"
        + (f", MLP time cap {lr.max_seconds:g} s per half" if lr.max_seconds else "")
        + (f", {s.max_folds} folds at most" if s.max_folds else "")
        + f"; run time {results['timing']['seconds']:.1f} s on `--executor {ex.spec}` "
        f"({runtime.tasks_done} tasks); models trained {Lab.counts['trained']}, loaded from the "
        f"model cache {Lab.counts['loaded_from_cache']} (`--cache`: the same training data, settings and "
        "learner code, trained by an earlier experiment)."
    )
    text = report.report_markdown(
        record.title,
        command or f"sparsepose experiment {name}",
        info,
        [("Summary", summary), ("Settings", settings_txt.getvalue())] + outcome.sections,
        outcome.plots,
    )
    report.write_text(out / "report.md", text)
    return results


def _interrupted(spec: str, out: Path, created: bool) -> None:
    """Ctrl-C: the runtime has cancelled the unfinished tasks and removed the model hand-off folder.

    Nothing of this run is written (results.json and report.md are written only at the end, atomically),
    so files already in ``out`` stay as they were; an output folder this run created is removed if empty.
    """
    if created:
        try:
            out.rmdir()
        except OSError:
            pass  # not empty (or already gone): leave it
    print(f"interrupted: the unfinished tasks on --executor {spec} were cancelled; {out / 'results.json'} "
          "was not written", file=sys.stderr)  # fmt: skip


def _report_failure(title: str, command: str, out: Path, e: TasksFailed) -> None:
    """report.md of a run whose tasks failed after their retries: the tasks and their errors."""
    rows = report.table(["task", "error"], [[k, r] for k, r in e.failed])
    text = report.report_markdown(title, command, {}, [("Failed tasks (after retries)", rows)], [])
    report.write_text(out / "report.md", text)
