"""What the stream output smoother does to accuracy and jitter on unseen people, in float and in integers.

    python bench/smooth_accuracy.py --data /tmp/acc/cmu.spd --combos "mlp+nns:p768:k20,mlp" \
        [--cache /tmp/acc/ens/cache] [--out R.json]

For each combination (or single member) of ``trainer/models/ensemble_cv.py`` (its syntax; the members'
quantised predictions of every held-out subject come from that tool's cache, and are trained when
missing), per leave-one-subject-out fold: the raw estimates; the float one-euro filter of
``trainer/evaluate/smoothing.py`` (its defaults are the device's constants); and the device's
integer filter (``codegen/golden_smooth.py``, bit-exact with ``firmware/src/sp_smooth.c``) run on the
estimates rounded to Q14, each trial a fresh stream at the recording's rate. Scored by
``ensemble_cv.score`` (joint position error with the subject's own offsets, jitter, the recording's
jitter). A combination is averaged with equal weights, as ``ensemble_cv``; ``mlp+nns:p768:k20`` is
the ``best`` learner (``mlp+nns``). Nothing is chosen here: the smoother's constants were fixed
before (the float filter's defaults since the cmu-beyond experiment).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sparsepose.codegen import golden
from sparsepose.codegen.golden_smooth import smooth_stream
from sparsepose.core.body import sensor_configuration
from sparsepose.core.quantisation import quantize_q14
from sparsepose.trainer.evaluate.runner import estimated_columns
from sparsepose.trainer.evaluate.smoothing import smooth_sequence
from sparsepose.trainer.models import ensemble_cv as E
from sparsepose.trainer.models.recipe_cv import load_at_rate, trials_of
from sparsepose.trainer.models.temporal_cv import add_fold_args, pooled

VARIANTS = ("raw", "float smoother", "device smoother")


def variants(est: np.ndarray, bounds: np.ndarray, rate: float, cols: list[int]) -> dict[str, np.ndarray]:
    """The three estimates of one fold's trials (concatenated; ``bounds`` the trial edges)."""
    segs = list(zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True))
    flt = smooth_sequence(est, rate, segs, cols).astype(np.float32)
    q14 = golden.canonical(quantize_q14(np.asarray(est, dtype=np.float64)))
    ints = np.concatenate([smooth_stream(q14[a:b], int(round(rate)), tuple(cols)) for a, b in segs])
    return {"raw": est, "float smoother": flt, "device smoother": (ints / 16384.0).astype(np.float32)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python bench/smooth_accuracy.py", description=__doc__)
    add_fold_args(p)
    p.add_argument("--combos", default="mlp+nns:p768:k20", help="comma-separated ensemble_cv members/combinations")
    p.add_argument("--cache", default="/tmp/acc/ens/cache")
    p.add_argument("--quick", action="store_true", help="tiny MLPs (tests)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    ds = load_at_rate(args.data)
    cfg = sensor_configuration(args.config)
    cache = E.PredictionCache(ds, args, lambda m: print(m, file=sys.stderr))
    cols = estimated_columns(cfg)
    tests = ds.subjects if args.folds is None else [s.strip() for s in args.folds.split(",")]
    result: dict[str, dict] = {}
    for text in (c.strip() for c in args.combos.split(",") if c.strip()):
        members = E.parse_combo(text) if "+" in text else (E.parse_member(text),)
        rows: dict[str, list[dict]] = {v: [] for v in VARIANTS}
        for test in tests:
            rest, trials = set(ds.subjects) - {test}, trials_of(ds, {test})
            preds = [cache.get(m, rest, {test}, args.max_train_frames) for m in members]
            pred = preds[0] if len(preds) == 1 else E.combined(preds, [1 / len(preds)] * len(preds))
            bounds = np.cumsum([0] + [ds.trials[i].frames for i in trials])
            for name, est in variants(pred.est, bounds, ds.frame_rate, cols).items():
                rows[name].append({"test": test, **E.score(est, pred.mean_rel, cfg, ds, trials)})
        result[text] = {
            name: {
                "pooled_cm": pooled(r),
                "pooled_jitter_m_s3": pooled(r, "jitter_m_s3"),
                "truth_jitter_m_s3": pooled(r, "truth_jitter_m_s3"),
                "folds_cm": {row["test"]: row["cm"] for row in r},
            }
            for name, r in rows.items()
        }
        for name, v in result[text].items():
            folds = " ".join(f"{c:.2f}" for c in v["folds_cm"].values())
            print(
                f"{text:24s} {name:16s} {v['pooled_cm']:6.2f} cm  jitter {v['pooled_jitter_m_s3']:5.0f} m/s^3 "
                f"(recording {v['truth_jitter_m_s3']:.0f})  folds {folds}"
            )
    if args.out:
        Path(args.out).write_text(json.dumps({"command": " ".join(sys.argv), "results": result}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
