"""Nested cross-validation of training recipes: choose augmentation steps inside the training subjects.

``python3 -m sparsepose.trainer.models.recipe_cv --data D.spd --out R.json`` runs, per outer fold
(leave one subject out), a greedy forward selection over :data:`STEPS`: starting from the paper's
training, a step is kept when it lowers the pooled joint position error of the inner folds (the
outer training subjects split into ``--inner-folds`` subject groups). The chosen recipe is then
trained on all outer training subjects and measured once on the held-out subject, next to the
paper's MLP and the fixed ``best`` learner. Every number is the quantised model (the integer scheme
emulated in float, as the firmware computes it) against the mean pose of the model's own training
data. The test subject is never seen by a choice.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import TypedDict

from sparsepose.core import dataset
from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

from ..data.preprocess import downsample
from ..evaluate.baseline import for_model
from ..evaluate.runner import evaluate, gather
from . import recipes
from .recipes import Recipe
from .train import TrainOptions, train

#: The candidate steps, tried in this order; each maps the current recipe to one with the step added.
STEPS: dict[str, Callable[[Recipe], Recipe]] = {
    "mirror": lambda r: replace(r, mirror=True),
    "tilt": lambda r: replace(r, tilt_copies=1, tilt_pitch_deg=10.0, tilt_roll_deg=3.0),
    "tilt-wide": lambda r: replace(r, tilt_copies=2, tilt_pitch_deg=20.0, tilt_roll_deg=5.0),
    "mount": lambda r: replace(r, mount_deg=3.0),
    "heading": lambda r: replace(r, heading_deg=5.0),
    "synthetic": lambda r: replace(r, synthetic=True),
}


def load_at_rate(path: str, max_rate: float = 30.0) -> Dataset:
    """A dataset down-sampled by an integer factor to at most ``max_rate`` Hz (as the experiments do)."""
    ds = dataset.load(path)
    factor = int(math.ceil(ds.frame_rate / max_rate - 1e-9))
    return downsample(ds, factor) if factor > 1 else ds


def trials_of(ds: Dataset, subjects: set[str]) -> list[int]:
    return [i for i, t in enumerate(ds.trials) if ds.subjects[t.subject] in subjects]


def frame_stride(frames: int, cap: int | None) -> int:
    """The even stride that leaves at most ``cap`` of ``frames`` training frames (1: all; None: no cap)."""
    return 1 if cap is None or frames <= cap else int(math.ceil(frames / cap))


class QuickOptions(TypedDict, total=False):
    """The :class:`TrainOptions` fields that ``--quick`` sets (keyword arguments of the options)."""

    hidden: tuple[int, ...]
    max_epochs: int
    qat_epochs: int


#: ``--quick`` (tests, CI): a tiny MLP trained for a few epochs.
QUICK: QuickOptions = {"hidden": (16, 8), "max_epochs": 3, "qat_epochs": 1}


def fit_and_score(
    ds: Dataset,
    train_subjects: set[str],
    test_subjects: set[str],
    recipe: Recipe,
    config: str,
    max_train_frames: int | None,
    extra: list[Dataset] | None = None,
    seed: int = 0,
    quick: bool = False,
) -> dict:
    """Train an MLP with ``recipe`` on ``train_subjects`` (with the ``extra`` databases mixed in, see
    :mod:`.mixing`), score it on ``test_subjects``."""
    train_ds = ds.select_trials(trials_of(ds, train_subjects))
    settings: QuickOptions = QUICK if quick else {}
    opts = TrainOptions(
        kind="mlp",
        recipe=recipe,
        seed=seed,
        frame_stride=frame_stride(train_ds.frames, max_train_frames),
        **settings,
    )
    model = train(train_ds, sensor_configuration(config), opts, mix=extra or ())
    test = trials_of(ds, test_subjects)
    data = gather(ds, test)
    err, _ = evaluate(model, data, fake_quant=True)
    base, _ = evaluate(for_model(model, ds, test).model, data)
    return {
        "cm": err.position_summary()["mean"],
        "baseline_cm": base.position_summary()["mean"],
        "frames": data.frames,
        "seconds": model.meta["training_seconds"],
    }


def inner_score(
    ds: Dataset, subjects: list[str], recipe: Recipe, args: argparse.Namespace, extra: list[Dataset] | None
) -> float:
    """Pooled (frame-weighted) position error over the inner subject-group folds."""
    groups = [subjects[i :: args.inner_folds] for i in range(min(args.inner_folds, len(subjects)))]
    total, frames = 0.0, 0
    for g in groups:
        r = fit_and_score(
            ds,
            set(subjects) - set(g),
            set(g),
            recipe,
            args.config,
            args.inner_max_train_frames,
            extra,
            args.seed,
            args.quick,
        )
        total, frames = total + r["cm"] * r["frames"], frames + r["frames"]
    return total / frames


def outer_fold(
    ds: Dataset, test: str, args: argparse.Namespace, extra: list[Dataset] | None, log: Callable[[str], None]
) -> dict:
    rest = [s for s in ds.subjects if s != test]
    recipe, steps = Recipe(), []
    if args.fixed:
        outer = {}
        for col in ("mlp",) + tuple(c for c in args.learners if c != "mlp"):
            name, plus = col.split("+")[0], col.endswith("+extra")
            outer["paper" if col == "mlp" else col] = fit_and_score(
                ds,
                set(rest),
                {test},
                recipes.resolve(name).recipe,
                args.config,
                args.max_train_frames,
                extra if plus else None,
                args.seed,
                args.quick,
            )
        log(
            f"[{test}] outer "
            + ", ".join(f"{k} {v['cm']:.2f}" for k, v in outer.items())
            + f", baseline {outer['paper']['baseline_cm']:.2f} cm"
        )
        return {"test": test, "outer": outer}
    best = inner_score(ds, rest, recipe, args, None)
    tried = [{"recipe": "paper", "inner_cm": best, "kept": True}]
    log(f"[{test}] inner paper {best:.2f} cm")
    candidates = [(name, fn) for name, fn in STEPS.items() if name in args.steps]
    use_extra = None
    for name, fn in candidates + ([("extra-data", None)] if extra is not None and "extra" in args.steps else []):
        cand = recipe if fn is None else fn(recipe)
        score = inner_score(ds, rest, cand, args, extra if fn is None else use_extra)
        kept = score < best
        tried.append({"recipe": "+" + name, "inner_cm": score, "kept": kept})
        log(f"[{test}] inner +{name} {score:.2f} cm ({'kept' if kept else 'dropped'})")
        if kept:
            best, recipe = score, cand
            steps.append(name)
            if fn is None:
                use_extra = extra
    outer = {
        "paper": fit_and_score(
            ds, set(rest), {test}, Recipe(), args.config, args.max_train_frames, None, args.seed, args.quick
        ),
        "chosen": fit_and_score(
            ds, set(rest), {test}, recipe, args.config, args.max_train_frames, use_extra, args.seed, args.quick
        ),
        "best": fit_and_score(
            ds,
            set(rest),
            {test},
            recipes.resolve("best").recipe,
            args.config,
            args.max_train_frames,
            None,
            args.seed,
            args.quick,
        ),
    }
    log(
        f"[{test}] outer paper {outer['paper']['cm']:.2f}, chosen ({'+'.join(steps) or 'paper'}) "
        f"{outer['chosen']['cm']:.2f}, best {outer['best']['cm']:.2f}, baseline {outer['paper']['baseline_cm']:.2f} cm"
    )
    return {
        "test": test,
        "inner": tried,
        "chosen_steps": steps,
        "chosen_recipe": asdict(recipe),
        "chosen_extra_data": use_extra is not None,
        "outer": outer,
    }


def pooled(folds: list[dict], key: str, field: str = "cm") -> float:
    num = sum(f["outer"][key][field] * f["outer"][key]["frames"] for f in folds)
    return num / sum(f["outer"][key]["frames"] for f in folds)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m sparsepose.trainer.models.recipe_cv", description=__doc__)
    p.add_argument("--data", required=True)
    p.add_argument(
        "--extra",
        action="append",
        default=[],
        help="a dataset for the 'extra' step, added to the training sets (never tested; repeatable)",
    )
    p.add_argument("--config", default="D")
    p.add_argument("--steps", default="mirror,tilt,mount,heading", help="candidate steps, in order (and 'extra')")
    p.add_argument("--inner-folds", type=int, default=3)
    p.add_argument("--max-folds", type=int, default=None, help="only the first N outer folds")
    p.add_argument("--max-train-frames", type=int, default=20_000)
    p.add_argument("--inner-max-train-frames", type=int, default=8_000)
    p.add_argument(
        "--fixed",
        action="store_true",
        help="no selection: only the paper's MLP and the `best` learner on the outer folds",
    )
    p.add_argument("--quick", action="store_true", help="a tiny MLP for a few epochs (tests)")
    p.add_argument(
        "--learners",
        default="mlp,best",
        help="--fixed: the learners to measure; NAME+extra mixes the --extra datasets in",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="results JSON")
    args = p.parse_args(argv)
    args.steps = tuple(s.strip() for s in args.steps.split(",") if s.strip())
    args.learners = tuple(s.strip() for s in args.learners.split(",") if s.strip())
    try:
        unknown = [s for s in args.steps if s not in STEPS and s != "extra"]
        if unknown:
            raise SparseposeError(f"unknown step(s) {', '.join(unknown)}; steps are {', '.join(STEPS)}, extra")
        ds = load_at_rate(args.data)
        for col in args.learners:
            recipes.resolve(col.removesuffix("+extra"))
        extra = [load_at_rate(e) for e in args.extra] or None
        t0 = time.perf_counter()
        folds = []
        for test in ds.subjects[: args.max_folds]:
            folds.append(outer_fold(ds, test, args, extra, lambda m: print(m, file=sys.stderr, flush=True)))
    except SparseposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result = {
        "command": "python3 -m sparsepose.trainer.models.recipe_cv " + " ".join(sys.argv[1:]),
        "data": args.data,
        "extra": args.extra,
        "config": args.config,
        "folds": folds,
        "pooled_cm": {k: pooled(folds, k) for k in folds[0]["outer"]},
        "pooled_baseline_cm": pooled(folds, "paper", "baseline_cm"),
        "seconds": time.perf_counter() - t0,
    }
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps({k: result[k] for k in ("pooled_cm", "pooled_baseline_cm", "seconds")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
