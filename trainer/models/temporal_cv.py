"""Nested cross-validation of the motion inputs (:mod:`.temporal`): choose Δ inside the training subjects.

``python3 -m sparsepose.trainer.models.temporal_cv --data D.spd --out R.json`` runs, per outer fold
(leave one subject out), every candidate :class:`~.temporal.MotionSpec` of ``--candidates`` on the
inner folds (the outer training subjects split into ``--inner-folds`` subject groups), keeps the one
with the lowest pooled inner joint position error (the paper's inputs, ``none``, compete too), trains
it on all outer training subjects and measures it once on the held-out subject, next to the paper's
inputs trained by the same code. ``--outer-all`` also measures every candidate on the outer fold
(for the table; never used for a choice). Every number is the quantised model (integer scheme
emulated in float) against the mean pose of the model's own training data; jitter is the mean
third difference of the joint positions, against the recording's own.

Results are cached per (data, fold, candidate, settings) in ``--cache`` so that a rerun or a longer
run only trains what is new.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sparsepose.core.body import SensorConfiguration, sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.model import MeanPose

from ..data.preprocess import relative_to_pelvis
from ..evaluate import metrics
from ..evaluate.baseline import MeanPoseModel
from .recipe_cv import QUICK, load_at_rate, trials_of
from .temporal import MotionSpec, TemporalModel, TemporalOptions, train_temporal


def parse_spec(text: str) -> MotionSpec:
    """``none``, ``0.1``, ``0.033+0.2``, ``pelvis:0.1`` or ``0.1/d0.5`` (frame, Δ in seconds joined by
    '+', then the training dropout of the motion block)."""
    if text == "none":
        return MotionSpec(())
    body, _, drop = text.partition("/d")
    frame, _, deltas = body.rpartition(":")
    try:
        values = tuple(float(d) for d in deltas.split("+"))
        dropout = float(drop) if drop else 0.0
    except ValueError as exc:
        raise SparseposeError(f"bad motion candidate {text!r}: {exc}") from None
    if any(not d > 0 for d in values):
        raise SparseposeError(f"bad motion candidate {text!r}: Δ must be > 0 s")
    if not 0 <= dropout < 1:
        raise SparseposeError(f"bad motion candidate {text!r}: dropout must be in [0, 1)")
    if frame not in ("", "sensor", "pelvis"):
        raise SparseposeError(f"bad motion candidate {text!r}: frame must be sensor or pelvis")
    return MotionSpec(values, frame or "sensor", dropout)


def score(model: TemporalModel, ds: Dataset, trials: list[int]) -> dict:
    """Quantised error, baseline error and jitter of ``model`` on whole trials of ``ds``."""
    return score_trials(lambda w: model.predict_trial(w, quantized=True), model.config, model.baseline, ds, trials)


def score_trials(
    predict: Callable[[np.ndarray], np.ndarray],
    config: SensorConfiguration,
    mean: MeanPose,
    ds: Dataset,
    trials: list[int],
) -> dict:
    """Error, baseline error (the mean pose ``mean``) and jitter of ``predict`` (one whole trial's
    world orientations → its pelvis-relative poses) on whole trials of ``ds``."""
    est, base, segs, worlds, offs, ends = [], [], [], [], [], []
    baseline = MeanPoseModel(config, mean.rel.astype(np.float64))
    start = 0
    for i in trials:
        t = ds.trials[i]
        w = np.asarray(ds.quat[t.start : t.stop], dtype=np.float64)
        est.append(predict(w))
        base.append(baseline.predict(w))
        worlds.append(w)
        offs.append(np.broadcast_to(ds.offsets[t.subject], (len(w), 23, 3)))
        ends.append(np.broadcast_to(ds.ends[t.subject], (len(w), 23, 3)))
        segs.append((start, start + len(w)))
        start += len(w)
    truth = relative_to_pelvis(np.concatenate(worlds))
    o, e = np.concatenate(offs), np.concatenate(ends)
    err = metrics.compare(np.concatenate(est), truth, o, e, ds.frame_rate, segs)
    berr = metrics.compare(np.concatenate(base), truth, o, e, ds.frame_rate, segs)
    jit = err.jitter_summary()
    return {
        "cm": err.position_summary()["mean"],
        "deg": err.angle_summary()["mean"],
        "baseline_cm": berr.position_summary()["mean"],
        "jitter_m_s3": jit["estimate_m_s3"],
        "truth_jitter_m_s3": jit["truth_m_s3"],
        "frames": err.frames,
    }


class Runner:
    """Trains and scores one (train subjects, test subjects, candidate) at a time, with a JSON cache."""

    def __init__(self, ds: Dataset, args: argparse.Namespace) -> None:
        self.ds, self.args = ds, args
        self.path = Path(args.cache) if args.cache else None
        self.cache: dict = json.loads(self.path.read_text()) if self.path and self.path.exists() else {}

    def run(self, train: set[str], test: set[str], spec: MotionSpec, cap: int) -> dict:
        a = self.args
        key_src = [a.data, sorted(train), sorted(test), spec.label, cap, a.config, a.seed, a.quick]
        key = hashlib.sha256(json.dumps(key_src).encode()).hexdigest()[:20]
        if key in self.cache:
            return self.cache[key]
        train_ds = self.ds.select_trials(trials_of(self.ds, train))
        stride = 1 if train_ds.frames <= cap else int(math.ceil(train_ds.frames / cap))
        quick = {k: v for k, v in QUICK.items()} if a.quick else {}
        opts = TemporalOptions(seed=a.seed, frame_stride=stride, **quick)  # type: ignore[arg-type]
        t0 = time.perf_counter()
        model = train_temporal(train_ds, sensor_configuration(a.config), spec, opts)
        result = score(model, self.ds, trials_of(self.ds, test))
        result["seconds"] = time.perf_counter() - t0
        self.cache[key] = result
        if self.path:
            self.path.write_text(json.dumps(self.cache))
        return result


def pooled(rows: list[dict], field: str = "cm") -> float:
    return sum(r[field] * r["frames"] for r in rows) / sum(r["frames"] for r in rows)


def write_result(prog: str, argv: list[str] | None, out: str, folds: list[dict], summary: dict, t0: float) -> None:
    """Save a nested-CV run (its command, per-fold rows, the pooled summary, the wall time) as JSON
    and print the summary: the one output format of the CV tools."""
    result = {
        "command": " ".join([prog, *(sys.argv[1:] if argv is None else argv)]),
        "folds": folds,
        **summary,
        "seconds": time.perf_counter() - t0,
    }
    Path(out).write_text(json.dumps(result, indent=1))
    print(json.dumps(summary))


def outer_fold(
    runner: Runner, test: str, cands: list[MotionSpec], args: argparse.Namespace, log: Callable[[str], None]
) -> dict:
    rest = [s for s in runner.ds.subjects if s != test]
    groups = [rest[i :: args.inner_folds] for i in range(min(args.inner_folds, len(rest)))]
    inner = {}
    for spec in cands:
        rows = [runner.run(set(rest) - set(g), set(g), spec, args.inner_max_train_frames) for g in groups]
        inner[spec.label] = pooled(rows)
        log(f"[{test}] inner {spec.label}: {inner[spec.label]:.2f} cm")
    chosen = min(cands, key=lambda s: inner[s.label])
    measured = cands if args.outer_all else [MotionSpec(()), chosen]
    outer = {s.label: runner.run(set(rest), {test}, s, args.max_train_frames) for s in measured}
    log(
        f"[{test}] chosen {chosen.label}: outer {outer[chosen.label]['cm']:.2f} cm, "
        f"paper inputs {outer['none']['cm']:.2f}, baseline {outer['none']['baseline_cm']:.2f}"
    )
    return {"test": test, "inner_cm": inner, "chosen": chosen.label, "outer": outer}


def add_fold_args(p: argparse.ArgumentParser) -> None:
    """The options every nested-CV tool shares: the data, the configuration and the folds."""
    p.add_argument("--data", required=True)
    p.add_argument("--config", default="D")
    p.add_argument("--inner-folds", type=int, default=3)
    p.add_argument("--folds", default=None, help="only these outer folds (comma-separated subjects)")
    p.add_argument("--max-train-frames", type=int, default=20_000)
    p.add_argument("--inner-max-train-frames", type=int, default=8_000)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m sparsepose.trainer.models.temporal_cv", description=__doc__)
    add_fold_args(p)
    p.add_argument("--candidates", default="none,0.033,0.1,0.2,0.033+0.2", help="motion specs (see parse_spec)")
    p.add_argument("--outer-all", action="store_true", help="measure every candidate on the outer folds too")
    p.add_argument("--no-inner", action="store_true", help="no selection: measure the candidates on the outer folds")
    p.add_argument("--quick", action="store_true", help="a tiny MLP for a few epochs (tests)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cache", default=None, help="JSON result cache (created if missing)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        cands = [parse_spec(c.strip()) for c in args.candidates.split(",") if c.strip()]
        if MotionSpec(()) not in cands:
            cands.insert(0, MotionSpec(()))
        ds = load_at_rate(args.data)
        tests = ds.subjects if args.folds is None else [s.strip() for s in args.folds.split(",")]
        for s in tests:
            ds.subject_index(s)
    except SparseposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    runner = Runner(ds, args)
    t0 = time.perf_counter()

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    folds: list[dict] = []
    for test in tests:
        if args.no_inner:
            rest = set(ds.subjects) - {test}
            outer = {s.label: runner.run(rest, {test}, s, args.max_train_frames) for s in cands}
            log(f"[{test}] " + ", ".join(f"{k} {v['cm']:.2f}" for k, v in outer.items()))
            folds.append({"test": test, "outer": outer})
        else:
            folds.append(outer_fold(runner, test, cands, args, log))
    labels = [s.label for s in cands]
    summary: dict = {
        "pooled_cm": {k: pooled([f["outer"][k] for f in folds]) for k in labels if all(k in f["outer"] for f in folds)},
        "pooled_baseline_cm": pooled([f["outer"]["none"] for f in folds], "baseline_cm"),
        "pooled_truth_jitter_m_s3": pooled([f["outer"]["none"] for f in folds], "truth_jitter_m_s3"),
    }
    summary["pooled_jitter_m_s3"] = {
        k: pooled([f["outer"][k] for f in folds], "jitter_m_s3") for k in summary["pooled_cm"]
    }
    if not args.no_inner:
        summary["pooled_chosen_cm"] = pooled([f["outer"][f["chosen"]] for f in folds])
    write_result(p.prog, argv, args.out, folds, summary, t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
