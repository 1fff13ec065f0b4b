"""``sparsepose eval MODEL --data DATASET`` and ``sparsepose experiment NAME --data DATASET --out DIR``."""

from __future__ import annotations

import argparse
import json
import shlex
import sys

from sparsepose import cliopts
from sparsepose.cliopts import not_here, renamed
from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError

from .experiments.registry import EXPERIMENTS, OPTIONS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="joint position/angle errors of a trained model on a dataset")
    p.add_argument("model", help="model file (.spz) from `sparsepose train`")
    p.add_argument("--data", required=True, help="dataset file (.spd)")
    p.add_argument("--subject", action="append", default=None,
                   help="evaluate only this subject's trials (repeatable; default: all)")  # fmt: skip
    p.add_argument(
        "--config",
        default=None,
        help="refuse a model trained for another sensor configuration than this (A..F or a list)",
    )
    p.add_argument("--max-frames", type=cliargs.positive_int(), default=None, help="evaluate at most this many frames")
    p.add_argument(
        "--noise-heading-deg",
        type=cliargs.non_negative(),
        default=0.0,
        metavar="X",
        help="Gaussian heading noise of X degrees on the test inputs",
    )
    renamed(p, "--noise-heading", "--noise-heading-deg")
    cliopts.smoother_options(
        p, "apply the causal output smoother (≤ 1 frame latency; the device's with `stream --smooth`, in float)"
    )
    p.add_argument("--fake-quant", action="store_true", help="evaluate the integer scheme emulated in float")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_eval)

    _register_experiment(sub)


def _load_data(path: str, max_rate: float | None = None):  # noqa: ANN202
    """The dataset, down-sampled to at most ``max_rate`` Hz: as every experiment worker loads it."""
    from .experiments.data import load

    return load(path, max_rate)


def _untracked_segments(ds, segments: tuple[str, ...]) -> list[str]:  # noqa: ANN001
    """Sensed segments the dataset declares untracked (``meta['untracked_segments']``, set by importers)."""
    untracked = set(ds.meta.get("untracked_segments", []) or [])
    return [s for s in segments if s in untracked]


def _eval(args: argparse.Namespace) -> int:
    from sparsepose.core.body import sensor_configuration
    from sparsepose.core.modelfile import load_model

    from ..data.sensors import NoiseModel
    from .baseline import for_model
    from .runner import evaluate, gather, report_block
    from .smoothing import ALPHA_MIN_BOUND

    model = load_model(args.model, expect_config=args.config)
    ds = _load_data(args.data)
    sensor_configuration(",".join(model.config.segments))  # the model's segments exist in the body model
    missing = _untracked_segments(ds, model.config.segments)
    if missing:
        raise SparseposeError(
            f"{args.model} needs sensors on {', '.join(missing)}, which {args.data} does not track "
            f"(its rig leaves them fixed); use a model of another configuration"
        )
    if args.subject:
        idx = {ds.subject_index(s) for s in args.subject}
        test = [i for i, t in enumerate(ds.trials) if t.subject in idx]
        if not test:
            raise SparseposeError(f"subject(s) {', '.join(args.subject)} have no trials in {args.data}")
    else:
        test = list(range(len(ds.trials)))
    trained_on = set(model.meta.get("training_subjects", []))
    tested = {ds.subjects[ds.trials[i].subject] for i in test}
    data = gather(ds, test, args.max_frames)
    noise = NoiseModel(heading_deg=args.noise_heading_deg) if args.noise_heading_deg > 0 else None
    stages = cliopts.smoother_stages(args)
    smooth = {"alpha_min": ALPHA_MIN_BOUND, "stages": stages} if stages else None
    err, _ = evaluate(model, data, noise=noise, smooth=smooth, fake_quant=args.fake_quant)
    # The mean-pose baseline: the model's own training mean (older files: fitted on --data, with a warning).
    base = for_model(model, ds, test, args.model)
    for warning in base.warnings:
        print(warning, file=sys.stderr)
    base_err, _ = evaluate(base.model, data)
    out = {
        "model": args.model,
        "content_hash": model.content_hash,
        "kind": model.kind,
        "config": model.config.to_json(),
        "data": args.data,
        "frame_rate": ds.frame_rate,
        "subjects": sorted(tested),
        "trials": len(data.trials),
        **report_block(err, base_err),
        "baseline_trained_on": base.fitted_on,
        "baseline_source": base.source,
        "subjects_seen_in_training": sorted(tested & trained_on),
        "noise_heading_deg": args.noise_heading_deg,
        "smoothed": bool(stages),
        "smoother_stages": stages,
        "fake_quant": bool(args.fake_quant),
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    pos, ang = out["joint_position_error_cm"], out["joint_angle_error_deg"]
    print(f"{args.model} ({model.kind}, configuration {model.config.name}) on {args.data}: {out['frames']} frames "
          f"of {', '.join(out['subjects'])}")  # fmt: skip
    print(f"  joint position error {pos['mean']:.2f} cm, joint angle error {ang['mean']:.2f} deg "
          f"(flexion/extension {ang['flexion_extension_mean']:.2f} deg), jitter {out['jitter']['estimate_m_s3']:.1f} "
          f"m/s³ (truth {out['jitter']['truth_m_s3']:.1f})")  # fmt: skip
    b = out["baseline"]
    source = "the model's training data" if base.source == "model" else f"{args.data}"
    print(f"  mean-pose baseline: {b['joint_position_error_cm']['mean']:.2f} cm, "
          f"{b['joint_angle_error_deg']['mean']:.2f} deg (fitted on {source}: "
          f"{', '.join(base.fitted_on)})")  # fmt: skip
    if out["subjects_seen_in_training"]:
        print(f"  note: {', '.join(out['subjects_seen_in_training'])} were in the training data", file=sys.stderr)
    return 0


def _register_experiment(sub: argparse._SubParsersAction) -> None:
    """``sparsepose experiment NAME``: one subcommand per registry record, with the options it takes."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--data", required=True, help="dataset file (.spd)")
    common.add_argument("--out", required=True, help="output folder (must be empty or new unless --force)")
    common.add_argument("--quick", action="store_true", help="small and fast (CI): 2 folds, few epochs, small k")
    common.add_argument("--force", action="store_true", help="write into a non-empty output folder")
    common.add_argument("--config", default=None, help="sensor configuration A..F or a segment list (default D)")
    common.add_argument("--learners", type=cliargs.name_list(), default=None,
                        help="comma-separated: mlp,nns (default both)")  # fmt: skip
    common.add_argument("--epochs", type=cliargs.positive_int(), default=None,
                        help="MLP maximum epochs (early stopping still applies)")  # fmt: skip
    common.add_argument(
        "--qat-epochs", type=cliargs.non_negative_int(), default=None, help="MLP quantisation-aware fine-tuning epochs"
    )
    common.add_argument("--hidden", type=cliargs.size_list(), default=None,
                        help="MLP hidden layer sizes, e.g. 250,100")  # fmt: skip
    common.add_argument("--k", type=cliargs.positive_int(), default=None, help="NNS neighbours")
    common.add_argument("--max-train-frames", type=cliargs.positive_int(), default=None,
                        help="thin each fold's training frames to this")  # fmt: skip
    common.add_argument(
        "--max-seconds",
        type=cliargs.positive(),
        default=None,
        help="cap each MLP half's training at this many seconds (early stopping still applies)",
    )
    common.add_argument("--max-test-frames", type=cliargs.positive_int(), default=None,
                        help="cap each fold's test frames")  # fmt: skip
    common.add_argument(
        "--max-rate",
        type=cliargs.positive(),
        default=30.0,
        help="downsample the dataset by an integer factor to at most this rate in Hz (default 30)",
    )
    common.add_argument(
        "--cache",
        default=None,
        help="folder of trained models shared between experiments (same data, settings and code)",
    )
    common.add_argument(
        "--seed",
        type=cliargs.non_negative_int(),
        default=None,
        help="seed of the learners, the test noise and CV folds",
    )
    common.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    common.add_argument("--executor", default="local", metavar="SPEC",
                        help="where the tasks (fold x condition x learner) run: local (this process, default), "
                        "local:N (N worker processes) or dask://HOST:PORT (a Dask scheduler; workers need "
                        "--data and --cache at the same paths); results are the same on each")  # fmt: skip
    renamed(common, "--augment-heading", "--augment-heading-deg")

    p = sub.add_parser("experiment", help="run one evaluation experiment: results.json, report.md and plots",
                       description="Run one experiment of the paper (or beyond it) and write results.json, "
                       "report.md and its plots into --out. `sparsepose experiment NAME --help` lists the "
                       "options of one.")  # fmt: skip
    names = p.add_subparsers(dest="name", metavar="NAME", required=True, title="experiments")
    for e in EXPERIMENTS.values():
        ep = names.add_parser(e.name, parents=[common], help=e.title, description=e.title)
        takes = [OPTIONS[key].flag for key in e.options]
        for key, o in OPTIONS.items():
            if key in e.options:
                ep.add_argument(o.flag, dest=o.setting, type=o.parse, default=None, metavar=o.metavar, help=o.help)
            else:
                not_here(ep, o.flag, f"does not apply to the {e.name} experiment (its own options: "
                         f"{', '.join(takes) or 'none'})")  # fmt: skip
        ep.set_defaults(func=_experiment)


def _experiment(args: argparse.Namespace) -> int:
    from .executors.registry import make
    from .experiments.data import DataRef
    from .experiments.driver import run
    from .experiments.settings import Settings

    learn = {
        "epochs": args.epochs,
        "qat_epochs": args.qat_epochs,
        "hidden": args.hidden,
        "k": args.k,
        "max_train_frames": args.max_train_frames,
        "max_seconds": args.max_seconds,
        "seed": args.seed,
    }
    own = {key: getattr(args, OPTIONS[key].setting) for key in EXPERIMENTS[args.name].options}
    s = Settings.make(
        quick=args.quick, learn=learn, config=args.config, learners=args.learners,
        max_test_frames=args.max_test_frames, seed=args.seed, cache_dir=args.cache, **own,
    )  # fmt: skip
    if not args.quiet:
        s.progress = lambda msg: print(msg, file=sys.stderr, flush=True)
    if not args.executor.startswith("dask:"):
        make(args.executor).close()  # a malformed spec fails before the dataset is read
    ds = _load_data(args.data, args.max_rate)
    command = (
        "sparsepose " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        if sys.argv[1:2] == ["experiment"]
        else f"sparsepose experiment {args.name} --data {args.data} --out {args.out}"
    )
    results = run(args.name, ds, args.out, s, force=args.force, command=command,
                  dataset_info={"path": args.data, "rate_used_hz": ds.frame_rate}, executor=args.executor,
                  data=DataRef.of_file(args.data, args.max_rate))  # fmt: skip
    print(f"wrote {args.out}/results.json, report.md and {len(results['plots'])} plots: joint position error "
          f"{results['joint_position_error_cm']['mean']:.2f} cm (mean-pose baseline "
          f"{results['baseline']['joint_position_error_cm']['mean']:.2f} cm)")  # fmt: skip
    return 0
