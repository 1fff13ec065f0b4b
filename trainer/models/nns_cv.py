"""Nested cross-validation of the NNS feature weights and motion features (:mod:`.weighted_nns`).

``python3 -m sparsepose.trainer.models.nns_cv --data D.spd --out R.json`` runs, per outer fold
(leave one subject out), every candidate (motion spec × orientation weights × motion weight) on the
inner folds (the outer training subjects split into ``--inner-folds`` subject groups; each inner
database is the other groups' frames, strided to at most ``--inner-max-train-frames``, and every
``--inner-query-stride``-th frame of the held-out group is a query, its history from the full
trial), keeps the candidate with the lowest pooled inner joint position error — the paper's eq. 1
(no motion, all weights 1) competes too — then builds it on all outer training subjects and measures
it once on the held-out subject next to the paper's NNS built by the same code. The numbers are the
NNS on Q14 inputs (queries and prototypes on the firmware's input grid) against the mean pose of its
own database; jitter against the recording's own.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

from ..data.preprocess import relative_to_pelvis
from ..evaluate import metrics
from .recipe_cv import frame_stride, load_at_rate, trials_of
from .temporal import MotionSpec
from .temporal_cv import add_fold_args, parse_spec, pooled, score_trials, write_result
from .weighted_nns import FeatureWeights, WeightedNNSModel, build, database_bytes, prune

PAPER = ("none", FeatureWeights())


def parse_orientation(text: str) -> tuple[float, ...]:
    """``1:2`` → (1.0, 2.0): the weights of a half's orientation features, in layout order."""
    try:
        w = tuple(float(v) for v in text.split(":"))
    except ValueError as exc:
        raise SparseposeError(f"bad orientation weights {text!r}: {exc}") from None
    if not w or any(not v > 0 for v in w):
        raise SparseposeError(f"bad orientation weights {text!r}: each must be > 0")
    return w


def label(spec: str, w: FeatureWeights) -> str:
    o = "1" if all(v == 1 for v in w.orientation) else ":".join(f"{v:g}" for v in w.orientation)
    return f"{spec} o={o}" + (f" m={w.motion:g}" if spec != "none" else "")


def build_on(ds: Dataset, subjects: set[str], spec: MotionSpec, cap: int, config: str, k: int) -> WeightedNNSModel:
    part = ds.select_trials(trials_of(ds, subjects))
    return build(part, sensor_configuration(config), spec, k, frame_stride(part.frames, cap))


def inner_errors(
    model: WeightedNNSModel, ds: Dataset, trials: list[int], weights: list[FeatureWeights], stride: int
) -> tuple[np.ndarray, int]:
    """Summed mean-joint position error (cm) per weighting over the query frames, and their number."""
    total, frames = np.zeros(len(weights)), 0
    for i in trials:
        t = ds.trials[i]
        w = np.asarray(ds.quat[t.start : t.stop], dtype=np.float64)
        rows = slice(None, None, stride)
        truth = relative_to_pelvis(w[rows])
        off = np.broadcast_to(ds.offsets[t.subject], (len(truth), 23, 3))
        end = np.broadcast_to(ds.ends[t.subject], (len(truth), 23, 3))
        for j, est in enumerate(model.predict_trial_many(w, weights, quantized=True, rows=rows)):
            total[j] += metrics.compare(est, truth, off, end, ds.frame_rate).position_summary()["mean"] * len(truth)
        frames += len(truth)
    return total, frames


def outer_measure(
    ds: Dataset, test: str, picks: dict[str, str], args: argparse.Namespace, log: Callable[[str], None]
) -> dict:
    """Outer measurements of given candidates (column → :func:`label`), no choice: with ``--prototypes``
    P > 0 each database pruned to P prototypes and ``--k-pruned`` neighbours, else the full one."""
    rest = {s for s in ds.subjects if s != test}
    out = {}
    for col, cand in picks.items():
        spec_text, w = parse_label(cand)
        k = args.k_pruned if args.prototypes else args.k
        m = build_on(ds, rest, parse_spec(spec_text), args.max_train_frames, args.config, k)
        if args.prototypes:
            m = prune(m, args.prototypes, k, args.seed)

        def predict(x: np.ndarray, m: WeightedNNSModel = m, w: FeatureWeights = w) -> np.ndarray:
            return m.predict_trial(x, w, quantized=True)

        out[col] = score_trials(predict, m.config, m.baseline, ds, trials_of(ds, {test}))
        out[col]["candidate"] = cand
        out[col]["database_bytes"] = database_bytes(m)
    size = f"{args.prototypes} prototypes" if args.prototypes else "full database"
    log(f"[{test}] outer, {size}: " + ", ".join(f"{c} {v['cm']:.2f}" for c, v in out.items()))
    return {"test": test, "outer": out}


def parse_label(text: str) -> tuple[str, FeatureWeights]:
    """Inverse of :func:`label`: ``"0.1 o=1 m=0.5"`` → ("0.1", FeatureWeights((), 0.5))."""
    parts = text.split(" ")
    if len(parts) not in (2, 3) or not parts[1].startswith("o=") or (len(parts) == 3 and not parts[2].startswith("m=")):
        raise SparseposeError(f"bad candidate label {text!r}; e.g. 'none o=1' or '0.1 o=1 m=0.5'")
    orient = () if parts[1] == "o=1" else parse_orientation(parts[1][2:])
    try:
        motion = float(parts[2][2:]) if len(parts) == 3 else 1.0
    except ValueError as exc:
        raise SparseposeError(f"bad candidate label {text!r}: {exc}") from None
    return parts[0], FeatureWeights(orient, motion)


def outer_fold(
    ds: Dataset, test: str, cands: dict[str, list[FeatureWeights]], args: argparse.Namespace, log: Callable[[str], None]
) -> dict:
    rest = [s for s in ds.subjects if s != test]
    groups = [rest[i :: args.inner_folds] for i in range(min(args.inner_folds, len(rest)))]
    sums: dict[str, float] = {}
    n = 0
    for g in groups:
        held = trials_of(ds, set(g))
        for name, ws in cands.items():
            model = build_on(ds, set(rest) - set(g), parse_spec(name), args.inner_max_train_frames, args.config, args.k)
            total, frames = inner_errors(model, ds, held, ws, args.inner_query_stride)
            for w, v in zip(ws, total, strict=True):
                sums[label(name, w)] = sums.get(label(name, w), 0.0) + float(v)
        n += frames
    inner = {key: v / n for key, v in sums.items()}
    spec, weights = min(((s, w) for s, ws in cands.items() for w in ws), key=lambda c: inner[label(*c)])
    best = label(spec, weights)
    log(f"[{test}] inner paper {inner[label(*PAPER)]:.2f}, chosen {best} {inner[best]:.2f}")
    outer: dict[str, dict] = {}
    for col, (s, w) in (("paper", PAPER), ("chosen", (spec, weights))):
        m = build_on(ds, set(rest), parse_spec(s), args.max_train_frames, args.config, args.k)

        def predict(x: np.ndarray, m: WeightedNNSModel = m, w: FeatureWeights = w) -> np.ndarray:
            return m.predict_trial(x, w, quantized=True)

        outer[col] = score_trials(predict, m.config, m.baseline, ds, trials_of(ds, {test}))
        outer[col]["candidate"] = label(s, w)
    log(
        f"[{test}] outer paper NNS {outer['paper']['cm']:.2f}, chosen {outer['chosen']['cm']:.2f}, "
        f"baseline {outer['paper']['baseline_cm']:.2f} cm"
    )
    return {"test": test, "inner_cm": inner, "chosen": best, "outer": outer}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m sparsepose.trainer.models.nns_cv", description=__doc__)
    add_fold_args(p)
    p.add_argument("--motion", default="none,0.1", help="motion specs (temporal_cv.parse_spec); none: no motion")
    p.add_argument("--orientation-weights", default="1:1,2:1,1:2", help="per-feature orientation weights")
    p.add_argument("--motion-weights", default="0.5,1,2,4")
    p.add_argument("--k", type=int, default=500)
    p.add_argument("--inner-query-stride", type=int, default=4)
    p.add_argument("--reuse", default=None, help="a finished run's JSON: remeasure its choices (e.g. --prototypes)")
    p.add_argument("--fixed", default=None, help="no choice: the paper's NNS and this candidate (a label)")
    p.add_argument("--prototypes", type=int, default=0, help="with --reuse/--fixed: prune to P prototypes (0: none)")
    p.add_argument("--k-pruned", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        orient = [parse_orientation(o) for o in args.orientation_weights.split(",") if o.strip()]
        motion_w = [float(v) for v in args.motion_weights.split(",") if v.strip()]
        specs = [s.strip() for s in args.motion.split(",") if s.strip()]
        for s in specs:
            parse_spec(s)
        cands: dict[str, list[FeatureWeights]] = {}
        for s in ["none", *[s for s in specs if s != "none"]]:
            ms = [1.0] if s == "none" else motion_w
            cands[s] = [FeatureWeights(o, m) for o in orient for m in ms]
        if args.fixed:
            spec_text, _ = parse_label(args.fixed)
            parse_spec(spec_text)
        if not any(label("none", w) == label(*PAPER) for w in cands["none"]):
            cands["none"].insert(0, FeatureWeights())
        ds = load_at_rate(args.data)
        tests = ds.subjects if args.folds is None else [s.strip() for s in args.folds.split(",")]
        for t in tests:
            ds.subject_index(t)
    except (SparseposeError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    folds: list[dict] = []
    done = {f["test"]: f for f in json.loads(Path(args.reuse).read_text())["folds"]} if args.reuse else {}

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    for t in tests:
        if args.reuse and t not in done:
            continue
        if args.reuse or args.fixed:
            chosen = done[t]["chosen"] if args.reuse else args.fixed
            fold = outer_measure(ds, t, {"paper": label(*PAPER), "chosen": chosen}, args, log)
            folds.append({**fold, "chosen": chosen})
        else:
            folds.append(outer_fold(ds, t, cands, args, log))
        Path(args.out).write_text(json.dumps({"partial": True, "folds": folds}, indent=1))  # a long run's progress
    summary = {
        "pooled_cm": {k: pooled([f["outer"][k] for f in folds]) for k in ("paper", "chosen")},
        "pooled_baseline_cm": pooled([f["outer"]["paper"] for f in folds], "baseline_cm"),
        "pooled_jitter_m_s3": {k: pooled([f["outer"][k] for f in folds], "jitter_m_s3") for k in ("paper", "chosen")},
        "pooled_truth_jitter_m_s3": pooled([f["outer"]["paper"] for f in folds], "truth_jitter_m_s3"),
    }
    write_result(p.prog, argv, args.out, folds, summary, t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
