"""``sparsepose data ...``: make, import, inspect and draw movement databases."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sparsepose.core import cliargs, dataset, fileio, resources

#: Bounds no real use reaches: motion capture runs at up to a few hundred Hz.
MAX_RATE_HZ = 10_000.0
MAX_SUBJECTS = 10_000


def register(sub: argparse._SubParsersAction) -> None:
    data = sub.add_parser("data", help="make, import, inspect and draw movement databases")
    dsub = data.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    p = dsub.add_parser("synth", help="generate the synthetic default movement database")
    p.add_argument("--out", default="data/synth.spd", help="output dataset file (default: %(default)s)")
    p.add_argument(
        "--subjects",
        type=cliargs.positive_int(MAX_SUBJECTS),
        default=6,
        help="number of subjects (default: %(default)s)",
    )
    p.add_argument(
        "--minutes", type=cliargs.positive(), default=25.0, help="minutes per subject (default: %(default)s)"
    )
    p.add_argument(
        "--rate", type=cliargs.positive(MAX_RATE_HZ), default=240.0, help="frame rate in Hz (default: %(default)s)"
    )
    p.add_argument("--seed", type=cliargs.non_negative_int(), default=0, help="random seed (default: %(default)s)")
    p.add_argument("--downsample", type=cliargs.positive_int(), default=1, help="keep every n-th frame (paper: 10)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(func=_synth)

    p = dsub.add_parser("import", help="import BVH files or folders and MVNX files into one dataset")
    p.add_argument("paths", nargs="+", help="BVH/MVNX files or folders (searched recursively)")
    p.add_argument("--out", required=True, help="output dataset file")
    p.add_argument(
        "--subject",
        default="folder",
        help="subject rule: 'folder' (parent folder name, default), 'file' (file stem), "
        "'style' (Bandai-Namco style label) or a fixed name",
    )
    p.add_argument("--rig", default="auto", help="rig mapping: auto (default), cc, bandai, cmu-asf, names")
    p.add_argument("--rate", type=cliargs.positive(MAX_RATE_HZ), default=None, help="resample to this rate in Hz")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(func=_import)

    p = dsub.add_parser("info", help="subjects, trials, activities, frames, minutes and rate of a dataset")
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_info)

    p = dsub.add_parser("view", help="draw one frame of a dataset as a skeleton PNG")
    p.add_argument("file")
    p.add_argument("--frame", type=cliargs.non_negative_int(), default=0, help="frame index (default: 0)")
    p.add_argument("--out", default="pose.png")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(func=_view)


def _synth(args: argparse.Namespace) -> int:
    from . import synth
    from .preprocess import downsample

    fileio.check_output(args.out, args.force)
    resources.check_frames(
        args.subjects * args.minutes * 60.0 * args.rate,
        f"synthesising {args.subjects} subjects × {args.minutes:g} min at {args.rate:g} Hz",
    )
    ds = synth.generate(subjects=args.subjects, minutes=args.minutes, rate=args.rate, seed=args.seed, progress=True)
    if args.downsample > 1:
        ds = downsample(ds, args.downsample)
    return _save(ds, args)


def _import(args: argparse.Namespace) -> int:
    from . import importer
    from .preprocess import resample

    fileio.check_output(args.out, args.force)
    ds = importer.import_paths([Path(p) for p in args.paths], subject_rule=args.subject, rig=args.rig, progress=True)
    if args.rate:
        ds = resample(ds, args.rate)
    return _save(ds, args)


def _save(ds: dataset.Dataset, args: argparse.Namespace) -> int:
    dataset.save(ds, args.out, overwrite=args.force)
    print(
        f"wrote {args.out}: {len(ds.subjects)} subjects, {len(ds.trials)} trials, {ds.frames} frames "
        f"({ds.minutes:.1f} min at {ds.frame_rate:g} Hz)"
    )
    return 0


def _info(args: argparse.Namespace) -> int:
    ds = dataset.load(args.file)
    info = dataset.summary(ds)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(
        f"{args.file}: {info['frames']} frames, {info['minutes']:.2f} min at {info['frame_rate']:g} Hz, "
        f"{info['trials']} trials, {len(info['segments'])} segments"
    )
    print("subjects:")
    for s in info["subjects"]:
        print(f"  {s['subject']:<16} {s['trials']:>4} trials {s['frames']:>9} frames {s['minutes']:>8.2f} min")
    print("activities (frames):")
    for a, n in info["activities"].items():
        print(f"  {a:<24} {n:>9}")
    return 0


def _view(args: argparse.Namespace) -> int:
    from . import view

    fileio.check_output(args.out, args.force)
    ds = dataset.load(args.file)
    view.draw_frame(ds, args.frame, Path(args.out), overwrite=args.force)
    print(f"wrote {args.out}")
    return 0
