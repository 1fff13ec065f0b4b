"""Table 4: training time, run time per sample (one at a time and batched), storage bytes."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypedDict

import numpy as np

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset

from .. import plots, report
from ..runner import report_block
from .lab import Lab, folds_for
from .settings import Outcome, Settings
from .tables import fold_info, headline, label, learner_table


class Cost(TypedDict):
    """The ``cost`` entry of one learner in ``results.json``."""

    training_seconds: float
    training_cpu_seconds: float | None
    training_frames: int
    run_time: dict  # see _time_per_sample
    storage_bytes: dict[str, int]  # see storage_bytes
    model_file_bytes: int


def storage_bytes(model: object) -> dict[str, int]:
    """Bytes of the parameters a device needs: float32, and in the integer scheme."""
    f32, quant = 0, 0
    halves = getattr(model, "halves", {})
    for hm in halves.values():
        refs = hm.input_ref.size + hm.output_ref.size
        f32 += 4 * refs
        quant += 2 * refs
        for layer, q in zip(hm.layers, hm.quantized_layers(), strict=True):
            f32 += 4 * (layer.weight.size + layer.bias.size)
            quant += q.weight.size * 1 + q.bias.size * 4 + q.multiplier.size * 4 + q.shift.size * 1
        if hm.prototype_inputs is not None and hm.prototype_outputs is not None:
            f32 += 4 * (hm.prototype_inputs.size + hm.prototype_outputs.size)
            quant += 2 * (hm.prototype_inputs.size + hm.prototype_outputs.size)
    return {"float32": int(f32), "quantised": int(quant)}


def _model_file_bytes(model: object) -> int:
    from sparsepose.core.modelfile import save_model

    with tempfile.TemporaryDirectory() as tmp:
        p = save_model(model, Path(tmp) / "m.spz")  # type: ignore[arg-type]
        return int(p.stat().st_size)


def _time_per_sample(fn: Callable[[np.ndarray], np.ndarray], inputs: np.ndarray, single: int) -> dict:
    """Wall-clock and process-CPU time per sample, one sample at a time and as one batch."""
    n1 = min(single, len(inputs))
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(n1):
        fn(inputs[i : i + 1])
    one, one_cpu = ((time.perf_counter() - t0) / max(n1, 1), (time.process_time() - c0) / max(n1, 1))
    t0, c0 = time.perf_counter(), time.process_time()
    fn(inputs)
    n = max(len(inputs), 1)
    batch, batch_cpu = (time.perf_counter() - t0) / n, (time.process_time() - c0) / n
    return {"single_ms": one * 1e3, "batched_ms": batch * 1e3, "single_cpu_ms": one_cpu * 1e3,
            "batched_cpu_ms": batch_cpu * 1e3, "single_samples": n1, "batch_samples": int(len(inputs))}  # fmt: skip


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Table 4: training time, run time per sample (one at a time and batched), storage.

    Models are always trained here (never loaded from ``--cache``), so the training times are measured.
    """
    cfg = sensor_configuration(s.config)
    fold = folds_for(ds, s)[0]
    lab = Lab(ds, s, use_disk_cache=False)
    data = lab.test_data(fold)
    inputs = data.world[:, list(cfg.indices)]
    base = lab.baseline(fold, cfg)
    costs: dict[str, Cost] = {}
    blocks = {}
    for k in s.learners:
        m = lab.model(fold, k, cfg)
        costs[k] = {
            "training_seconds": m.seconds,
            "training_cpu_seconds": m.cpu_seconds,
            "training_frames": int(m.model.meta.get("training_frames", 0)),
            "run_time": _time_per_sample(m.model.predict, inputs, 50 if s.quick else 300),
            "storage_bytes": storage_bytes(m.model),
            "model_file_bytes": _model_file_bytes(m.model),
        }
        blocks[k] = report_block(lab.errors(fold, k, cfg), base)
    results = headline(blocks[s.learners[0]], learner=s.learners[0], config=cfg.name, fold=fold.name)
    results["cost"] = costs
    results["conditions"] = blocks
    results["folds"] = fold_info(ds, [fold])
    rows = [
        [
            label(k),
            c["training_seconds"],
            c["training_cpu_seconds"],
            c["training_frames"],
            c["run_time"]["single_ms"],
            c["run_time"]["single_cpu_ms"],
            c["run_time"]["batched_ms"],
            c["run_time"]["batched_cpu_ms"],
            c["storage_bytes"]["float32"],
            c["storage_bytes"]["quantised"],
            c["model_file_bytes"],
        ]
        for k, c in costs.items()
    ]
    made = [
        plots.grouped_bars(
            out / "table4_runtime.png",
            [label(k) for k in costs],
            {
                "one sample at a time": [c["run_time"]["single_cpu_ms"] for c in costs.values()],
                "batched": [c["run_time"]["batched_cpu_ms"] for c in costs.values()],
            },
            "CPU ms per sample",
            "Run time per sample (Table 4)",
        ).name
    ]
    sections = [
        (
            "Table 4",
            report.table(
                [
                    "learner",
                    "training wall (s)",
                    "training CPU (s)",
                    "training frames",
                    "single wall (ms/sample)",
                    "single CPU (ms/sample)",
                    "batched wall (ms/sample)",
                    "batched CPU (ms/sample)",
                    "storage float32 (B)",
                    "storage quantised (B)",
                    "model file (B)",
                ],
                rows,
                digits=3,
            ),
        ),
        (
            "Reading the timings",
            "Wall-clock times depend on what else runs on the machine; CPU times are this process's CPU "
            "time (`time.process_time`; run with `OMP_NUM_THREADS=1`, so one core) and are the fairer "
            "figure on a shared machine. The run time is the Python/numpy implementation on the host, "
            "one sample at a time (a device's view) and as one batch.",
        ),
        (
            "Errors on the same fold",
            learner_table(blocks),
        ),
    ]
    return Outcome(results, sections, made)
