"""``sparsepose train`` and ``sparsepose export-onnx`` (the learners)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sparsepose.cliopts import deprecated_alias, joined
from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError

from .models.recipes import describe, learner_names, resolve

HIGH_RATE_HZ = 100.0
#: The learners of ``train --learner`` (``--model`` is its deprecated old spelling): models/recipes.py.
LEARNERS = learner_names()


def register(sub: argparse._SubParsersAction) -> None:
    """Add this area's subcommands to the ``sparsepose`` parser."""
    p = sub.add_parser(
        "train",
        help="train an MLP or NNS pose model on a movement database",
        epilog="Progress bars go to stderr when it is a terminal. The MLP trains with one torch "
        "thread; set SPARSEPOSE_TORCH_THREADS=N for N.",
    )
    p.add_argument("--data", required=True, help="dataset file (.spd)")
    p.add_argument("--learner", choices=LEARNERS, default=None, help=f"required; {describe()}")
    deprecated_alias(p, "--model", "--learner", dest="learner", choices=LEARNERS)
    p.add_argument("--config", required=True, help="sensor configuration A..F or a comma-separated segment list")
    p.add_argument(
        "--exclude-subject",
        action="append",
        default=[],
        metavar="S",
        help="leave this subject out of training (repeatable)",
    )
    p.add_argument(
        "--prototypes",
        type=cliargs.positive_int(),
        default=None,
        metavar="P",
        help="NNS: prune the database to P prototypes",
    )
    p.add_argument("--prototype-method", default="kmeans", choices=("kmeans", "fps"), help="NNS pruning method")
    p.add_argument(
        "--prototype-output",
        default="mean",
        choices=("mean", "medoid"),
        help="NNS pruning: prototype = cluster mean or medoid frame",
    )
    p.add_argument(
        "--k",
        type=cliargs.positive_int(),
        default=None,
        help="NNS neighbours (default: 500, or 20 with --prototypes; clipped to P)",
    )
    p.add_argument(
        "--motion-delta",
        type=cliargs.positive(1.0),
        default=None,
        metavar="S",
        help="nns-motion (and the NNS member of mlp+nns): the motion features' Δ in seconds (nns-motion's "
        "default 0.1; max(1, round(Δ·rate)) frames)",
    )
    p.add_argument(
        "--alpha",
        type=cliargs.probability(),
        default=None,
        metavar="A",
        help="mlp+nns: the MLP member's weight α in [0, 1], the NNS's 1 − α (default 0.5)",
    )
    p.add_argument(
        "--nns-tilt-copies",
        type=cliargs.non_negative_int(16),
        default=0,
        metavar="N",
        help="nns learners and the NNS member of mlp+nns: add N copies of the training frames with the pelvis "
        "tilted (pitch σ 10°, roll σ 3°; motion features: the frame Δ earlier tilted alike) to the NNS's "
        "database before pruning; the model and the MLP member stay as they are (default: the learner's)",
    )
    p.add_argument(
        "--nns-fit-ridge",
        type=_ridge,
        default=None,
        metavar="L|auto",
        help="pruned nns learners and the NNS member of mlp+nns: fit the prototypes' outputs to the database "
        "by least squares with ridge λ = L towards the cluster means; auto: λ chosen on held-out training "
        "subjects (default: the learner's; none for nns)",
    )
    p.add_argument("--hidden", default="250,100", help="MLP hidden layer sizes (default: %(default)s)")
    p.add_argument(
        "--epochs", type=cliargs.positive_int(), default=1000, help="MLP maximum float epochs (default: %(default)s)"
    )
    p.add_argument(
        "--qat-epochs",
        type=cliargs.non_negative_int(),
        default=100,
        help="MLP maximum QAT epochs (default: %(default)s)",
    )
    p.add_argument("--no-qat", action="store_true", help="MLP: skip quantisation-aware fine-tuning")
    p.add_argument("--max-seconds", type=cliargs.positive(), default=None, help="MLP: wall-clock cap per body half")
    p.add_argument("--pelvis-inclination", action="store_true", help="add the pelvis inclination as an input")
    p.add_argument(
        "--augment-heading-deg",
        type=cliargs.non_negative(180.0),
        default=0.0,
        metavar="X",
        help="MLP: train with Gaussian heading noise of X degrees on the sensor inputs",
    )
    p.add_argument(
        "--mix",
        action="append",
        default=[],
        metavar="FILE",
        help="mix this dataset's frames into training (all its subjects, whole trials up to 8000 "
        "frames; repeatable): e.g. another rig's recordings for mlp-mix",
    )
    p.add_argument("--seed", type=cliargs.non_negative_int(), default=0)
    p.add_argument("--out", required=True, help="output model file (.spz)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(func=_train)

    p = sub.add_parser("export-onnx", help="export a trained MLP model to ONNX (one graph per body half)")
    p.add_argument("model", help="model file (.spz)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="overwrite existing files in the folder")
    p.set_defaults(func=_export_onnx)


def _ridge(text: str) -> float | str:
    """``--nns-fit-ridge``: ``auto`` or a positive λ."""
    return "auto" if text.strip().lower() == "auto" else cliargs.positive(1e6)(text)


def parse_hidden(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        sizes = ()
    if not sizes or any(s < 1 for s in sizes):
        raise SparseposeError(f"--hidden {text!r}: give positive layer sizes separated by commas, e.g. 250,100")
    return sizes


def _tqdm_progress_class() -> type:
    """The tqdm-backed :class:`~.models.progress.Progress` (built on use: keeps tqdm and the models
    out of ``--help``'s start-up)."""
    from tqdm import tqdm

    from .models.progress import Progress

    class TqdmProgress(Progress):
        """One tqdm bar per training stage on stderr (hidden when stderr is not a terminal)."""

        def __init__(self) -> None:
            self.bar = None

        def stage(self, name: str, total: int | None = None, unit: str = "it") -> None:
            self.close()
            self.bar = tqdm(
                desc=name, total=total, unit=unit, file=sys.stderr, disable=None, leave=False, dynamic_ncols=True
            )

        def step(self, postfix: str = "", n: int = 1) -> None:
            if self.bar is not None:
                if postfix:
                    self.bar.set_postfix_str(postfix, refresh=False)
                self.bar.update(n)

        def close(self) -> None:
            if self.bar is not None:
                self.bar.close()
                self.bar = None

        def __enter__(self) -> TqdmProgress:
            return self

        def __exit__(self, *exc: object) -> None:
            self.close()

    return TqdmProgress


def _train(args: argparse.Namespace) -> int:
    from sparsepose.core.body import sensor_configuration
    from sparsepose.core.dataset import load
    from sparsepose.core.fileio import check_writable
    from sparsepose.core.modelfile import save_model

    from .models.progress import torch_threads
    from .models.train import TrainOptions, train

    TqdmProgress = _tqdm_progress_class()
    torch_threads()  # a bad $SPARSEPOSE_TORCH_THREADS fails here, before the data is read

    if args.learner is None:
        raise SparseposeError(f"train needs --learner {joined(LEARNERS)}")
    out = Path(args.out)
    check_writable(out, args.force)
    config = sensor_configuration(args.config)
    hidden = parse_hidden(args.hidden)
    for name, value in (("--epochs", args.epochs), ("--k", args.k)):
        if value is not None and value < 1:
            raise SparseposeError(f"{name} must be at least 1, not {value}")
    if args.prototypes is not None and resolve(args.learner).kind not in ("nns", "mlp+nns"):
        raise SparseposeError(
            "--prototypes applies to the nns learners only (nns, nns-motion and the NNS member of mlp+nns)"
        )
    if args.augment_heading_deg < 0:
        raise SparseposeError(f"--augment-heading-deg must not be negative, not {args.augment_heading_deg}")
    ds = load(args.data)
    if ds.frame_rate > HIGH_RATE_HZ:
        print(
            f"hint: {args.data} is at {ds.frame_rate:g} Hz; adjacent poses are nearly identical. The paper "
            "down-sampled 240 Hz by 10 (`sparsepose data synth --downsample 10`).",
            file=sys.stderr,
        )
    for s in args.exclude_subject:
        ds.subject_index(s)  # names the existing subjects when it is unknown
    opts = TrainOptions(
        kind=args.learner,
        pelvis_inclination=args.pelvis_inclination,
        exclude_subjects=tuple(args.exclude_subject),
        hidden=hidden,
        max_epochs=args.epochs,
        qat=not args.no_qat,
        qat_epochs=args.qat_epochs,
        max_seconds=args.max_seconds,
        augment_heading_deg=args.augment_heading_deg,
        k=args.k,
        prototypes=args.prototypes,
        motion_delta_s=args.motion_delta,
        alpha=args.alpha,
        nns_tilt_copies=args.nns_tilt_copies,
        nns_fit_ridge=args.nns_fit_ridge,
        prototype_method=args.prototype_method,
        prototype_output=args.prototype_output,
        seed=args.seed,
        extra_meta={"data_file": str(args.data)},
    )
    mix = [load(m) for m in args.mix]
    with TqdmProgress() as progress:
        model = train(ds, config, opts, progress, mix=mix, mix_names=[str(m) for m in args.mix])
    save_model(model, out, overwrite=args.force)
    print(
        f"wrote {out}: {args.learner} for configuration {config.name}, "
        f"{model.meta['training_frames']} training frames, {model.meta['training_seconds']:.1f} s, "
        f"hash {model.content_hash[:16]}"
    )
    return 0


def _export_onnx(args: argparse.Namespace) -> int:
    from sparsepose.core.modelfile import load_model

    from .models.onnx_export import export_model

    model = load_model(args.model)
    paths = export_model(model, Path(args.out), overwrite=args.force)
    for p in paths:
        print(f"wrote {p}")
    return 0
