"""Nested cross-validation of the NNS's recipes: pelvis inclination, tilted copies, fitted outputs, motion.

``python3 -m sparsepose.trainer.models.nns_recipe_cv --data D.spd --out R.json`` measures, per outer
fold (leave one subject out), the NNS learner of ``sparsepose train`` (``--prototypes P --k 20``,
quantised: ``evaluate(..., fake_quant=True)``) with the candidate recipes, each ``paper`` (the
paper's features: the half's limb orientations relative to the pelvis) or steps joined by ``+``:

* ``incl`` — the pelvis inclination as one more feature (``--pelvis-inclination``:
  ``q_z(−yaw) ⊗ q_pelvis``, the pelvis's tilt against gravity without its heading);
* ``tN`` — N copies of the training frames with the pelvis tilted (pitch σ 10°, roll σ 3°) added to
  the database before pruning (``--nns-tilt-copies N``);
* ``fX`` — the prototypes' outputs fitted to the database with ridge λ = X (``--nns-fit-ridge X``,
  :mod:`.fitted_outputs`);
* ``fauto`` — the same with λ chosen on held-out training subjects (the learners' ``--nns-fit-ridge auto``);
  ``sX`` — the fit also matches the recording's frame-to-frame change with weight μ = X; ``nocap`` —
  fitted outputs not bounded to 25° from their cluster means (as first measured);
* ``gN`` — (with ``fX``/``fauto``) the prototype inputs tuned through eqs. 1–3 for N passes, then the
  outputs refitted (:mod:`.tuned_prototypes`; research, measured not to help);
* ``mX`` — each input sensor's rotation over the last X s as features (the ``nns-motion`` learner
  with ``--motion-delta X``; with ``tN`` the past frames carry their frame's tilt),

e.g. ``t2+incl`` (the ``nns-tilt`` learner) or ``t2+incl+f1+m0.1``,
and chooses one per outer fold by the pooled error of the **inner** folds (the outer training
subjects in ``--inner-folds`` groups, each held out in turn, the NNS built on the others with at
most ``--inner-max-train-frames`` frames), then measures the choice once on the held-out subject.
``--outer-all`` also measures every candidate on the outer folds (for the table; no choice reads
them); ``--fixed C`` skips the inner folds and measures ``paper`` and ``C`` on the outer folds (a
recipe fixed beforehand). ``--smooth`` adds each outer score after the causal output smoother the
device runs on a ``stream --smooth`` (the float filter, :mod:`..evaluate.smoothing`, whose defaults
are the device's constants) as ``smoothed``, and after its two filters in series (``stream
--smooth-stages 2``) as ``smoothed2``.

Why these steps: a subject whose pelvis sits tilted unlike the training subjects' (CMU 005, ~22°
forward) is outside the database, and the paper's pelvis-relative features cannot tell a tilted
pelvis from a bent trunk; the inclination says how the pelvis is tilted, the copies put tilted
pelvises into the database. The fit undoes the blur of averaging k prototypes; the motion features
tell poses apart that look alike but move differently. All are inputs, training data or table values
of the existing ``nns`` model format, so the firmware runs the chosen recipe unchanged.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

from ..evaluate.runner import estimated_columns, evaluate, gather
from ..evaluate.smoothing import smooth_sequence
from . import fitted_outputs
from .ensemble_cv import score
from .recipe_cv import frame_stride, load_at_rate, trials_of
from .temporal_cv import add_fold_args, pooled, write_result
from .train import TrainOptions, train


@dataclass(frozen=True)
class Candidate:
    """One recipe: the pelvis inclination, tilted copies, the output fit's λ, motion Δ (s)."""

    inclination: bool = False
    tilt_copies: int = 0
    fit_ridge: float | str | None = None
    motion_delta_s: float | None = None
    fit_smooth: float = 0.0
    fit_bounded: bool = True
    tune_epochs: int = 0


#: the candidates of a run without --candidates
DEFAULT_CANDIDATES = ("paper", "incl", "t1", "t1+incl")


def candidate(name: str) -> Candidate:
    """``paper``, or steps joined by ``+``: ``incl``, ``tN`` (N tilted copies), ``fX`` (outputs
    fitted with ridge λ = X, :mod:`.fitted_outputs`), ``mX`` (motion features over Δ = X s)."""
    if name == "paper":
        return Candidate()
    c = Candidate()
    for step in name.split("+"):
        try:
            if step == "incl":
                c = replace(c, inclination=True)
            elif step[:1] == "t" and int(step[1:]) > 0:
                c = replace(c, tilt_copies=int(step[1:]))
            elif step == "fauto":
                c = replace(c, fit_ridge="auto")
            elif step[:1] == "f" and float(step[1:]) > 0:
                c = replace(c, fit_ridge=float(step[1:]))
            elif step == "nocap":
                c = replace(c, fit_bounded=False)
            elif step[:1] == "s" and float(step[1:]) > 0:
                c = replace(c, fit_smooth=float(step[1:]))
            elif step[:1] == "g" and int(step[1:]) > 0:
                c = replace(c, tune_epochs=int(step[1:]))
            elif step[:1] == "m" and float(step[1:]) > 0:
                c = replace(c, motion_delta_s=float(step[1:]))
            else:
                raise ValueError(step)
        except ValueError:
            raise SparseposeError(
                f"candidate {name!r}: step {step!r} is not incl, tN, gN (N ≥ 1), fX, fauto, sX, nocap or mX (X > 0)"
            ) from None
    return c


def fit_score(
    ds: Dataset, train_subjects: set[str], test_subjects: set[str], cand: str, cap: int, a: argparse.Namespace
) -> dict:
    """Build candidate ``cand`` on ``train_subjects`` (≤ ``cap`` frames) and score it on ``test_subjects``."""
    c = candidate(cand)
    cfg = sensor_configuration(a.config)
    part = ds.select_trials(trials_of(ds, train_subjects))
    opts = TrainOptions(
        kind="nns" if c.motion_delta_s is None else "nns-motion",
        prototypes=a.prototypes,
        k=a.k,
        pelvis_inclination=c.inclination,
        nns_tilt_copies=c.tilt_copies,
        nns_fit_ridge=c.fit_ridge,
        nns_fit_smooth=c.fit_smooth,
        nns_fit_max_move_deg=fitted_outputs.MAX_MOVE_DEG if c.fit_bounded else None,
        motion_delta_s=c.motion_delta_s,
        nns_tune_epochs=c.tune_epochs,
        frame_stride=frame_stride(part.frames, cap),
        seed=a.seed,
    )
    model = train(part, cfg, opts)
    test = trials_of(ds, test_subjects)
    data = gather(ds, test)
    est = evaluate(model, data, fake_quant=True)[1].astype(np.float32)
    if model.baseline is None:
        raise SparseposeError("the NNS model has no stored mean pose")
    out = score(est, model.baseline.rel, cfg, ds, test)
    if getattr(a, "smooth", False):
        for key, stages in (("smoothed", 1), ("smoothed2", 2)):
            smoothed = smooth_sequence(est, data.frame_rate, data.segments, estimated_columns(cfg), stages)
            out[key] = score(smoothed.astype(np.float32), model.baseline.rel, cfg, ds, test)
    return out


def outer_fold(ds: Dataset, test: str, a: argparse.Namespace, log: Callable[[str], None]) -> dict:
    rest = [s for s in ds.subjects if s != test]
    if a.fixed is not None:
        outer = {c: fit_score(ds, set(rest), {test}, c, a.max_train_frames, a) for c in sorted({"paper", a.fixed})}
        log(f"[{test}] outer " + ", ".join(f"{c} {v['cm']:.2f}" for c, v in outer.items()))
        return {"test": test, "inner_cm": {}, "chosen": a.fixed, "outer": outer}
    groups = [rest[i :: a.inner_folds] for i in range(min(a.inner_folds, len(rest)))]
    inner = {
        c: pooled([fit_score(ds, set(rest) - set(g), set(g), c, a.inner_max_train_frames, a) for g in groups])
        for c in a.candidates
    }
    chosen = min(a.candidates, key=lambda c: inner[c])
    measured = a.candidates if a.outer_all else sorted({"paper", chosen})
    outer = {c: fit_score(ds, set(rest), {test}, c, a.max_train_frames, a) for c in measured}
    outer["nested"] = {**outer[chosen], "choice": chosen}
    log(
        f"[{test}] inner "
        + ", ".join(f"{c} {v:.2f}" for c, v in inner.items())
        + f"; chosen {chosen}; outer "
        + ", ".join(f"{c} {v['cm']:.2f}" for c, v in outer.items())
    )
    return {"test": test, "inner_cm": inner, "chosen": chosen, "outer": outer}


def summarise(folds: list[dict]) -> dict:
    cols = [k for k in folds[0]["outer"] if all(k in f["outer"] for f in folds)]
    out: dict = {"pooled_cm": {k: pooled([f["outer"][k] for f in folds]) for k in cols}}
    for key in ("smoothed", "smoothed2"):
        have = [k for k in cols if all(key in f["outer"][k] for f in folds)]
        out[f"{key}_pooled_cm"] = {k: pooled([f["outer"][k][key] for f in folds]) for k in have}
        out[f"{key}_pooled_jitter_m_s3"] = {k: pooled([f["outer"][k][key] for f in folds], "jitter_m_s3") for k in have}
    return out | {
        "pooled_jitter_m_s3": {k: pooled([f["outer"][k] for f in folds], "jitter_m_s3") for k in cols},
        "folds_lower_than_paper": {
            k: sum(f["outer"][k]["cm"] < f["outer"]["paper"]["cm"] for f in folds) for k in cols if k != "paper"
        },
        "chosen": {f["test"]: f["chosen"] for f in folds},
        "pooled_baseline_cm": pooled([f["outer"]["paper"] for f in folds], "baseline_cm"),
        "pooled_truth_jitter_m_s3": pooled([f["outer"]["paper"] for f in folds], "truth_jitter_m_s3"),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m sparsepose.trainer.models.nns_recipe_cv", description=__doc__)
    add_fold_args(p)
    p.add_argument(
        "--candidates",
        default=",".join(DEFAULT_CANDIDATES),
        help="paper, or steps joined by +: incl, tN, fX, fauto, sX, gN, mX (e.g. t2+incl+f1)",
    )
    p.add_argument("--prototypes", type=int, default=1024, help="k-means prototypes per half (default 1024)")
    p.add_argument("--k", type=int, default=20)
    p.add_argument("--seed", type=int, default=0, help="k-means and tilt seed")
    p.add_argument("--outer-all", action="store_true", help="measure every candidate on the outer folds too")
    p.add_argument("--fixed", default=None, help="no inner folds: measure paper and this candidate (a fixed recipe)")
    p.add_argument("--smooth", action="store_true", help="also score the outer folds after the output smoother")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    try:
        args.candidates = [c.strip() for c in args.candidates.split(",") if c.strip()]
        for c in [*args.candidates, *([args.fixed] if args.fixed is not None else [])]:
            candidate(c)
        if "paper" not in args.candidates:
            raise SparseposeError("--candidates must include paper (the reference of every table)")
        ds = load_at_rate(args.data)
        tests = ds.subjects if args.folds is None else [s.strip() for s in args.folds.split(",")]
        for s in tests:
            ds.subject_index(s)
        t0 = time.perf_counter()
        folds = [outer_fold(ds, t, args, log) for t in tests]
    except (SparseposeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_result(p.prog, argv, args.out, folds, summarise(folds), t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
